"""Tracking against the local map: landmarks of a window solve, associated through a keyframe's keypoints, give a
frame's pose to sub-millimetre under pixel noise; wrong matches are rejected; too few landmarks answer "not ok"."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from dm_vo.geometry.transforms import invert_pose, make_pose
from dm_vo.tracking.local_map import (LocalMap, LocalMapTrackingConfig, PosePrior, prior_distance, refine_pose,
                                      track)
from dm_vo.types import Intrinsics

INTR = Intrinsics(500.0, 500.0, 319.5, 239.5, 640, 480)
DIST = Intrinsics(517.3, 516.5, 318.6, 255.3, 640, 480, (0.2624, -0.9531, -0.0054, 0.0026, 1.1633))  # TUM fr1


def pose(rvec, t) -> np.ndarray:
    return make_pose(cv2.Rodrigues(np.asarray(rvec, np.float64))[0], np.asarray(t, np.float64))


def project(T_wc: np.ndarray, X: np.ndarray, intr: Intrinsics) -> np.ndarray:
    T = invert_pose(T_wc)
    rvec = cv2.Rodrigues(T[:3, :3])[0]
    dist = None if intr.dist is None else np.asarray(intr.dist)
    return cv2.projectPoints(X, rvec, T[:3, 3], intr.K, dist)[0].reshape(-1, 2)


def setup(n=400, seed=0, intr=INTR):
    """World landmarks in front of a keyframe (pose P_kf), a frame 4 cm away, and their exact projections."""
    rng = np.random.default_rng(seed)
    P_kf = pose([0.02, -0.05, 0.01], [0.3, -0.1, 0.2])
    Xc = np.column_stack((rng.uniform(-1.2, 1.2, n), rng.uniform(-0.9, 0.9, n), rng.uniform(1.5, 3.5, n)))
    X = Xc @ P_kf[:3, :3].T + P_kf[:3, 3]
    T_kc = pose([0.01, 0.03, -0.02], [0.04, 0.01, -0.015])
    uv_kf, uv_fr = project(P_kf, X, intr), project(P_kf @ T_kc, X, intr)
    inside = np.all((uv_kf > 2) & (uv_kf < [intr.width - 3, intr.height - 3]), axis=1)
    inside &= np.all((uv_fr > 2) & (uv_fr < [intr.width - 3, intr.height - 3]), axis=1)
    return P_kf, X[inside], T_kc, uv_kf[inside], uv_fr[inside], rng


def make_map(P_kf, X, uv_kf, kf_id=7) -> LocalMap:
    lm = LocalMap(assoc_px=1.5)
    lm.update({kf_id: P_kf}, X, np.full(len(X), kf_id), np.arange(len(X)), uv_kf)
    return lm


def trans_err(T, T_gt) -> float:
    return float(np.linalg.norm(T[:3, 3] - T_gt[:3, 3]))


def rot_err_deg(T, T_gt) -> float:
    return float(np.degrees(np.linalg.norm(cv2.Rodrigues((invert_pose(T_gt) @ T)[:3, :3])[0])))


@pytest.mark.parametrize("intr", [INTR, DIST], ids=["pinhole", "distorted"])
def test_pose_recovered_to_sub_millimetre_with_pixel_noise(intr):
    P_kf, X, T_kc, uv_kf, uv_fr, rng = setup(intr=intr)
    lm = make_map(P_kf, X, uv_kf)
    # The tracking matches: the keyframe's keypoints (jittered by a detector-free matcher's fraction of a pixel)
    # and the frame's keypoints with 0.3 px noise.
    kp0 = uv_kf + rng.normal(0, 0.2, uv_kf.shape)
    kp1 = uv_fr + rng.normal(0, 0.3, uv_fr.shape)
    Xk = lm.points(7, kp0)
    assert np.all(np.isfinite(Xk))
    np.testing.assert_allclose(Xk, (X - P_kf[:3, 3]) @ P_kf[:3, :3], atol=1e-9)  # in the keyframe's camera
    guess = T_kc @ pose([0.01, 0, 0], [0.01, -0.01, 0.005])
    res = track(Xk, kp1, intr, LocalMapTrackingConfig(), guess)
    assert res.ok and res.landmarks == len(X)
    assert trans_err(res.T_kc, T_kc) < 1e-3  # sub-millimetre
    assert rot_err_deg(res.T_kc, T_kc) < 0.02
    assert res.num_inliers > 0.95 * len(X) and res.rms_px < 0.6


def test_wrong_matches_are_rejected():
    P_kf, X, T_kc, uv_kf, uv_fr, rng = setup(seed=1)
    lm = make_map(P_kf, X, uv_kf)
    kp1 = uv_fr + rng.normal(0, 0.3, uv_fr.shape)
    bad = rng.random(len(kp1)) < 0.35
    kp1[bad] = rng.uniform([5, 5], [634, 474], (bad.sum(), 2))  # wrong matches anywhere in the image
    res = track(lm.points(7, uv_kf), kp1, INTR, LocalMapTrackingConfig())
    assert res.ok
    assert trans_err(res.T_kc, T_kc) < 1e-3
    far = np.linalg.norm(kp1 - uv_fr, axis=1) > 3.0
    assert not np.any(res.inliers & far)  # no wrong match kept
    assert res.inliers[~bad].mean() > 0.9


def test_refinement_moves_a_perturbed_pose_to_the_solution():
    P_kf, X, T_kc, uv_kf, uv_fr, rng = setup(seed=2)
    Xk = (X - P_kf[:3, 3]) @ P_kf[:3, :3]
    start = invert_pose(T_kc @ pose([0.005, -0.004, 0.003], [0.01, 0.008, -0.01]))
    refined = refine_pose(Xk, uv_fr, INTR, start, LocalMapTrackingConfig())
    assert refined is not None
    assert trans_err(invert_pose(refined.T_ck), T_kc) < 1e-6


def test_unknown_keyframe_far_keypoints_and_too_few_landmarks():
    P_kf, X, T_kc, uv_kf, uv_fr, _ = setup(n=60, seed=3)
    lm = make_map(P_kf, X, uv_kf)
    assert 7 in lm and 8 not in lm
    assert np.isnan(lm.points(8, uv_kf)).all()  # a keyframe outside the window has no landmarks
    assert np.isnan(lm.points(7, uv_kf + 5.0)).all()  # keypoints that are no observation: none either
    few = lm.points(7, uv_kf)
    few[20:] = np.nan
    res = track(few, uv_fr, INTR, LocalMapTrackingConfig(min_landmarks=30))
    assert not res.ok and res.landmarks == 20 and "20" in res.reason
    assert res.inliers.shape == (len(uv_fr),) and not res.inliers.any()


def test_update_replaces_the_map_and_drops_points_behind_the_camera():
    P_kf, X, T_kc, uv_kf, uv_fr, _ = setup(seed=4)
    lm = make_map(P_kf, X, uv_kf)
    behind = P_kf @ pose([0, np.pi, 0], [0, 0, 0])  # the same centre, looking the other way
    lm.update({3: behind}, X, np.full(len(X), 3), np.arange(len(X)), uv_kf)
    assert 7 not in lm and 3 not in lm  # replaced; every landmark behind keyframe 3


def _noisy_track(seed, prior=None, noise_px=1.5, **cfg):
    P_kf, X, T_kc, uv_kf, uv_fr, rng = setup(n=120, seed=seed)
    Xk = (X - P_kf[:3, 3]) @ P_kf[:3, :3]
    kp1 = uv_fr + rng.normal(0, noise_px, uv_fr.shape)
    cfg = LocalMapTrackingConfig(reproj_px=4.0, sigma_px=noise_px, kernel_k=3.0, **cfg)
    return T_kc, track(Xk, kp1, INTR, cfg, T_kc, prior=(lambda _: prior(T_kc)) if prior else None)


def _prior(offset_m, sigma_m, sigma_rad=1e-4):
    info = np.diag([sigma_rad ** -2] * 3 + [sigma_m ** -2] * 3)
    return lambda T_kc: PosePrior(T_kc @ pose([0, 0, 0], [offset_m, 0, 0]), info)


def test_an_agreeing_prior_is_fused_and_pulls_the_pose_to_it():
    errs = {"alone": [], "fused": []}
    for seed in range(5):
        T_kc, alone = _noisy_track(seed)
        _, fused = _noisy_track(seed, _prior(0.0, 2e-4))
        assert alone.ok and np.isnan(alone.prior_chi2) and not alone.fused
        assert fused.ok and fused.fused and fused.prior_chi2 <= 16.8
        errs["alone"].append(trans_err(alone.T_kc, T_kc))
        errs["fused"].append(trans_err(fused.T_kc, T_kc))
    # 1.5 px noise on 120 points leaves millimetres; a 0.2 mm prior takes the pose to a fraction of a millimetre
    assert np.mean(errs["alone"]) > 1e-3 > 3 * np.mean(errs["fused"])


def test_a_prior_that_disagrees_leaves_the_projections_pose():
    for seed in range(3):
        T_kc, alone = _noisy_track(seed)
        _, biased = _noisy_track(seed, _prior(0.03, 2e-4))  # 3 cm off, claiming 0.2 mm
        assert biased.ok and not biased.fused and biased.prior_chi2 > 16.8
        np.testing.assert_allclose(biased.T_kc, alone.T_kc, atol=1e-12)


def test_prior_distance_is_the_mahalanobis_distance_under_both_covariances():
    T = pose([0.01, 0.02, -0.01], [0.1, 0.0, 0.2])
    d = np.array([0.0, 0.0, 0.0, 0.003, 0.0, 0.0])  # 3 mm along x in the pose's own frame
    prior = PosePrior(T @ pose([0, 0, 0], d[3:]), np.diag([1e6] * 3 + [(1e-3) ** -2] * 3))
    cov = np.diag([1e-6] * 3 + [(2e-3) ** 2] * 3)
    # 3 mm under sigma^2 = 1 + 4 mm^2: 9 / 5
    assert prior_distance(T, cov, prior) == pytest.approx(9 / 5, rel=1e-6)
