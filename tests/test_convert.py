"""dm_vo.convert and ``dm-vo convert``: recordings rewritten in another layout, undistorted, as training scenes."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

from apps.cli import main
from dm_vo.convert import ConvertReport, depth_at_colour_size, writable_frames
from dm_vo.synth import generate_sequence
from dm_vo.synth.writers import write_sequence
from dm_vo.types import Intrinsics

DIST = (-0.25, 0.08, 0.001, -0.001, 0.0)  # barrel, as a wide lens


def _distort(frame):
    """The frame as a camera with DIST would have seen it: each distorted pixel samples the pinhole image where
    its ray lands (the inverse of undistortion)."""
    K, (h, w) = frame.intrinsics.K, frame.image.shape[:2]
    grid = np.stack(np.meshgrid(np.arange(w), np.arange(h)), -1).reshape(-1, 1, 2).astype(np.float64)
    und = cv2.undistortPoints(grid, K, np.array(DIST), None, K)
    mx, my = (und.reshape(h, w, 2)[..., i].astype(np.float32) for i in range(2))
    image = cv2.remap(frame.image, mx, my, cv2.INTER_LINEAR)
    depth = cv2.remap(frame.depth, mx, my, cv2.INTER_NEAREST)
    return dataclasses.replace(frame, image=image, depth=depth,
                               intrinsics=dataclasses.replace(frame.intrinsics, dist=DIST))


@pytest.fixture(scope="module")
def scene():
    return generate_sequence(8, size=(160, 120), seed=5, textures="procedural", clean=True)


@pytest.fixture
def distorted_tum(tmp_path, scene):
    """A TUM-layout sequence of distorted frames, with the distortion in its intrinsics.txt."""
    root = tmp_path / "recording"
    write_sequence([_distort(f) for f in scene], root, "tum")
    K = scene[0].intrinsics
    (root / "intrinsics.txt").write_text(" ".join(f"{v:.9g}" for v in (K.fx, K.fy, K.cx, K.cy, *DIST)) + "\n")
    return root


def _interior(a, m=12):
    return a[m:-m, m:-m]


def test_distorted_recording_becomes_a_pinhole_scannet_scene(tmp_path, scene, distorted_tum):
    out = tmp_path / "scenes" / "rec"
    assert main(["convert", str(distorted_tum), str(out), "--jpeg-quality", "100", "--quiet"]) == 0
    assert sorted(p.name for p in out.iterdir()) == [".dm-vo-result.json", "color", "depth", "intrinsic", "pose"]
    np.testing.assert_allclose(np.loadtxt(out / "intrinsic" / "intrinsic_color.txt")[:3, :3], scene[0].intrinsics.K)
    for k, f in enumerate(scene):
        got = cv2.imread(str(out / "color" / f"{k}.jpg"), cv2.IMREAD_GRAYSCALE).astype(float)
        truth = cv2.cvtColor(f.image, cv2.COLOR_BGR2GRAY).astype(float)
        raw = cv2.cvtColor(_distort(f).image, cv2.COLOR_BGR2GRAY).astype(float)
        err, before = (np.abs(_interior(x) - _interior(truth)).mean() for x in (got, raw))
        assert err < 0.4 * before, (k, err, before)  # the undistortion undid the lens, up to resampling and JPEG
        d = cv2.imread(str(out / "depth" / f"{k}.png"), cv2.IMREAD_UNCHANGED).astype(float) / 1000.0
        valid = _interior(d > 0) & _interior(f.depth > 0)
        assert valid.mean() > 0.9
        rel = np.abs(_interior(d) - _interior(f.depth))[valid] / _interior(f.depth)[valid]
        assert np.median(rel) < 0.01  # nearest-neighbour depth stays registered to the colour image
        np.testing.assert_allclose(np.loadtxt(out / "pose" / f"{k}.txt"), f.gt_pose, atol=1e-6)


def test_the_training_loader_reads_a_converted_scene(tmp_path, distorted_tum):
    from matcher.train.rgbd_data import Scene, wide_rgbd_config

    out = tmp_path / "scene"
    assert main(["convert", str(distorted_tum), str(out), "--every", "2", "--start", "1", "--quiet"]) == 0
    s = Scene(out, wide_rgbd_config())
    assert s.ids == ["0", "1", "2", "3"]  # frames 1, 3, 5, 7 renumbered


def test_frames_without_depth_are_dropped_and_counted(scene):
    frames = [dataclasses.replace(f, depth=None) if f.index in (2, 5) else f for f in scene]
    report = ConvertReport()
    kept = list(writable_frames(frames, report))
    assert [f.index for f in kept] == [0, 1, 3, 4, 6, 7] and report.without_depth == 2
    report = ConvertReport()
    assert all(f.depth is None for f in writable_frames(frames, report, depth=False)) and report.without_depth == 0


def test_depth_at_another_resolution_is_resized_to_the_colour_image(scene):
    f = scene[0]
    small = cv2.resize(f.depth, (80, 60), interpolation=cv2.INTER_NEAREST)
    report = ConvertReport()
    (g,) = writable_frames([dataclasses.replace(f, depth=small)], report)
    assert g.depth.shape == f.image.shape[:2] and report.depth_resized and not report.undistorted


def test_refuses_user_folders_and_the_input_and_a_source_without_depth(tmp_path, distorted_tum, capsys):
    user = tmp_path / "mine"
    user.mkdir()
    (user / "notes.txt").write_text("keep")
    assert main(["convert", str(distorted_tum), str(user), "--quiet"]) == 1
    assert main(["convert", str(distorted_tum), str(distorted_tum), "--quiet"]) == 1
    (distorted_tum / "depth.txt").unlink()
    assert main(["convert", str(distorted_tum), str(tmp_path / "x"), "--quiet"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all(line.startswith("dm-vo convert: error: ") for line in err), err
    assert "notes.txt" in err[0] and "is the input" in err[1] and "--no-depth" in err[2]
    assert (user / "notes.txt").read_text() == "keep" and sorted(p.name for p in tmp_path.iterdir()) == ["mine",
                                                                                                           "recording"]
    assert main(["convert", str(distorted_tum), str(tmp_path / "x"), "--no-depth", "--format", "folder",
                 "--quiet"]) == 0
    assert len(list((tmp_path / "x" / "images").iterdir())) == 8


def test_a_converted_result_is_replaced_by_the_next_conversion(tmp_path, distorted_tum):
    out = tmp_path / "scene"
    assert main(["convert", str(distorted_tum), str(out), "--quiet"]) == 0
    assert main(["convert", str(distorted_tum), str(out), "--max-frames", "3", "--quiet"]) == 0
    assert len(list((out / "color").iterdir())) == 3


def _plane_depth(K: Intrinsics) -> np.ndarray:
    """Depth of a tilted plane (1/z linear in normalised coordinates) seen by camera K, at K's pixel centres."""
    u, v = np.meshgrid(np.arange(K.width), np.arange(K.height))
    x, y = (u - K.cx) / K.fx, (v - K.cy) / K.fy
    return (1.0 / (0.4 + 0.25 * x - 0.15 * y)).astype(np.float32)


def test_depth_with_its_own_camera_lands_on_the_colour_grid():
    colour = Intrinsics(1169.6, 1167.1, 647.8, 483.8, 1296, 968)  # a ScanNet colour camera
    depth_cam = Intrinsics(577.6, 578.7, 318.9, 242.7, 640, 480)  # and its depth camera: not the colour K scaled
    truth = _plane_depth(colour)
    got = depth_at_colour_size(_plane_depth(depth_cam), colour, depth_cam)
    assumed = depth_at_colour_size(_plane_depth(depth_cam), colour)  # as if the depth were the colour K scaled
    err, err_assumed = (np.median(np.abs(d - truth) / truth) for d in (got, assumed))
    assert got.shape == truth.shape and (got > 0).mean() > 0.97
    assert err < 1e-3 < err_assumed, (err, err_assumed)  # within a depth pixel; the scaled colour K is ~2 px off


def test_upsampled_depth_takes_the_nearest_pixel_centre():
    colour = Intrinsics(1169.6, 1167.1, 647.8, 483.8, 1296, 968)
    small = colour.scaled(640, 480)  # the depth camera is the colour camera at the depth's size
    index = np.arange(640 * 480, dtype=np.float32).reshape(480, 640)
    got = depth_at_colour_size(index, colour).astype(np.int64)
    ui, vi = got % 640, got // 640
    u, v = np.arange(1296), np.arange(968)
    # the depth pixel taken is the one whose centre is nearest to the colour pixel's centre (pixel-centre
    # convention, as Intrinsics.scaled), not floor(u * 640 / 1296) as a plain nearest resize picks
    assert np.abs((u + 0.5) * 640 / 1296 - 0.5 - ui[0]).max() <= 0.5 + 1e-9
    assert np.abs((v + 0.5) * 480 / 968 - 0.5 - vi[:, 0]).max() <= 0.5 + 1e-9
    floor_pick = np.floor(u * 640 / 1296)
    assert (np.abs((u + 0.5) * 640 / 1296 - 0.5 - floor_pick) > 0.5).any()  # the test can tell the two apart
    truth = _plane_depth(colour)
    assert depth_at_colour_size(truth, colour) is truth


def test_a_7scenes_sequence_converts_with_depth_on_the_colour_camera(tmp_path):
    seq = tmp_path / "redkitchen" / "seq-01"
    seq.mkdir(parents=True)
    rng = np.random.default_rng(0)
    poses = []
    for n in range(4):
        cv2.imwrite(str(seq / f"frame-{n:06d}.color.png"), rng.integers(0, 255, (480, 640, 3), dtype=np.uint8))
        cv2.imwrite(str(seq / f"frame-{n:06d}.depth.png"), np.full((480, 640), 1500 + 100 * n, np.uint16))
        T = np.eye(4)
        T[:3, 3] = [0.1 * n, 0.0, 0.0]
        np.savetxt(seq / f"frame-{n:06d}.pose.txt", T)
        poses.append(T)
    out = tmp_path / "scenes" / "rk"
    assert main(["convert", str(seq), str(out), "--every", "2", "--quiet"]) == 0
    np.testing.assert_allclose(np.loadtxt(out / "intrinsic" / "intrinsic_color.txt")[:3, :3],
                               [[525, 0, 320], [0, 525, 240], [0, 0, 1]])
    for k, n in enumerate((0, 2)):
        d = cv2.imread(str(out / "depth" / f"{k}.png"), cv2.IMREAD_UNCHANGED)
        assert d[240, 320] == 1500 + 100 * n and d[240, 5] == 0  # the depth camera's narrower view: no depth
        np.testing.assert_allclose(np.loadtxt(out / "pose" / f"{k}.txt"), poses[n], atol=1e-9)
