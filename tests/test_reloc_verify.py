"""Each answer check of dm_vo/reloc/verify.py passes on a true configuration and fails on the one it exists for."""

from __future__ import annotations

import numpy as np
import pytest

from dm_vo.geometry.pnp import PnPConfig
from dm_vo.geometry.transforms import invert_pose, make_pose
from dm_vo.reloc.keyframe_geometry import KeyframeGeometry
from dm_vo.reloc.localizer import LocalizerConfig
from dm_vo.reloc.verify import (PnPGate, agreement_check, ambiguous_focal_check, covisible_keyframes, dominant_plane,
                                facing_check, focal_check, inliers_at_focal, mirror_check, off_plane_check, pnp_gate,
                                spread_check)
from dm_vo.types import Intrinsics

K = Intrinsics(288.0, 288.0, 159.5, 119.5, 320, 240)


def _project(X: np.ndarray, T_cw: np.ndarray, K: Intrinsics) -> np.ndarray:
    Xc = X @ T_cw[:3, :3].T + T_cw[:3, 3]
    return np.stack([K.fx * Xc[:, 0] / Xc[:, 2] + K.cx, K.fy * Xc[:, 1] / Xc[:, 2] + K.cy], 1)


def _box_points(n: int = 300, seed: int = 0) -> np.ndarray:
    """Points with depth variation (2 to 4 m) in front of a camera at the origin looking down +z."""
    rng = np.random.default_rng(seed)
    z = rng.uniform(2.0, 4.0, n)
    return np.stack([rng.uniform(-0.45, 0.45, n) * z, rng.uniform(-0.35, 0.35, n) * z, z], 1)


def test_pnp_gate_passes_a_true_pose_and_says_why_not_otherwise():
    X = _box_points(200)
    T_cw = invert_pose(make_pose(np.eye(3), [0.2, -0.1, 0.0]))
    uv = _project(X, T_cw, K) + np.random.default_rng(1).normal(0, 0.3, (len(X), 2))
    gate = PnPGate(min_inliers=25, min_inlier_ratio=0.5, ransac_px=4.0, ransac_iters=500, max_reproj_rms_px=3.0)
    v = pnp_gate(X, uv, 250, K, gate, keyframe_id=7)
    assert v.ok and v.reason == "" and v.matches == 250 and v.with_3d == 200 and v.inlier_ratio > 0.95
    np.testing.assert_allclose(make_pose(v.pnp.R, v.pnp.t), T_cw, atol=0.02)
    assert gate.threshold_px(320) == 2.0 and gate.pnp_config(320).reproj_px == 2.0
    few = pnp_gate(X[:10], uv[:10], 20, K, gate, 7)
    assert not few.ok and "too few matches (20 < 25)" in few.reason
    no_3d = pnp_gate(X[:10], uv[:10], 100, K, gate, 7)
    assert not no_3d.ok and "too few matches with 3-D (10 of 100, need 25) on keyframe 7" in no_3d.reason
    noisy = uv.copy()
    noisy[:120] = np.random.default_rng(2).uniform(0, 320, (120, 2))  # 60 % outliers: ratio below 0.5
    low = pnp_gate(X, noisy, 200, K, gate, 7)
    assert not low.ok and low.pnp.ok and "inlier ratio too low" in low.reason


def test_facing_check_rejects_a_camera_behind_the_surface():
    X = np.stack([np.linspace(-1, 1, 50), np.zeros(50), np.full(50, 2.0)], 1)  # the plane z = 2
    normals = np.tile([0.0, 0.0, -1.0], (50, 1))  # facing the keyframe at the origin
    front = facing_check(normals, X, np.array([0.3, 0.0, 0.0]), 0.5, 10)
    behind = facing_check(normals, X, np.array([0.0, 0.0, 4.0]), 0.5, 10)
    assert front.passed and front.value == 1.0
    assert not behind.passed and behind.value == 0.0 and "behind" in behind.reason
    unknown = facing_check(np.full((50, 3), np.nan), X, np.array([0.0, 0.0, 4.0]), 0.5, 10)
    assert unknown.passed and unknown.skipped


def test_spread_check_rejects_a_small_cluster():
    rng = np.random.default_rng(1)
    spread = np.stack([rng.uniform(0, 320, 60), rng.uniform(0, 240, 60)], 1)
    cluster = np.stack([rng.uniform(100, 120, 60), rng.uniform(100, 115, 60)], 1)
    assert spread_check(spread, 320, 240, 0.04).passed
    c = spread_check(cluster, 320, 240, 0.04)
    assert not c.passed and c.value < 0.01 and "cover only" in c.reason
    assert not spread_check(spread[:2], 320, 240, 0.04).passed


def test_focal_check_finds_the_wrong_focal():
    X = _box_points()
    uv = _project(X, np.eye(4), K)
    cfg = PnPConfig(reproj_px=2.0, iterations=500, min_inliers=12)
    scales = [2 ** (k / 2) for k in range(-4, 5)]
    for given, expect_ok in [(K, True), (Intrinsics(1000.0, 1000.0, K.cx, K.cy, 320, 240), False)]:
        counts = {s: inliers_at_focal(X, uv, given, s, cfg) for s in scales}
        c = focal_check(counts, given.fx, 1.25, 10)
        assert c.passed == expect_ok, counts
        if not expect_ok:
            assert "better than the given 1000 px" in c.reason


def test_ambiguous_focal_check():
    assert ambiguous_focal_check(100, 40, 0.9).passed  # the map's focal explains far fewer matches: confirmed
    c = ambiguous_focal_check(100, 98, 0.9)  # a plane: either focal fits
    assert not c.passed and "check --intrinsics" in c.reason


def test_agreement_check_on_a_second_view():
    X = _box_points(seed=2)
    T_cw = invert_pose(make_pose(np.eye(3), np.array([0.1, 0.0, 0.0])))
    uv = _project(X, T_cw, K)
    ok = agreement_check(X, uv, T_cw[:3, :3], T_cw[:3, 3], K, 2.0, 12, 0.25, 7)
    assert ok.passed and ok.value == 1.0
    wrong = invert_pose(make_pose(np.eye(3), np.array([0.6, 0.0, 0.3])))
    bad = agreement_check(X, uv, wrong[:3, :3], wrong[:3, 3], K, 2.0, 12, 0.25, 7)
    assert not bad.passed and "keyframe (7) does not confirm" in bad.reason
    assert not agreement_check(np.zeros((0, 3)), np.zeros((0, 2)), np.eye(3), np.zeros(3), K, 2.0, 12, 0.25, 7).passed


def test_covisible_keyframes_nearest_first_and_only_those_that_see_the_points():
    X = _box_points(seed=3)
    looking_away = make_pose(np.diag([-1.0, 1.0, -1.0]), np.zeros(3))  # rotated 180 deg about y
    beside = make_pose(np.eye(3), np.array([0.2, 0.0, 0.0]))
    farther = make_pose(np.eye(3), np.array([-0.5, 0.0, 0.0]))
    kfs = [(1, np.eye(4), K), (2, looking_away, K), (3, farther, K), (4, beside, K)]
    assert covisible_keyframes(X, kfs, exclude=1, min_points=12, centre_w=np.zeros(3)) == [4, 3]
    assert covisible_keyframes(X, kfs, exclude=1, min_points=12, centre_w=np.array([-0.6, 0.0, 0.0])) == [3, 4]
    assert covisible_keyframes(X, kfs[:2], exclude=1, min_points=12) == []


def test_off_plane_check():
    rng = np.random.default_rng(4)
    plane = np.stack([rng.uniform(-1, 1, 200), rng.uniform(-1, 1, 200), np.full(200, 3.0)], 1)
    off = np.stack([rng.uniform(-1, 1, 40), rng.uniform(-1, 1, 40), rng.uniform(1.5, 2.5, 40)], 1)
    n, frac = dominant_plane(plane, 0.01)
    assert frac == 1.0 and abs(abs(n[2]) - 1) < 1e-9
    pts = np.concatenate([plane, off])
    agree_all = np.ones(len(pts), bool)
    mirror_like = np.concatenate([np.ones(200, bool), np.zeros(40, bool)])  # the plane fits, nothing else does
    assert off_plane_check(plane, pts, agree_all, 0.02, 8, 0.5).passed
    c = off_plane_check(plane, pts, mirror_like, 0.02, 8, 0.5)
    assert not c.passed and c.value == 0.0 and "contradict" in c.reason
    single = off_plane_check(plane, plane, np.ones(200, bool), 0.02, 8, 0.5)
    assert single.passed and single.skipped


def test_mirror_check():
    assert mirror_check(300, 60, 0.9).passed
    c = mirror_check(80, 400, 0.9)
    assert not c.passed and "mirrored" in c.reason
    assert not mirror_check(100, 95, 0.9).passed  # as good as its mirror: cannot tell


@pytest.mark.parametrize("sparse", [False, True])
def test_keyframe_normals_of_a_tilted_plane(sparse):
    Kk = Intrinsics(100.0, 100.0, 49.5, 39.5, 100, 80)
    # plane z = 2 + 0.5 x (camera frame): normal ~ (0.5, 0, -1) normalised, facing the camera
    uu, vv = np.meshgrid(np.arange(100.0), np.arange(80.0))
    x = (uu - Kk.cx) / Kk.fx
    depth = (2.0 / (1 - 0.5 * x)).astype(np.float32)
    if sparse:
        uv = np.stack([uu[::3, ::3].ravel(), vv[::3, ::3].ravel()], 1)
        g = KeyframeGeometry(0, np.eye(4), Kk, point_uv=uv, point_depth=depth[::3, ::3].ravel().astype(np.float64))
    else:
        g = KeyframeGeometry(0, np.eye(4), Kk, depth=depth)
    n = g.normals(np.array([[30.0, 40.0], [60.0, 30.0]]), LocalizerConfig())
    expect = np.array([0.5, 0.0, -1.0]) / np.linalg.norm([0.5, 0.0, -1.0])
    np.testing.assert_allclose(n, np.tile(expect, (2, 1)), atol=0.05)
