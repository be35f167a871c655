"""``dm-vo map``: maps from posed sequences on disk (synthetic ScanNet / TUM layouts, 7-Scenes), and bad input."""

from __future__ import annotations

import functools

import numpy as np
import pytest

from apps.cli import main
from dm_vo.mapdb import MapReader
from dm_vo.reloc.descriptor import DESCRIPTOR_KIND


@functools.lru_cache(maxsize=None)
def _frames():
    from dm_vo.synth.generate import generate_sequence

    return generate_sequence(8, size=(320, 240), seed=5, textures="procedural", fps=6, clean=True)


def _write(tmp_path, fmt, depth=True):
    from dm_vo.synth.writers import write_sequence

    return write_sequence(_frames(), tmp_path / f"seq-{fmt}-{int(depth)}", fmt, depth=depth)


def _plain_folder(tmp_path):
    """Just the images: no calibration, no timestamps, no ground truth."""
    import cv2

    d = tmp_path / "plain"
    d.mkdir()
    for f in _frames():
        cv2.imwrite(str(d / f"{f.index:06d}.png"), f.image)
    return d


K_ARG = "{0.fx},{0.fy},{0.cx},{0.cy}"


def test_map_from_scannet_layout_with_gt(tmp_path, capsys):
    src = _write(tmp_path, "scannet")
    out = tmp_path / "map.db"
    assert main(["map", str(src), "--out", str(out), "--poses", "gt", "--every", "2"]) == 0
    assert "4 keyframes" in capsys.readouterr().out
    with MapReader(out) as r:
        assert len(r) == 4
        assert r.meta["pose_source"] == "gt" and r.meta["descriptor_kind"] == DESCRIPTOR_KIND
        assert r.meta["map_kind"] == "rgbd" and r.meta["matcher"] == "sift"
        ids, descs = r.descriptors()
        assert descs.shape[0] == 4
        for k, kf in zip(r.keyframe_ids(), r.keyframes()):
            gt = _frames()[2 * k]
            np.testing.assert_allclose(kf.pose, gt.gt_pose, atol=1e-6)
            assert kf.depth is not None
            valid = (kf.depth > 0) & (gt.depth < 60)
            np.testing.assert_allclose(kf.depth[valid], gt.depth[valid], atol=2e-3)


def test_map_monocular_triangulates(tmp_path):
    src = _write(tmp_path, "tum", depth=False)
    out = tmp_path / "mono.db"
    assert main(["map", str(src), "--out", str(out)]) == 0
    with MapReader(out) as r:
        assert r.meta["map_kind"] == "mono" and len(r) == 8
        rel_err = []
        for k in r.keyframe_ids():
            uv, z = r.points(k)
            assert r.keyframe(k).depth is None
            gt = _frames()[k].depth  # triangulated depth agrees with the renderer's exact depth
            ref = gt[np.clip(np.rint(uv[:, 1]).astype(int), 0, 239), np.clip(np.rint(uv[:, 0]).astype(int), 0, 319)]
            rel_err += list(np.abs(z - ref) / ref)
        assert len(rel_err) > 400 and np.median(rel_err) < 0.03


def test_map_refuses_to_overwrite_and_bad_args(tmp_path, capsys):
    src = _write(tmp_path, "scannet")
    out = tmp_path / "map.db"
    out.write_bytes(b"keep me")
    assert main(["map", str(src), "--out", str(out)]) == 1
    assert "already exists" in capsys.readouterr().err and out.read_bytes() == b"keep me"
    assert main(["map", str(tmp_path / "missing"), "--out", str(tmp_path / "x.db")]) == 1
    assert "no such file" in capsys.readouterr().err
    assert main(["map", str(src), "--out", str(tmp_path / "y.db"), "--every", "0"]) == 2  # checked when parsed
    assert not (tmp_path / "x.db").exists() and not (tmp_path / "y.db").exists()


def test_map_without_poses_is_a_clear_error(tmp_path, capsys):
    src = _plain_folder(tmp_path)
    out = tmp_path / "map.db"
    rc = main(["map", str(src), "--out", str(out), "--intrinsics", K_ARG.format(_frames()[0].intrinsics)])
    assert rc == 1 and "pose" in capsys.readouterr().err
    assert not out.exists() and not [p for p in tmp_path.iterdir() if p.name.startswith(".map.db")]


def test_map_with_tum_trajectory_file(tmp_path):
    from dm_vo.trajectory_io import Trajectory, write_tum

    src = _plain_folder(tmp_path)
    fr = _frames()
    k_arg = K_ARG.format(fr[0].intrinsics)
    traj = tmp_path / "poses.txt"
    # poses for only half of the frames, at the timestamps the folder source gives them
    from dm_vo.sources import open_source

    ts = [f.timestamp for f in open_source(src, intrinsics=k_arg)]
    write_tum(traj, Trajectory(np.array(ts[::2]), np.stack([f.gt_pose for f in fr[::2]])))
    out = tmp_path / "map.db"
    assert main(["map", str(src), "--out", str(out), "--poses", str(traj), "--intrinsics", k_arg]) == 0
    with MapReader(out) as r:
        assert len(r) == 4 and r.meta["pose_source"].startswith("tum:")
        np.testing.assert_allclose(r.keyframe(1).pose, fr[2].gt_pose, atol=1e-6)


@pytest.mark.data
def test_map_from_7scenes(shared_data, tmp_path):
    scene = shared_data / "kapture" / "7scenes" / "microsoft" / "stairs"
    out = tmp_path / "7s.db"
    assert main(["map", str(scene), "--sequences", "2,3", "--out", str(out)]) == 0
    with MapReader(out) as r:
        assert len(r) == 6 and r.meta["map_kind"] == "rgbd"
        kf = r.keyframe(0)
        assert kf.intrinsics.fx == 525.0 and kf.depth.shape == (480, 640) and 0.5 < (kf.depth > 0).mean() < 0.95
        R = kf.pose[:3, :3]
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)


def test_map_downscales_frames_above_the_size_limit(tmp_path, capsys, monkeypatch):
    import dm_vo.frame_checks as frame_checks

    monkeypatch.setattr(frame_checks, "DEFAULT_MAX_IMAGE_SIDE", 160)  # the 2048 default, scaled to these frames
    src = _write(tmp_path, "scannet")
    out = tmp_path / "map.db"
    assert main(["map", str(src), "--out", str(out), "--every", "4"]) == 0
    err = capsys.readouterr().err
    assert "downscaled from 320x240 to 160x120" in err
    assert err.splitlines()[0].startswith("matcher: sift (auto: ")  # the default is auto; stderr says what it chose
    with MapReader(out) as r:
        kf = r.keyframe(r.keyframe_ids()[0])
        assert kf.image.shape[:2] == (120, 160) and kf.intrinsics == _frames()[0].intrinsics.scaled(160, 120)
        assert kf.depth is not None and kf.depth.shape == (120, 160)
