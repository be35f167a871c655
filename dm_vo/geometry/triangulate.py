"""Two-view triangulation with cheirality, ray-angle and reprojection checks: relative (VO, normalised coordinates)
or absolute (two posed cameras in pixels, map building). One implementation, ``cv2.triangulatePoints``."""

from __future__ import annotations

import cv2
import numpy as np

from dm_vo.geometry.transforms import invert_pose
from dm_vo.geometry.two_view import normalize_points
from dm_vo.types import Intrinsics


def _triangulate_posed(
    cam0: tuple[np.ndarray, np.ndarray],
    cam1: tuple[np.ndarray, np.ndarray],
    x0: np.ndarray,
    x1: np.ndarray,
    min_angle_deg: float,
    max_reproj: tuple[float, float] | None,
    min_depth: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Points in a frame ``w`` [N,3] seen at normalised ``x0``, ``x1`` by two cameras given as world-to-camera
    ``(R, t)``, and their validity: in front of both cameras (depth > ``min_depth``), ray angle at the point >=
    ``min_angle_deg``, reprojection error below ``max_reproj`` (normalised units, one per view)."""
    x0 = np.asarray(x0, np.float64).reshape(-1, 2)
    x1 = np.asarray(x1, np.float64).reshape(-1, 2)
    if len(x0) == 0:
        return np.zeros((0, 3)), np.zeros(0, bool)
    (R0, t0), (R1, t1) = [(np.asarray(R, np.float64), np.asarray(t, np.float64).reshape(3)) for R, t in (cam0, cam1)]
    Xh = cv2.triangulatePoints(np.hstack((R0, t0[:, None])), np.hstack((R1, t1[:, None])), x0.T, x1.T)
    w = Xh[3]
    good_w = np.abs(w) > 1e-12
    X = (Xh[:3] / np.where(good_w, w, 1.0)).T
    valid = good_w & np.all(np.isfinite(X), axis=1)
    X = np.where(valid[:, None], X, 0.0)
    X0 = X @ R0.T + t0
    X1 = X @ R1.T + t1
    valid &= (X0[:, 2] > min_depth) & (X1[:, 2] > min_depth)
    # Ray angle at the point between the two camera centres (-R^T t).
    r0 = X + R0.T @ t0
    r1 = X + R1.T @ t1
    cosang = np.sum(r0 * r1, axis=1) / np.maximum(np.linalg.norm(r0, axis=1) * np.linalg.norm(r1, axis=1), 1e-30)
    valid &= np.degrees(np.arccos(np.clip(cosang, -1.0, 1.0))) >= min_angle_deg
    if max_reproj is not None:
        with np.errstate(divide="ignore", invalid="ignore"):
            e0 = np.linalg.norm(X0[:, :2] / X0[:, 2:] - x0, axis=1)
            e1 = np.linalg.norm(X1[:, :2] / X1[:, 2:] - x1, axis=1)
        valid &= (e0 < max_reproj[0]) & (e1 < max_reproj[1])
    return X, valid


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
    thr = None if max_reproj is None else (max_reproj, max_reproj)
    return _triangulate_posed((np.eye(3), np.zeros(3)), (R, t), x0, x1, min_angle_deg, thr, 0.0)


def triangulate_pair(
    uv_a: np.ndarray, uv_b: np.ndarray, T_wa: np.ndarray, T_wb: np.ndarray, K_a: Intrinsics, K_b: Intrinsics,
    min_parallax_deg: float, max_reproj_px: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Triangulate matched pixels of two posed cameras (camera-to-world ``T_wa``, ``T_wb``).

    Returns world points [N,3] and a mask of the trustworthy ones (in front of both cameras, reprojection
    error below ``max_reproj_px`` in both images, rays at least ``min_parallax_deg`` apart).
    """
    na, nb = normalize_points(uv_a, K_a), normalize_points(uv_b, K_b)
    T_aw, T_bw = invert_pose(T_wa), invert_pose(T_wb)
    thr = (max_reproj_px / K_a.fx, max_reproj_px / K_b.fx)
    return _triangulate_posed((T_aw[:3, :3], T_aw[:3, 3]), (T_bw[:3, :3], T_bw[:3, 3]), na, nb, min_parallax_deg, thr, 1e-6)
