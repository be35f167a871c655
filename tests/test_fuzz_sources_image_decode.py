"""Property-based fuzzing of the log image decoders (dm_vo/sources/image_decode.py), marked slow: raw buffers with
any width / height / step / encoding / endianness / length, and compressed payloads (random bytes, cut or patched
PNG / JPEG, ``compressedDepth`` headers). The property: uint8 gray / BGR colour, float32 depth that is finite and
>= 0, of the size the message states, or a one-line DmVoError.
"""

from __future__ import annotations

import struct

import cv2
import numpy as np
import pytest
pytest.importorskip("hypothesis")  # the test extra; without it the default suite still collects
from hypothesis import given, strategies as st  # noqa: E402

from dm_vo.sources.image_decode import (
    RAW_ENCODINGS,
    decode_compressed_depth,
    decode_compressed_image,
    decode_raw_depth,
    decode_raw_image,
)
from tests.fuzz_support import fuzz_settings, outcome

pytestmark = pytest.mark.slow

encoding = st.one_of(st.sampled_from(sorted(RAW_ENCODINGS)), st.sampled_from(["RGB8", " mono8", "32FC3", "", "bgr"]),
                     st.text(max_size=6))
size = st.one_of(st.integers(-2, 40), st.sampled_from([0, 2**31, 2**32 + 1, 10**6, 100_001]))


def check_colour(img, w, h) -> None:
    assert img.dtype == np.uint8 and img.shape[:2] == (h, w) and (img.ndim == 2 or img.shape[2] == 3)


def check_depth(d) -> None:
    assert d.dtype == np.float32 and d.ndim == 2 and np.all(np.isfinite(d)) and np.all(d >= 0)


@fuzz_settings(600)
@given(w=size, h=size, enc=encoding, step=st.one_of(st.just(0), size), big=st.booleans(),
       data=st.one_of(st.binary(max_size=4000), st.integers(0, 5000).map(lambda n: bytes(range(256)) * (n // 256 + 1))))
def test_raw_buffers(w, h, enc, step, big, data):
    img, _ = outcome(decode_raw_image, data, w, h, enc, step, big, "img")
    if img is not None:
        check_colour(img, int(w), int(h))
    d, _ = outcome(decode_raw_depth, data, w, h, enc, step, big, "depth")
    if d is not None:
        check_depth(d)
        assert d.shape == (int(h), int(w))


def _encoded(kind: str) -> bytes:
    rng = np.random.default_rng(1)
    if kind == "png16":
        return cv2.imencode(".png", rng.integers(0, 65535, (12, 16), dtype=np.uint16))[1].tobytes()
    if kind == "png":
        return cv2.imencode(".png", rng.integers(0, 255, (12, 16, 3), dtype=np.uint8))[1].tobytes()
    return cv2.imencode(".jpg", rng.integers(0, 255, (12, 16), dtype=np.uint8))[1].tobytes()


@fuzz_settings(600)
@given(kind=st.sampled_from(["png", "png16", "jpg", "random"]), cut=st.integers(0, 400), patch=st.binary(max_size=8),
       at=st.integers(0, 400), fmt=st.sampled_from(["png", "jpeg", "16UC1; compressedDepth", "32FC1; compressedDepth",
                                                     "8UC1", "", "rgb8; compressed bgr8"]),
       header=st.one_of(st.none(), st.tuples(st.integers(-2**31, 2**31 - 1), st.floats(width=32), st.floats(width=32))),
       raw=st.binary(max_size=300))
def test_compressed_payloads(kind, cut, patch, at, fmt, header, raw):
    data = raw if kind == "random" else bytearray(_encoded(kind)[:max(cut, 1)] if cut < 400 else _encoded(kind))
    if kind != "random" and patch:
        data[at:at + len(patch)] = patch
    data = bytes(data)
    if header is not None:
        data = struct.pack("<iff", *header) + data
    img, _ = outcome(decode_compressed_image, data, fmt, "img")
    if img is not None:
        check_colour(img, img.shape[1], img.shape[0])
    d, _ = outcome(decode_compressed_depth, data, fmt, "depth")
    if d is not None:
        check_depth(d)
