"""Video files as a source: frames, presentation times, frame selection, side files, truncated and bad files."""

from __future__ import annotations

import logging
from pathlib import Path

import cv2
import numpy as np
import pytest

from dm_vo.errors import DmVoError
from dm_vo.sources import detect_format, open_source
from dm_vo.sources.intrinsics import CameraSpec
from dm_vo.synth.generate import generate_sequence
from dm_vo.trajectory_io import Trajectory, write_tum

FPS = 10.0


def write_video(frames: list[np.ndarray], path: Path, fourcc: str = "MJPG", fps: float = FPS) -> Path:
    h, w = frames[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), fps, (w, h))
    assert writer.isOpened(), f"this OpenCV build cannot write {fourcc}"
    writer.set(cv2.VIDEOWRITER_PROP_QUALITY, 100)
    for f in frames:
        writer.write(f if f.ndim == 3 else cv2.cvtColor(f, cv2.COLOR_GRAY2BGR))
    writer.release()
    return path


@pytest.fixture(scope="module")
def synth():
    return generate_sequence(12, size=(256, 192), seed=4, textures="procedural")


@pytest.fixture(scope="module")
def clip(synth, tmp_path_factory) -> Path:
    return write_video([f.image for f in synth], tmp_path_factory.mktemp("video") / "clip.avi")


def _k(frame) -> str:
    K = frame.intrinsics
    return f"{K.fx},{K.fy},{K.cx},{K.cy}"


@pytest.mark.parametrize("name,fourcc", [("clip.avi", "MJPG"), ("clip.mp4", "mp4v")])
def test_frames_times_and_images(synth, tmp_path, name, fourcc):
    path = write_video([f.image for f in synth], tmp_path / name, fourcc)
    assert detect_format(path) == "video"
    src = open_source(path, intrinsics=_k(synth[0]))
    assert src.length_hint() == len(synth) and not src.has_depth and not src.has_ground_truth
    frames = list(src)
    assert [f.index for f in frames] == list(range(len(synth)))
    assert np.allclose([f.timestamp for f in frames], np.arange(len(synth)) / FPS, atol=1e-6)
    for f, g in zip(frames, synth):
        assert f.image.shape == g.image.shape and f.depth is None
        assert f.intrinsics.fx == pytest.approx(g.intrinsics.fx)
        # compression changes pixels, not content: the decoded frame is close to what was written
        assert np.abs(f.image.astype(float) - g.image.astype(float)).mean() < 12.0
    assert frames[3].meta["source_index"] == 3 and "clip" in frames[3].name


def test_selection_skips_frames(clip, synth):
    src = open_source(clip, intrinsics=_k(synth[0]), start=2, step=3, max_frames=3)
    frames = list(src)
    assert [f.meta["source_index"] for f in frames] == [2, 5, 8]
    assert [f.index for f in frames] == [0, 1, 2]
    assert np.allclose([f.timestamp for f in frames], [0.2, 0.5, 0.8], atol=1e-6)
    assert src.length_hint() == 3
    assert list(src)[1].meta["source_index"] == 5  # a second pass restarts the stream


def test_side_files_intrinsics_and_ground_truth(synth, tmp_path):
    path = write_video([f.image for f in synth], tmp_path / "walk.avi")
    with pytest.raises(DmVoError, match=r"walk\.avi: no camera intrinsics.*walk\.intrinsics\.txt"):
        open_source(path)
    K = synth[0].intrinsics
    (tmp_path / "walk.intrinsics.txt").write_text(f"{K.fx} {K.fy} {K.cx} {K.cy}\n")
    gt = Trajectory(np.arange(len(synth)) / FPS, np.stack([f.gt_pose for f in synth]))
    write_tum(tmp_path / "walk.groundtruth.tum", gt)
    src = open_source(path)
    assert src.has_ground_truth
    frames = list(src)
    assert frames[0].intrinsics.cx == pytest.approx(K.cx)
    for f, g in zip(frames, synth):
        np.testing.assert_allclose(f.gt_pose, g.gt_pose, atol=1e-9)


def test_truncated_video_warns_or_fails(clip, synth, tmp_path, caplog):
    data = clip.read_bytes()
    cut = tmp_path / "cut.avi"
    cut.write_bytes(data[: len(data) * 2 // 3])
    with caplog.at_level(logging.WARNING, logger="dm_vo.sources"):
        frames = list(open_source(cut, intrinsics=_k(synth[0])))
    assert 0 < len(frames) < len(synth)
    assert "ends after" in caplog.text
    with pytest.raises(DmVoError, match="truncated or damaged.*on_truncated=warn"):
        list(open_source(cut, intrinsics=_k(synth[0]), on_truncated="error"))


@pytest.mark.parametrize("content", [b"", b"not a video at all", None])
def test_undecodable_file_one_line_error(tmp_path, content, clip):
    path = tmp_path / "broken.mp4"
    if content is None:  # an MP4 cut before its index
        data = write_video([np.zeros((64, 64, 3), np.uint8)] * 4, tmp_path / "ok.mp4", "mp4v").read_bytes()
        content = data[: len(data) // 2]
    path.write_bytes(content)
    with pytest.raises(DmVoError) as e:
        open_source(path, intrinsics="50,50,32,32")
    assert str(e.value).startswith(str(path)) and "\n" not in str(e.value)


def test_start_past_the_end_and_wrong_calibration(clip, synth):
    with pytest.raises(DmVoError, match="no frame was kept"):
        list(open_source(clip, intrinsics=_k(synth[0]), start=100))
    K = synth[0].intrinsics
    other_aspect = CameraSpec(K.fx, K.fy, K.cx, K.cy, None, 640, 640, "a 640x640 calibration")
    with pytest.raises(DmVoError, match="calibration .* is for 640x640 images but the images are 256x192"):
        open_source(clip, intrinsics=other_aspect)


def test_unknown_file_names_the_accepted_kinds(tmp_path):
    p = tmp_path / "notes.txt"
    p.write_text("hello")
    with pytest.raises(DmVoError, match=r"unsupported input file.*\.mp4"):
        detect_format(p)
