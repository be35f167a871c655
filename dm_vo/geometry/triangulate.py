"""Two-view triangulation in normalised coordinates with cheirality, angle and reprojection checks."""

from __future__ import annotations

import cv2
import numpy as np


def triangulate(
    R: np.ndarray,
    t: np.ndarray,
    x0: np.ndarray,
    x1: np.ndarray,
    min_angle_deg: float = 1.0,
    max_reproj: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Triangulate normalised correspondences seen by camera 0 = [I|0] and camera 1 = [R|t].

    Returns points in camera-0 coordinates [N,3] and a validity mask [N]: in front of both cameras, ray
    angle at least ``min_angle_deg`` (well-conditioned depth) and, if given, reprojection error below
    ``max_reproj`` (normalised units) in both views.
    """
    x0 = np.asarray(x0, np.float64).reshape(-1, 2)
    x1 = np.asarray(x1, np.float64).reshape(-1, 2)
    n = len(x0)
    if n == 0:
        return np.zeros((0, 3)), np.zeros(0, bool)
    t = np.asarray(t, np.float64).reshape(3)
    P0 = np.hstack((np.eye(3), np.zeros((3, 1))))
    P1 = np.hstack((R, t.reshape(3, 1)))
    Xh = cv2.triangulatePoints(P0, P1, x0.T, x1.T)
    w = Xh[3]
    good_w = np.abs(w) > 1e-12
    X = (Xh[:3] / np.where(good_w, w, 1.0)).T
    X1 = X @ R.T + t
    valid = good_w & (X[:, 2] > 0) & (X1[:, 2] > 0) & np.all(np.isfinite(X), axis=1)
    # Ray angle at the point between the two camera centres.
    c1 = -R.T @ t
    r0 = X
    r1 = X - c1
    cosang = np.sum(r0 * r1, axis=1) / np.maximum(np.linalg.norm(r0, axis=1) * np.linalg.norm(r1, axis=1), 1e-30)
    angle = np.degrees(np.arccos(np.clip(cosang, -1.0, 1.0)))
    valid &= angle >= min_angle_deg
    if max_reproj is not None:
        with np.errstate(divide="ignore", invalid="ignore"):
            e0 = np.linalg.norm(X[:, :2] / X[:, 2:] - x0, axis=1)
            e1 = np.linalg.norm(X1[:, :2] / X1[:, 2:] - x1, axis=1)
        valid &= (e0 < max_reproj) & (e1 < max_reproj)
    return X, valid
