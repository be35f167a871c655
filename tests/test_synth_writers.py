"""Round trips: every writer's output read back (dm_vo.sources readers; the mcap decoders for MCAP) matches."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from dm_vo.errors import DmVoError
from dm_vo.sources import open_source
from dm_vo.synth import generate_sequence
from dm_vo.synth.writers import FORMATS, write_sequence
from dm_vo.synth.writers.base import encode_jpeg

JPEG_FORMATS = {"scannet", "mcap-foxglove", "mcap-ros2"}
DEPTH_STEP = {"scannet": 1e-3, "folder": 1e-3, "tum": 2e-4, "mcap-foxglove": 1e-3, "mcap-ros2": 1e-3}


@pytest.fixture(scope="module")
def frames():
    return generate_sequence(6, size=(64, 48), seed=3, textures="procedural")


def _out(tmp_path: Path, fmt: str) -> Path:
    return tmp_path / (f"{fmt}.mcap" if fmt.startswith("mcap") else fmt)


def _open(out: Path, fmt: str):
    if fmt == "folder":  # images/ holds the images, the side files sit one level up (docs/formats.md)
        return open_source(out / "images", intrinsics=str(out / "intrinsics.txt"))
    return open_source(out)


@pytest.mark.parametrize("fmt", FORMATS)
def test_round_trip(tmp_path, frames, fmt):
    out = _out(tmp_path, fmt)
    write_sequence(frames, out, fmt, jpeg_quality=92)
    got = list(_open(out, fmt))
    assert len(got) == len(frames)
    for f, g in zip(frames, got):
        assert g.intrinsics.K == pytest.approx(f.intrinsics.K, abs=1e-6)
        assert (g.intrinsics.width, g.intrinsics.height) == (64, 48)
        want = f.image
        if fmt in JPEG_FORMATS:  # exactly the decoded JPEG the writer produced
            want = cv2.imdecode(np.frombuffer(encode_jpeg(f.image, 92), np.uint8), cv2.IMREAD_COLOR)
        np.testing.assert_array_equal(g.image, want)
        assert g.timestamp == pytest.approx(f.timestamp, abs=1e-6)
        if fmt != "folder":  # the folder reader is pointed at images/ and finds depth/groundtruth one level up
            assert g.depth is not None
            assert np.max(np.abs(g.depth - f.depth)) <= DEPTH_STEP[fmt] / 2 + 1e-6
            np.testing.assert_allclose(g.gt_pose, f.gt_pose, atol=1e-8)


def test_folder_side_files(tmp_path, frames):
    from dm_vo.trajectory_io import read_tum

    out = _out(tmp_path, "folder")
    write_sequence(frames, out, "folder")
    assert (out / "intrinsics.txt").read_text().split() == [f"{v:.9g}" for v in
                                                           (frames[0].intrinsics.fx, frames[0].intrinsics.fy,
                                                            frames[0].intrinsics.cx, frames[0].intrinsics.cy)]
    ts = np.loadtxt(out / "timestamps.txt")
    np.testing.assert_allclose(ts, [f.timestamp for f in frames], atol=1e-9)
    gt = read_tum(out / "groundtruth.tum")
    np.testing.assert_allclose(gt.poses, np.stack([f.gt_pose for f in frames]), atol=1e-8)
    d = cv2.imread(str(out / "depth" / "000002.png"), cv2.IMREAD_UNCHANGED)
    assert d.dtype == np.uint16
    np.testing.assert_allclose(d / 1000.0, frames[2].depth, atol=5e-4 + 1e-6)


def test_scannet_layout(tmp_path, frames):
    out = _out(tmp_path, "scannet")
    write_sequence(frames, out, "scannet")
    for k in range(len(frames)):
        assert (out / "color" / f"{k}.jpg").is_file() and (out / "depth" / f"{k}.png").is_file()
        np.testing.assert_allclose(np.loadtxt(out / "pose" / f"{k}.txt"), frames[k].gt_pose, atol=1e-8)
    K = np.loadtxt(out / "intrinsic" / "intrinsic_depth.txt")
    assert K.shape == (4, 4) and K[:3, :3] == pytest.approx(frames[0].intrinsics.K)


def test_mcap_foxglove_with_protobuf_decoder(tmp_path, frames):
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    out = _out(tmp_path, "mcap-foxglove")
    write_sequence(frames, out, "mcap-foxglove")
    seen: dict[str, list] = {}
    with open(out, "rb") as fh:
        for schema, channel, message, msg in make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            seen.setdefault(channel.topic, []).append((schema.name, message.log_time, msg))
    assert {t: v[0][0] for t, v in seen.items()} == {
        "/camera/image/compressed": "foxglove.CompressedImage", "/camera/calibration": "foxglove.CameraCalibration",
        "/camera/depth": "foxglove.RawImage", "/camera/pose_gt": "foxglove.PoseInFrame"}
    for k, (_, log_time, msg) in enumerate(seen["/camera/pose_gt"]):
        assert log_time == round(frames[k].timestamp * 1e9)
        assert msg.frame_id == "world"
        p = msg.pose.position
        np.testing.assert_allclose([p.x, p.y, p.z], frames[k].gt_pose[:3, 3], atol=1e-12)
    cal = seen["/camera/calibration"][0][2]
    assert list(cal.K) == pytest.approx(list(frames[0].intrinsics.K.ravel()))
    dep = seen["/camera/depth"][3][2]
    assert dep.encoding == "16UC1" and dep.step == 2 * 64
    d = np.frombuffer(dep.data, "<u2").reshape(48, 64)
    np.testing.assert_allclose(d / 1000.0, frames[3].depth, atol=5e-4 + 1e-6)
    img = seen["/camera/image/compressed"][0][2]
    assert img.format == "jpeg" and img.data[:2] == b"\xff\xd8"


def test_mcap_ros2_with_ros2_decoder(tmp_path, frames):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    out = _out(tmp_path, "mcap-ros2")
    write_sequence(frames, out, "mcap-ros2", depth=False)
    seen: dict[str, list] = {}
    with open(out, "rb") as fh:
        for schema, channel, message, msg in make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            seen.setdefault(channel.topic, []).append((schema.name, msg))
    assert {t: v[0][0] for t, v in seen.items()} == {
        "/camera/image/compressed": "sensor_msgs/msg/CompressedImage", "/camera/camera_info": "sensor_msgs/msg/CameraInfo",
        "/camera/pose_gt": "geometry_msgs/msg/PoseStamped"}  # no depth topic with depth=False
    info = seen["/camera/camera_info"][2][1]
    assert (info.width, info.height) == (64, 48) and list(info.k) == pytest.approx(list(frames[0].intrinsics.K.ravel()))
    for k, (_, msg) in enumerate(seen["/camera/pose_gt"]):
        assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == round(frames[k].timestamp * 1e9)
        o = msg.pose.orientation
        from dm_vo.geometry.transforms import quat_to_rot

        np.testing.assert_allclose(quat_to_rot(np.array([o.x, o.y, o.z, o.w])), frames[k].gt_pose[:3, :3], atol=1e-9)


def test_no_depth_everywhere(tmp_path, frames):
    for fmt in ("scannet", "folder", "tum"):
        out = _out(tmp_path, fmt)
        write_sequence(frames, out, fmt, depth=False)
        assert not (out / "depth").exists()


def test_existing_output_is_refused_and_failures_leave_nothing(tmp_path, frames):
    out = _out(tmp_path, "scannet")
    write_sequence(frames, out, "scannet")
    with pytest.raises(DmVoError, match="already exists"):
        write_sequence(frames, out, "scannet")

    def broken():
        yield frames[0]
        raise RuntimeError("renderer died")

    bad = tmp_path / "bad.mcap"
    with pytest.raises(RuntimeError):
        write_sequence(broken(), bad, "mcap-foxglove")
    with pytest.raises(RuntimeError):
        write_sequence(broken(), tmp_path / "bad_dir", "tum")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scannet"]
    with pytest.raises(DmVoError, match="unknown format"):
        write_sequence(frames, tmp_path / "x", "kitti")
