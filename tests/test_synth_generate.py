"""Generator API, determinism, trajectories and camera effects."""

from __future__ import annotations

import numpy as np
import pytest

from dm_vo.geometry.transforms import invert_pose, rotation_angle_deg
from dm_vo.synth import generate_sequence, make_sequence
from dm_vo.synth.photometric import PhotometricConfig, exposure_curve, motion_blur
from dm_vo.synth.textures import list_photos, pick_textures


def test_frames_have_everything():
    frames = generate_sequence(4, size=(80, 60), seed=1, textures="procedural")
    assert len(frames) == 4
    for i, f in enumerate(frames):
        assert f.index == i and f.timestamp == pytest.approx(i / 30)
        assert f.image.shape == (60, 80, 3) and f.image.dtype == np.uint8
        assert f.depth.shape == (60, 80) and f.depth.dtype == np.float32 and np.all(f.depth > 0.05)
        assert f.gt_pose.shape == (4, 4) and np.allclose(f.gt_pose[:3, :3] @ f.gt_pose[:3, :3].T, np.eye(3))
        assert (f.intrinsics.width, f.intrinsics.height) == (80, 60)
    assert frames[0].image.std() > 10  # textured, not blank


def test_same_seed_same_output_different_seed_different():
    a = generate_sequence(3, size=(64, 48), seed=7, textures="procedural")
    b = generate_sequence(3, size=(64, 48), seed=7, textures="procedural")
    c = generate_sequence(3, size=(64, 48), seed=8, textures="procedural")
    for fa, fb in zip(a, b):
        np.testing.assert_array_equal(fa.image, fb.image)
        np.testing.assert_array_equal(fa.depth, fb.depth)
        np.testing.assert_array_equal(fa.gt_pose, fb.gt_pose)
    assert not np.array_equal(a[0].image, c[0].image)
    assert not np.allclose(a[0].gt_pose, c[0].gt_pose)


def test_seed_fixes_the_scene_independently_of_effects():
    a = make_sequence(3, size=(64, 48), seed=2, textures="procedural")
    b = make_sequence(3, size=(64, 48), seed=2, textures="procedural", clean=True)
    np.testing.assert_array_equal(a.poses, b.poses)
    np.testing.assert_array_equal(a.render(1).depth, b.render(1).depth)


def _speeds(poses):
    rel = [invert_pose(poses[i]) @ poses[i + 1] for i in range(len(poses) - 1)]
    return np.array([np.linalg.norm(T[:3, 3]) for T in rel]), np.array([rotation_angle_deg(T[:3, :3]) for T in rel])


def test_trajectory_motion_is_handheld_like():
    seq = make_sequence(150, size=(32, 24), seed=3, textures="procedural")
    trans, rot = _speeds(seq.poses)
    assert 0.003 < np.median(trans) < 0.03  # ~0.3 m/s at 30 fps
    assert 0.2 < np.median(rot) < 2.0
    assert trans.max() > 1.8 * np.median(trans)  # fast-motion bursts
    # the camera stays inside the room and outside every object
    for p in seq.poses[:, :3, 3]:
        assert seq.scene.room.contains(p, margin=-0.3)
        assert not any(b.contains(p, margin=0.2) for b in seq.scene.boxes[1:])


def test_static_and_pure_rotation_segments():
    seq = make_sequence(120, size=(32, 24), seed=4, textures="procedural", static=True, pure_rotation=True, fast_motion=0.0)
    trans, rot = _speeds(seq.poses)
    static = (trans < 1e-9) & (rot < 1e-4)
    pure_rot = (trans < 1e-9) & (rot > 0.1)
    assert static.sum() >= 8
    assert pure_rot.sum() >= 15


def test_loop_returns_to_start():
    seq = make_sequence(90, size=(32, 24), seed=5, textures="procedural", loop=True)
    T = invert_pose(seq.poses[0]) @ seq.poses[-1]
    assert np.linalg.norm(T[:3, 3]) < 1e-6 and rotation_angle_deg(T[:3, :3]) < 1e-4
    trans, _ = _speeds(seq.poses)
    assert trans.sum() > 0.5  # it went somewhere


def test_unknown_option_and_bad_sizes():
    with pytest.raises(TypeError, match="unknown synth option"):
        make_sequence(2, size=(32, 24), bogus=1)
    with pytest.raises(ValueError):
        make_sequence(0, size=(32, 24))
    with pytest.raises(ValueError):
        make_sequence(2, size=(8, 8))


def test_camera_effects():
    cfg = PhotometricConfig(exposure=0.4, exposure_steps=1)
    g = exposure_curve(np.random.default_rng(0), 100, cfg)
    assert g.min() < 0.95 and g.max() > 1.05 and np.all(g > 0)
    clean = make_sequence(3, size=(64, 48), seed=9, textures="procedural", clean=True)
    noisy = make_sequence(3, size=(64, 48), seed=9, textures="procedural", noise_sigma=8.0, motion_blur=0.0, exposure=0.0,
                          vignetting=0.0, shot_noise=0.0)
    diff = noisy.frame(1).image.astype(float) - clean.frame(1).image
    assert 5.0 < diff.std() < 11.0
    img = np.zeros((20, 40, 3), np.uint8)
    img[:, 20:] = 200
    flow = np.zeros((20, 40, 2), np.float32)
    flow[..., 0] = 8.0
    blurred = motion_blur(img, flow, 9)
    assert 0 < blurred[10, 20, 0] < 200 and blurred[10, 2, 0] == 0  # the edge smears, flat areas stay
    jq = make_sequence(2, size=(64, 48), seed=9, textures="procedural", clean=True, jpeg_quality=20)
    assert not np.array_equal(jq.frame(0).image, clean.frame(0).image)


def test_textures_without_photos(tmp_path):
    rng = np.random.default_rng(0)
    tex = pick_textures(rng, 5, "auto", photo_dir=tmp_path)  # empty folder: procedural + matplotlib samples
    assert len(tex) == 5 and all(t.levels[0].dtype == np.uint8 for t in tex)
    assert all(len(t.levels) >= 3 for t in tex)


def test_photo_listing_skips_non_photos(tmp_path):
    import cv2

    (tmp_path / "depth").mkdir()
    img = np.full((40, 40, 3), 128, np.uint8)
    cv2.imwrite(str(tmp_path / "a.jpg"), img)
    cv2.imwrite(str(tmp_path / "b.png"), img)
    cv2.imwrite(str(tmp_path / "depth" / "c.png"), img)
    (tmp_path / "notes.txt").write_text("x")
    cv2.imwrite(str(tmp_path / "d.JPG"), img)
    assert [p.rsplit("/", 1)[1] for p in list_photos(str(tmp_path))] == ["a.jpg", "b.png"]
