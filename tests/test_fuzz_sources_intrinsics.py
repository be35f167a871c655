"""Property-based fuzzing of the intrinsics readers (dm_vo/sources/intrinsics.py: ``--intrinsics`` values,
intrinsics.txt one-line / 3x3 / 4x4 layouts, ROS camera_info YAML), marked slow. The property: a CameraSpec
with positive finite focal lengths, a finite principal point, an OpenCV-sized finite distortion list and a
positive integer size (or none), and from it Intrinsics for an image, or a one-line DmVoError.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml
pytest.importorskip("hypothesis")  # the test extra; without it the default suite still collects
from hypothesis import given, strategies as st  # noqa: E402

from dm_vo.sources.intrinsics import (
    OPENCV_DIST_COUNTS,
    CameraSpec,
    load_intrinsics_file,
    parse_intrinsics_values,
    resolve_intrinsics_arg,
)
from tests.fuzz_support import fuzz_settings, outcome

pytestmark = pytest.mark.slow

number = st.one_of(
    st.floats(-2000, 2000, allow_nan=False).map(repr),
    st.integers(-5, 2000).map(str),
    st.sampled_from(["0", "-0", "1", "nan", "inf", "-inf", "1e309", "1e-320", "500", "320", "240", "0.0"]),
)
token = st.one_of(number, number, number, st.sampled_from(["", "x", "#", ",", ";", "[", "]", "fx="]),
                  st.text(max_size=5))
row = st.lists(number, min_size=1, max_size=14).map(" ".join)
txt = st.one_of(
    st.lists(row, min_size=0, max_size=5).map("\n".join),
    st.lists(st.lists(token, max_size=6).map(" ".join), max_size=5).map("\n".join),
    st.lists(st.lists(number, min_size=3, max_size=3).map(" ".join), min_size=3, max_size=4).map("\n".join),
    st.lists(st.lists(number, min_size=4, max_size=4).map(" ".join), min_size=4, max_size=4).map("\n".join),
)
yaml_value = st.recursive(
    st.one_of(st.none(), st.booleans(), st.integers(-10, 2000), st.floats(allow_nan=True), st.text(max_size=5)),
    lambda inner: st.one_of(st.lists(inner, max_size=10), st.dictionaries(st.text(max_size=5), inner, max_size=3)),
    max_leaves=20,
)
camera_yaml = st.fixed_dictionaries(
    {},
    optional={
        "image_width": st.one_of(st.integers(-5, 2000), yaml_value),
        "image_height": st.one_of(st.integers(-5, 2000), yaml_value),
        "camera_matrix": st.one_of(
            st.fixed_dictionaries({"rows": st.just(3), "cols": st.just(3),
                                   "data": st.lists(st.floats(-2000, 2000) | st.sampled_from([0.0, 1.0]),
                                                    min_size=9, max_size=9)}),
            st.fixed_dictionaries({"data": st.lists(yaml_value, max_size=12)}),
            yaml_value),
        "distortion_model": st.one_of(st.sampled_from(["plumb_bob", "rational_polynomial", "equidistant", ""]),
                                      yaml_value),
        "distortion_coefficients": st.one_of(
            st.fixed_dictionaries({"data": st.lists(st.floats(-1, 1) | st.just(0.0), max_size=15)}), yaml_value),
    },
)


def check_spec(spec: CameraSpec) -> None:
    assert math.isfinite(spec.fx) and math.isfinite(spec.fy) and spec.fx > 0 and spec.fy > 0
    assert math.isfinite(spec.cx) and math.isfinite(spec.cy)
    assert spec.dist is None or (len(spec.dist) in OPENCV_DIST_COUNTS and all(math.isfinite(d) for d in spec.dist))
    for v in (spec.width, spec.height):
        assert v is None or (isinstance(v, int) and not isinstance(v, bool) and v > 0)
    for w, h in ((640, 480), (spec.width or 64, spec.height or 48)):
        K, _ = outcome(spec.for_image, w, h)
        if K is not None:
            assert (K.width, K.height) == (w, h) and K.fx > 0 and np.isfinite([K.fx, K.fy, K.cx, K.cy]).all()


@fuzz_settings(500)
@given(text=st.one_of(st.lists(number, max_size=14).map(",".join), st.lists(token, max_size=10).map(" ".join)))
def test_intrinsics_values(text):
    spec, _ = outcome(parse_intrinsics_values, text)
    if spec is not None:
        check_spec(spec)
    spec, _ = outcome(resolve_intrinsics_arg, text)
    if spec is not None:
        check_spec(spec)


@fuzz_settings(500)
@given(text=txt, name=st.sampled_from(["intrinsics.txt", "K.txt", "camera.txt"]))
def test_intrinsics_txt(tmp_path, text, name):
    p = tmp_path / name
    p.write_text(text)
    spec, _ = outcome(load_intrinsics_file, p)
    if spec is not None:
        check_spec(spec)


@fuzz_settings(500)
@given(doc=st.one_of(camera_yaml, yaml_value))
def test_camera_info_yaml(tmp_path, doc):
    p = tmp_path / "camera.yaml"
    p.write_text(yaml.safe_dump(doc))
    spec, _ = outcome(load_intrinsics_file, p)
    if spec is not None:
        check_spec(spec)


@fuzz_settings(300)
@given(raw=st.binary(max_size=300), suffix=st.sampled_from([".txt", ".yaml"]))
def test_random_bytes(tmp_path, raw, suffix):
    p = tmp_path / f"intrinsics{suffix}"
    p.write_bytes(raw)
    spec, _ = outcome(load_intrinsics_file, p)
    if spec is not None:
        check_spec(spec)
