"""Property-based fuzzing of the video reader (dm_vo/sources/video.py), marked slow. Short MJPEG / MPEG-4 videos
are cut at any fraction, get 1-8 flipped bytes, or a run of bytes overwritten. The property: every frame read is a
well-formed uint8 image of the video's size with strictly increasing timestamps, or a one-line DmVoError; a cut
video never gives more frames than the intact one.
"""

from __future__ import annotations

import numpy as np
import pytest
pytest.importorskip("hypothesis")  # the test extra; without it the default suite still collects
from hypothesis import given, strategies as st  # noqa: E402

from dm_vo.sources import open_source
from tests.fuzz_support import (  # noqa: F401 (quiet_sources: autouse fixture)
    IntactFiles, check_log_frames, flip_bytes, fuzz_settings, outcome, quiet_sources)
from tests.test_sources_video import write_video

pytestmark = pytest.mark.slow
W, H, N = 48, 32, 6


@pytest.fixture(scope="module")
def intact(tmp_path_factory) -> IntactFiles:
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 256, (H, W, 3), dtype=np.uint8) for _ in range(N)]
    root = tmp_path_factory.mktemp("videos")
    return IntactFiles("video", {name: write_video(frames, root / name, fourcc).read_bytes()
                                 for name, fourcc in (("v.avi", "MJPG"), ("v.mp4", "mp4v"))})


def read_all(path, **options):
    return list(open_source(path, intrinsics="40,40,23.5,15.5", **options))


def _check(frames) -> None:
    check_log_frames(frames, (H, W))
    assert len(frames) <= N


@fuzz_settings(200)
@given(data=st.data(), name=st.sampled_from(["v.avi", "v.mp4"]), policy=st.sampled_from(["warn", "error"]))
def test_cut_videos(tmp_path, intact, data, name, policy):
    good = intact[name]
    keep = data.draw(st.integers(0, len(good)))
    path = tmp_path / name
    path.write_bytes(good[:keep])
    got, _ = outcome(read_all, path, on_truncated=policy)
    if got is not None:
        _check(got)


@fuzz_settings(200)
@given(data=st.data(), name=st.sampled_from(["v.avi", "v.mp4"]))
def test_flipped_and_overwritten_bytes(tmp_path, intact, data, name):
    buf = flip_bytes(intact[name], data)
    if data.draw(st.booleans()):
        start = data.draw(st.integers(0, len(buf) - 1))
        junk = data.draw(st.binary(min_size=1, max_size=64))
        buf = buf[:start] + junk + buf[start + len(junk):]
    path = tmp_path / name
    path.write_bytes(buf)
    got, _ = outcome(read_all, path)
    if got is not None:
        _check(got)
