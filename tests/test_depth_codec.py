"""Depth PNG codec (dm_vo.depth_codec): millimetre round trip, NaN and range handling, corrupt bytes."""

from __future__ import annotations

import numpy as np
import pytest

from dm_vo.depth_codec import decode_depth_png, encode_depth_png
from dm_vo.errors import DmVoError


def test_round_trip_to_the_millimetre():
    d = np.random.default_rng(0).uniform(0.3, 8.0, (24, 32)).astype(np.float32)
    d[0, 0], d[0, 1], d[0, 2] = np.nan, -1.0, 70.0  # none: 0; negative: 0; beyond 65.535 m: clipped
    got = decode_depth_png(encode_depth_png(d))
    assert got.dtype == np.float32 and got.shape == d.shape
    assert np.abs(got[1:] - d[1:]).max() <= 0.0005 + 1e-6
    assert got[0, 0] == 0 and got[0, 1] == 0 and got[0, 2] == pytest.approx(65.535)


@pytest.mark.parametrize("data", [b"", b"\x89PNG not really", None])
def test_corrupt_bytes_are_one_line_errors(data):
    with pytest.raises(DmVoError, match="^map.db: a depth map is not a 16-bit single-channel PNG"):
        decode_depth_png(data, "map.db")
