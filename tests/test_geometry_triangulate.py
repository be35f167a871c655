"""Triangulation, depth lookup, scale ratios and PnP on synthetic points with known geometry."""

from __future__ import annotations

import cv2
import numpy as np

from dm_vo.geometry import (PnPConfig, SparseDepth, backproject, depth_at, scale_from_known_depth, solve_pnp, triangulate,
                            triangulate_pair)
from dm_vo.geometry.transforms import invert_pose, make_pose, rotation_angle_deg
from dm_vo.types import Intrinsics

K = Intrinsics(500.0, 500.0, 320.0, 240.0, 640, 480)


def _pose():
    R, _ = cv2.Rodrigues(np.array([0.01, -0.05, 0.02]))
    return R, np.array([0.4, 0.0, 0.05])


def test_triangulate_exact_and_masks():
    rng = np.random.default_rng(0)
    X = rng.uniform([-2, -1, 2], [2, 1, 6], (100, 3))
    R, t = _pose()
    X1 = X @ R.T + t
    Xt, ok = triangulate(R, t, X[:, :2] / X[:, 2:], X1[:, :2] / X1[:, 2:], min_angle_deg=0.5)
    assert ok.all() and np.abs(Xt - X).max() < 1e-8
    # A point behind camera 0 and a very far point (tiny ray angle) are rejected.
    Xb = np.array([[0.1, 0.1, -3.0], [0.0, 0.0, 1e4]])
    Xb1 = Xb @ R.T + t
    _, okb = triangulate(R, t, Xb[:, :2] / Xb[:, 2:], Xb1[:, :2] / Xb1[:, 2:], min_angle_deg=0.5)
    assert not okb.any()


def test_triangulate_pair_of_posed_cameras_in_pixels():
    rng = np.random.default_rng(2)
    X = rng.uniform([-2, -1, 2], [2, 1, 6], (80, 3))
    T_wa = make_pose(cv2.Rodrigues(np.array([0.02, 0.1, 0.0]))[0], [1.0, 0.5, -0.2])
    T_wb = T_wa @ make_pose(*_pose())
    Xw = X @ T_wa[:3, :3].T + T_wa[:3, 3]  # X was in camera a

    def project(T_wc, Kc):
        Xc = Xw @ invert_pose(T_wc)[:3, :3].T + invert_pose(T_wc)[:3, 3]
        return np.stack([Kc.fx * Xc[:, 0] / Xc[:, 2] + Kc.cx, Kc.fy * Xc[:, 1] / Xc[:, 2] + Kc.cy], 1)

    K2 = Intrinsics(250.0, 250.0, 160.0, 120.0, 320, 240)  # another camera
    uv_a, uv_b = project(T_wa, K), project(T_wb, K2)
    uv_b[:10] += 3.0  # 3 px off in b: over the 2 px bound
    Xt, ok = triangulate_pair(uv_a, uv_b, T_wa, T_wb, K, K2, min_parallax_deg=0.5, max_reproj_px=2.0)
    assert not ok[:10].any() and ok[10:].all() and np.abs(Xt[10:] - Xw[10:]).max() < 1e-6
    # the same points as the relative triangulation (camera a = [I|0]), moved into the world
    T_ba = invert_pose(T_wb) @ T_wa
    Xr, okr = triangulate(T_ba[:3, :3], T_ba[:3, 3], (uv_a - [K.cx, K.cy]) / K.fx, (uv_b - [K2.cx, K2.cy]) / K2.fx, 0.5)
    np.testing.assert_allclose(Xr[10:] @ T_wa[:3, :3].T + T_wa[:3, 3], Xt[10:], atol=1e-6)
    assert okr[10:].all()
    empty, none = triangulate_pair(np.zeros((0, 2)), np.zeros((0, 2)), T_wa, T_wb, K, K2, 1.0, 2.0)
    assert empty.shape == (0, 3) and none.shape == (0,)


def test_depth_at_other_resolution_and_edges():
    depth = np.full((240, 320), 2.0, np.float32)
    depth[:, 160:] = 4.0  # a depth discontinuity in the middle
    depth[10:20, 10:20] = 0.0  # invalid
    z = depth_at(depth, np.array([[100.0, 100.0], [500.0, 300.0], [319.0, 200.0], [30.0, 30.0], [-5.0, 3.0]]), (640, 480))
    assert z[0] == 2.0 and z[1] == 4.0
    assert z[2] == 0.0  # on the edge: ambiguous
    assert z[3] == 0.0 and z[4] == 0.0


def test_sparse_depth_lookup_radius():
    sd = SparseDepth(np.array([[10.0, 10.0], [100.0, 50.0]]), np.array([1.5, 3.0]))
    z = sd.lookup(np.array([[10.4, 10.2], [103.0, 50.0], [100.0, 50.0]]), radius_px=1.5)
    assert np.allclose(z, [1.5, 0.0, 3.0])
    assert len(SparseDepth(np.zeros((0, 2)), np.zeros(0)).lookup(np.zeros((3, 2)))) == 3


def test_scale_from_known_depth_is_robust():
    rng = np.random.default_rng(1)
    z_unit = rng.uniform(1, 5, 200)
    z_known = 0.37 * z_unit * (1 + rng.normal(0, 0.01, 200))
    z_known[:40] = rng.uniform(0.1, 10, 40)  # outliers
    s, n, spread = scale_from_known_depth(z_known, z_unit)
    assert abs(s - 0.37) < 0.005 and n >= 150 and spread < 0.05
    s, n, _ = scale_from_known_depth(z_known[:5], z_unit[:5])
    assert np.isnan(s)


def test_backproject_roundtrip():
    X = np.array([[0.5, -0.2, 2.0], [1.0, 1.0, 4.0]])
    assert np.allclose(backproject(X[:, :2] / X[:, 2:], X[:, 2]), X)


def test_pnp_with_outliers_and_guess():
    rng = np.random.default_rng(2)
    X = rng.uniform([-2, -1, 2], [2, 1, 6], (300, 3))
    R, t = _pose()
    X1 = X @ R.T + t
    uv = np.column_stack((X1[:, 0] / X1[:, 2] * 500 + 320, X1[:, 1] / X1[:, 2] * 500 + 240)) + rng.normal(0, 0.3, (300, 2))
    out = rng.random(300) < 0.3
    uv[out] = rng.uniform([0, 0], [640, 480], (int(out.sum()), 2))
    for guess in (None, (R, t * 1.05)):
        r = solve_pnp(X, uv, K, PnPConfig(), *(guess or (None, None)))
        assert r.ok and rotation_angle_deg(r.R.T @ R) < 0.1 and np.linalg.norm(r.t - t) < 0.01
        assert (r.inliers & out).sum() <= 2 and r.rms_px < 1.0
    assert not solve_pnp(X[:4], uv[:4], K).ok
