"""Relative pose estimation from matches, pose errors and pose AUC, as in the SuperGlue / LoFTR evaluations.

Conventions follow that protocol exactly so numbers are comparable with published tables:
- keypoints are normalised with each image's K; the RANSAC threshold in pixels is divided by the mean focal
  length, computed over (fx of K0, fy of K1) as SuperGlue does;
- ``cv2.findEssentialMat`` (RANSAC, confidence 0.99999) then ``cv2.recoverPose`` on each returned E, keeping the
  one with most cheirality inliers;
- error = max(rotation angle error, translation direction angle error), the latter folded with
  min(e, 180 - e) because E fixes t only up to sign; a failed estimate has infinite error;
- AUC at thresholds (degrees) integrates the recall curve with the trapezoid rule and divides by the threshold.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

_trapezoid = getattr(np, "trapezoid", None) or np.trapz  # numpy < 2 names it trapz
_RANSAC_TRIES = 3


@dataclass
class PoseEstimate:
    R: np.ndarray  # [3,3] rotation of camera 1 w.r.t. camera 0 (x1 = R x0 + t)
    t: np.ndarray  # [3] unit translation direction
    inliers: np.ndarray  # bool [K] RANSAC inliers among the input matches


def normalize_keypoints(kpts: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Pixel coordinates [N,2] to normalised camera coordinates with intrinsics K."""
    kpts = np.asarray(kpts, dtype=np.float64)
    return (kpts - K[[0, 1], [2, 2]][None]) / K[[0, 1], [0, 1]][None]


def match_order(num_matches: int, pair_index: int, seed_index: int) -> np.ndarray:
    """Order in which RANSAC sees a pair's matches: as given for seed 0, a fixed shuffle per (pair, seed) after.

    OpenCV 5's ``findEssentialMat`` ignores ``cv2.setRNGSeed``: its sampler is seeded inside each call, so the
    same matches always give the same pose, and only the order of the matches changes which samples it draws.
    """
    if seed_index == 0:
        return np.arange(num_matches)
    return np.random.default_rng([pair_index, seed_index]).permutation(num_matches)


def estimate_relative_pose(kpts0: np.ndarray, kpts1: np.ndarray, K0: np.ndarray, K1: np.ndarray,
                           thresh_px: float = 0.5, conf: float = 0.99999) -> PoseEstimate | None:
    """Essential-matrix RANSAC + cheirality; None when fewer than 5 matches or no E is found."""
    if len(kpts0) < 5:
        return None
    K0 = np.asarray(K0, dtype=np.float64)
    K1 = np.asarray(K1, dtype=np.float64)
    f_mean = float(np.mean([K0[0, 0], K1[1, 1]]))
    norm_thresh = thresh_px / f_mean
    n0 = normalize_keypoints(kpts0, K0)
    n1 = normalize_keypoints(kpts1, K1)
    # OpenCV 5.1's 5-point solver can assert on a degenerate sample. The same matches in the same order draw the
    # same samples (findEssentialMat seeds its sampler in each call), so a retry shuffles them (``match_order``)
    # and maps the inlier mask back. Still failing after _RANSAC_TRIES: a failed pair.
    for attempt in range(_RANSAC_TRIES):
        order = match_order(len(n0), 0, attempt)
        try:
            E, mask = cv2.findEssentialMat(n0[order], n1[order], np.eye(3), threshold=norm_thresh, prob=conf,
                                           method=cv2.RANSAC)
            break
        except cv2.error:
            continue
    else:
        return None
    if E is None or mask is None:
        return None
    mask[order] = mask.copy()
    best, best_n = None, 0
    for k in range(E.shape[0] // 3):
        E_k = E[3 * k : 3 * k + 3]
        n, R, t, _ = cv2.recoverPose(E_k, n0, n1, np.eye(3), 1e9, mask=mask.copy())
        if n > best_n:
            best_n = n
            best = PoseEstimate(R, t[:, 0], mask.ravel() > 0)
    return best


def angle_error_mat_deg(R1: np.ndarray, R2: np.ndarray) -> float:
    """Angle of R1^T R2 in degrees (arccos of the clipped trace, as the reference code)."""
    cos = (np.trace(R1.T @ R2) - 1.0) / 2.0
    return float(np.rad2deg(np.abs(np.arccos(np.clip(cos, -1.0, 1.0)))))


def angle_error_vec_deg(v1: np.ndarray, v2: np.ndarray) -> float:
    n = np.linalg.norm(v1) * np.linalg.norm(v2)
    if n == 0:
        return float("inf")
    return float(np.rad2deg(np.arccos(np.clip(np.dot(v1, v2) / n, -1.0, 1.0))))


def relative_pose_error(T_0to1: np.ndarray, R: np.ndarray, t: np.ndarray) -> tuple[float, float]:
    """(rotation error, translation-direction error) in degrees of an estimate against GT T_0to1."""
    err_t = angle_error_vec_deg(t, T_0to1[:3, 3])
    err_t = min(err_t, 180.0 - err_t)
    err_R = angle_error_mat_deg(R, T_0to1[:3, :3])
    return err_R, err_t


def pose_auc(errors, thresholds=(5.0, 10.0, 20.0)) -> list[float]:
    """Area under the recall-vs-error curve up to each threshold, normalised to [0, 1] (x100 for percent)."""
    errors = np.sort(np.asarray(errors, dtype=np.float64))
    if errors.size == 0:
        return [0.0 for _ in thresholds]
    recall = (np.arange(len(errors)) + 1) / len(errors)
    errors = np.r_[0.0, errors]
    recall = np.r_[0.0, recall]
    aucs = []
    for thr in thresholds:
        last = int(np.searchsorted(errors, thr))
        r = np.r_[recall[:last], recall[last - 1]]
        e = np.r_[errors[:last], thr]
        aucs.append(float(_trapezoid(r, x=e) / thr))
    return aucs


def skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def epipolar_error(kpts0: np.ndarray, kpts1: np.ndarray, T_0to1: np.ndarray, K0: np.ndarray,
                   K1: np.ndarray) -> np.ndarray:
    """Squared symmetric epipolar distance in normalised coordinates (SuperGlue's definition), per match."""
    if len(kpts0) == 0:
        return np.zeros((0,))
    n0 = normalize_keypoints(kpts0, K0)
    n1 = normalize_keypoints(kpts1, K1)
    h0 = np.concatenate([n0, np.ones_like(n0[:, :1])], axis=1)
    h1 = np.concatenate([n1, np.ones_like(n1[:, :1])], axis=1)
    E = skew(T_0to1[:3, 3]) @ T_0to1[:3, :3]
    Ep0 = h0 @ E.T
    p1Ep0 = np.sum(h1 * Ep0, axis=-1)
    Etp1 = h1 @ E
    with np.errstate(divide="ignore", invalid="ignore"):
        d = p1Ep0**2 * (1.0 / (Ep0[:, 0] ** 2 + Ep0[:, 1] ** 2) + 1.0 / (Etp1[:, 0] ** 2 + Etp1[:, 1] ** 2))
    return np.nan_to_num(d, nan=np.inf)


def reprojection_error_with_depth(kpts0: np.ndarray, kpts1: np.ndarray, depth0: np.ndarray, T_0to1: np.ndarray,
                                  K0: np.ndarray, K1: np.ndarray) -> np.ndarray:
    """Pixel distance between kpts1 and kpts0 lifted with depth0 (metres, 0 invalid) and projected into image 1.

    depth0 must have the resolution K0 describes. Matches without valid depth get NaN.
    """
    out = np.full(len(kpts0), np.nan)
    if len(kpts0) == 0:
        return out
    h, w = depth0.shape[:2]
    xi = np.clip(np.round(kpts0[:, 0]).astype(int), 0, w - 1)
    yi = np.clip(np.round(kpts0[:, 1]).astype(int), 0, h - 1)
    z = depth0[yi, xi].astype(np.float64)
    ok = z > 0
    if not np.any(ok):
        return out
    n0 = normalize_keypoints(kpts0[ok], K0)
    X0 = np.concatenate([n0 * z[ok, None], z[ok, None]], axis=1)
    X1 = X0 @ T_0to1[:3, :3].T + T_0to1[:3, 3]
    front = X1[:, 2] > 1e-6
    proj = np.full((len(X1), 2), np.nan)
    proj[front] = (X1[front, :2] / X1[front, 2:3]) * K1[[0, 1], [0, 1]] + K1[[0, 1], [2, 2]]
    out[ok] = np.linalg.norm(proj - np.asarray(kpts1, np.float64)[ok], axis=1)
    return out
