"""Intrinsics parsing (dm_vo/sources/intrinsics.py): values that cannot be a camera are one-line errors, found by
tests/test_fuzz_sources_intrinsics.py; good layouts still parse."""

from __future__ import annotations

import pytest

from dm_vo.errors import DmVoError
from dm_vo.sources.intrinsics import load_intrinsics_file, parse_intrinsics_values


def test_good_layouts(tmp_path):
    p = tmp_path / "intrinsics.txt"
    p.write_text("500 0 320\n0 501 240\n0 0 1\n")
    s = load_intrinsics_file(p)
    assert (s.fx, s.fy, s.cx, s.cy, s.dist) == (500, 501, 320, 240, None)
    y = tmp_path / "camera.yaml"
    y.write_text("image_width: 640\nimage_height: 480\ncamera_matrix: {data: [500, 0, 320, 0, 501, 240, 0, 0, 1]}\n"
                 "distortion_coefficients: {data: [0.1, 0, 0, 0, 0]}\n")
    s = load_intrinsics_file(y)
    assert (s.width, s.height, s.dist) == (640, 480, (0.1, 0.0, 0.0, 0.0, 0.0))


@pytest.mark.parametrize("name, text, match", [
    ("intrinsics.txt", "0 0 0\n0 0 0\n0 0 1\n", "focal lengths must be positive"),  # before: fx=0 accepted
    ("intrinsics.txt", "500 0 nan\n0 500 240\n0 0 1\n", "non-finite value"),
    ("camera.yaml", "camera_matrix: {data: [0, 0, 0, 0, 0, 0, 0, 0, 1]}\n", "focal lengths must be positive"),
    ("camera.yaml", "image_width: wide\ncamera_matrix: {data: [500, 0, 320, 0, 500, 240, 0, 0, 1]}\n",
     "image width 'wide' is not a positive integer"),  # before: a string width went into the CameraSpec
    ("camera.yaml", "image_width: -640\ncamera_matrix: {data: [500, 0, 320, 0, 500, 240, 0, 0, 1]}\n",
     "not a positive integer"),
])
def test_impossible_cameras_in_files(tmp_path, name, text, match):
    p = tmp_path / name
    p.write_text(text)
    with pytest.raises(DmVoError, match=match) as e:
        load_intrinsics_file(p)
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("text, match", [
    ("500,500,320,240,0,0,0,nan", "non-finite distortion"),  # before: a NaN coefficient was kept
    ("nan,500,320,240", "positive and finite"),
    ("500,500,inf,240", "not finite"),
])
def test_impossible_values(text, match):
    with pytest.raises(DmVoError, match=match):
        parse_intrinsics_values(text)


def test_tilde_of_an_unknown_user(tmp_path):
    # Found by the fuzz run: Path.expanduser raised RuntimeError ("Could not determine home directory") for '~0'.
    from dm_vo.sources import open_source
    from dm_vo.sources.intrinsics import resolve_intrinsics_arg

    with pytest.raises(DmVoError, match="neither 'fx,fy,cx,cy"):
        resolve_intrinsics_arg("~nosuchuser0/intrinsics.txt")
    with pytest.raises(DmVoError, match="no such file or directory"):
        open_source("~nosuchuser0/log.mcap")
