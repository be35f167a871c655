"""Two-view geometry on projected random 3-D points with known pose: accuracy, weighting, degeneracies."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from dm_vo.geometry import two_view
from dm_vo.geometry.transforms import angle_between_deg, rotation_angle_deg
from dm_vo.geometry.two_view import TwoViewConfig, estimate_relative_pose, normalize_points
from dm_vo.types import Intrinsics

K = Intrinsics(500.0, 500.0, 320.0, 240.0, 640, 480)


def project(X: np.ndarray, intr: Intrinsics = K) -> np.ndarray:
    return np.column_stack((X[:, 0] / X[:, 2] * intr.fx + intr.cx, X[:, 1] / X[:, 2] * intr.fy + intr.cy))


def scene(seed: int = 0, n: int = 400, noise: float = 0.5, outliers: float = 0.3, t=(0.3, 0.05, 0.02)):
    rng = np.random.default_rng(seed)
    X = rng.uniform([-3, -2, 3], [3, 2, 9], (n, 3))
    R, _ = cv2.Rodrigues(np.array([0.02, 0.1, -0.03]))
    t = np.asarray(t, float)
    k0 = project(X) + rng.normal(0, noise, (n, 2))
    k1 = project(X @ R.T + t) + rng.normal(0, noise, (n, 2))
    out = rng.random(n) < outliers
    k1[out] = rng.uniform([0, 0], [640, 480], (int(out.sum()), 2))
    conf = np.where(out, rng.uniform(0.05, 0.6, n), rng.uniform(0.4, 1.0, n))
    return k0, k1, conf, R, t, out


@pytest.mark.parametrize("method", ["prosac", "magsac", "ransac"])
def test_recovers_pose_with_outliers(method):
    k0, k1, conf, R, t, out = scene()
    r = estimate_relative_pose(k0, k1, conf, K, K, TwoViewConfig(method=method))
    assert r.ok and r.model == "essential"
    assert rotation_angle_deg(r.R.T @ R) < 0.2
    assert angle_between_deg(r.t, t) < 3.0
    assert abs(np.linalg.norm(r.t) - 1.0) < 1e-9
    assert (r.inliers & out).sum() <= 3 and (r.inliers & ~out).sum() > 0.9 * (~out).sum()
    assert r.rms_px < 1.0 and r.parallax_deg > 1.0


def test_confidence_weighting_improves_accuracy():
    """Noisy matches marked with low confidence must matter less in the weighted refinement."""
    errs_w, errs_u = [], []
    for seed in range(6):
        rng = np.random.default_rng(100 + seed)
        k0, k1, _, R, t, _ = scene(seed, noise=0.1, outliers=0.0)
        bad = rng.random(len(k0)) < 0.5
        k1 = k1.copy()
        k1[bad] += rng.normal(0, 1.0, (int(bad.sum()), 2))
        conf = np.where(bad, 0.05, 1.0)
        cfg = TwoViewConfig(method="magsac", threshold_px=3.0, huber_px=3.0)
        rw = estimate_relative_pose(k0, k1, conf, K, K, cfg)
        ru = estimate_relative_pose(k0, k1, np.ones(len(k0)), K, K, cfg)
        errs_w.append(angle_between_deg(rw.t, t) + rotation_angle_deg(rw.R.T @ R))
        errs_u.append(angle_between_deg(ru.t, t) + rotation_angle_deg(ru.R.T @ R))
    assert np.mean(errs_w) < 0.8 * np.mean(errs_u)


def test_pure_rotation_is_detected():
    k0, _, conf, R, _, _ = scene(outliers=0.0)
    rng = np.random.default_rng(5)
    X = np.column_stack(((k0 - [320, 240]) / 500.0, np.ones(len(k0)))) * 5.0
    k1 = project(X @ R.T) + rng.normal(0, 0.3, k0.shape)
    r = estimate_relative_pose(k0, k1, conf, K, K)
    assert r.ok and r.model == "rotation"
    assert np.all(r.t == 0)
    assert rotation_angle_deg(r.R.T @ R) < 0.2


def test_static_camera_does_not_raise():
    """Identical points make OpenCV 5's 5-point RANSAC assert; the result must be a rotation (identity)."""
    k0, _, _, _, _, _ = scene(outliers=0.0, noise=0.0)
    r = estimate_relative_pose(k0, k0.copy(), None, K, K, TwoViewConfig(method="ransac"))
    assert r.ok and r.model == "rotation" and rotation_angle_deg(r.R) < 1e-3


def test_cv2_error_in_solver_falls_back(monkeypatch):
    calls = []
    real = cv2.findEssentialMat

    def flaky(*args, **kwargs):
        calls.append(kwargs.get("method"))
        if len(calls) == 1:
            raise cv2.error("(-215:Assertion failed) std::abs(coeffs[n].re) + std::abs(coeffs[n].im) > DBL_EPS")
        return real(*args, **kwargs)

    monkeypatch.setattr(two_view.cv2, "findEssentialMat", flaky)
    k0, k1, conf, R, t, _ = scene()
    r = estimate_relative_pose(k0, k1, conf, K, K, TwoViewConfig(method="ransac"))
    assert len(calls) >= 2 and calls[0] == cv2.RANSAC
    assert r.ok and angle_between_deg(r.t, t) < 2.0


def test_collinear_and_too_few_matches_fail_cleanly():
    line = np.column_stack((np.linspace(10, 600, 40), np.full(40, 200.0)))
    r = estimate_relative_pose(line, line + [3.0, 0.0], None, K, K, TwoViewConfig(method="ransac"))
    assert not r.ok and "collinear" in r.reason
    k0, k1, conf, *_ = scene()
    r = estimate_relative_pose(k0[:5], k1[:5], conf[:5], K, K)
    assert not r.ok and r.num_inliers == 0


def test_planar_scene_is_flagged_and_pose_still_recovered():
    rng = np.random.default_rng(3)
    X = np.column_stack((rng.uniform(-3, 3, 400), rng.uniform(-2, 2, 400), np.full(400, 5.0)))
    R, _ = cv2.Rodrigues(np.array([0.02, 0.1, -0.03]))
    t = np.array([0.3, 0.05, 0.02])
    r = estimate_relative_pose(project(X) + rng.normal(0, 0.3, (400, 2)), project(X @ R.T + t) + rng.normal(0, 0.3, (400, 2)),
                               None, K, K)
    assert r.ok and r.model == "planar"
    assert rotation_angle_deg(r.R.T @ R) < 0.5 and angle_between_deg(r.t, t) < 3.0


def test_normalize_points_undistorts():
    intr = Intrinsics(520.9, 521.0, 325.1, 249.7, 640, 480, (0.2312, -0.7849, -0.0033, -0.0001, 0.9172))
    rng = np.random.default_rng(0)
    xn = rng.uniform(-0.4, 0.4, (50, 2))
    pix, _ = cv2.projectPoints(np.column_stack((xn, np.ones(50))), np.zeros(3), np.zeros(3), intr.K, np.array(intr.dist))
    back = normalize_points(pix.reshape(-1, 2), intr)
    assert np.abs(back - xn).max() < 1e-4


def test_refine_override_matches_config():
    """``refine=False`` is the unrefined estimate (what VO uses on plain tracking frames); ``refine=True``
    equals ``config.refine=True``; both recover the pose, the refined one at least as well on average."""
    errs = {False: [], True: []}
    for seed in range(4):
        k0, k1, conf, R, t, _ = scene(seed, noise=0.8)
        cfg = TwoViewConfig(refine=True)
        a = estimate_relative_pose(k0, k1, conf, K, K, cfg, refine=True)
        b = estimate_relative_pose(k0, k1, conf, K, K, cfg)
        assert np.allclose(a.R, b.R) and np.allclose(a.t, b.t)
        for ref in (False, True):
            r = estimate_relative_pose(k0, k1, conf, K, K, cfg, refine=ref)
            assert r.ok and rotation_angle_deg(r.R.T @ R) < 0.5 and angle_between_deg(r.t, t) < 6.0
            errs[ref].append(angle_between_deg(r.t, t) + rotation_angle_deg(r.R.T @ R))
    assert np.mean(errs[True]) <= np.mean(errs[False]) * 1.1
