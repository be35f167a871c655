"""Rolling-shutter rectification: move keypoints and 3-D points from the instant their image row was read to the
frame's timestamp, so the global-shutter estimators (PnP, back-projection) see one camera pose per frame.

A rolling-shutter camera reads row ``y`` of an ``H``-row image at ``t + s(y)``, ``s(y) = ((y + 0.5) / H - 0.5) *
readout_s``: the timestamp is taken to be the middle row's. With the camera's body velocity ``(v, w)`` in its own
frame (``dm_vo.types.CameraVelocity``), the camera at ``t + s`` sits at ``Exp(s (v, w))`` in the frame of the
camera at ``t`` (first order), so a point ``X_row`` seen in row ``y`` is ``R(w s) X_row + v s`` in the frame of the
camera at ``t``. A Kinect v1 colour camera moving at 0.35 m/s and 20 deg/s is off by 4-5 mm and 0.3 deg per frame
without this (docs/vo.md, "Rolling shutter").
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from dm_vo.geometry.pnp import PnPConfig, PnPResult, reprojection_errors
from dm_vo.geometry.scale import backproject
from dm_vo.geometry.two_view import normalize_points
from dm_vo.types import CameraVelocity, Intrinsics


def is_rolling(intr: Intrinsics, velocity: CameraVelocity | None) -> bool:
    """Whether points of this camera and motion get rectified (a rolling shutter and a known velocity)."""
    return velocity is not None and intr.readout_s > 0.0


def row_offsets(kpts: np.ndarray, intr: Intrinsics) -> np.ndarray:
    """Seconds [N] between the frame's timestamp and the reading of each keypoint's row."""
    y = np.asarray(kpts, np.float64).reshape(-1, 2)[:, 1]
    return ((y + 0.5) / intr.height - 0.5) * intr.readout_s


def velocity_between(T_a: np.ndarray, T_b: np.ndarray, dt: float,
                     T_ref: np.ndarray | None = None) -> CameraVelocity | None:
    """Body velocity of a camera that moved from pose ``T_a`` to ``T_b`` (camera-to-world) in ``dt`` seconds,
    expressed in the camera frame ``T_ref`` (default ``T_b``: a backward difference at ``T_b``; the middle pose for
    a central difference); None for a non-positive ``dt``."""
    if not dt > 0.0:
        return None
    R_ref = (T_b if T_ref is None else T_ref)[:3, :3]
    w_a = Rotation.from_matrix(T_a[:3, :3].T @ T_b[:3, :3]).as_rotvec() / dt  # in the frame of T_a
    return CameraVelocity(R_ref.T @ (T_b[:3, 3] - T_a[:3, 3]) / dt, R_ref.T @ T_a[:3, :3] @ w_a)


def to_frame_time(X_row: np.ndarray, s: np.ndarray, velocity: CameraVelocity) -> np.ndarray:
    """Points [N,3] in the cameras of their rows (read ``s`` [N] seconds after the timestamp) into the camera at the
    timestamp."""
    R = Rotation.from_rotvec(np.outer(s, velocity.w)).as_matrix()  # [N,3,3]
    return np.einsum("nij,nj->ni", R, np.asarray(X_row, np.float64)) + np.outer(s, velocity.v)


def rectify_points(kpts: np.ndarray, depth: np.ndarray, intr: Intrinsics, velocity: CameraVelocity) -> np.ndarray:
    """The 3-D points [N,3] behind pixel keypoints [N,2] of a rolling-shutter image, with their depth [N] along the
    row camera's axis, in the camera at the frame's timestamp."""
    kpts = np.asarray(kpts, np.float64).reshape(-1, 2)
    return to_frame_time(backproject(normalize_points(kpts, intr), depth), row_offsets(kpts, intr), velocity)


def rectify_keypoints(kpts: np.ndarray, depth: np.ndarray, intr: Intrinsics, velocity: CameraVelocity) -> np.ndarray:
    """Pixel keypoints [N,2] of a rolling-shutter image, with their depth [N] along the row camera's axis, as a
    global-shutter pinhole camera at the timestamp would see them: pixels of ``pinhole(intr)``."""
    X = rectify_points(kpts, depth, intr, velocity)
    z = np.where(np.abs(X[:, 2]) > 1e-12, X[:, 2], 1e-12)
    return np.column_stack((intr.fx * X[:, 0] / z + intr.cx, intr.fy * X[:, 1] / z + intr.cy))


def pinhole(intr: Intrinsics) -> Intrinsics:
    """The same camera without distortion and with a global shutter (what rectified keypoints live in)."""
    return Intrinsics(intr.fx, intr.fy, intr.cx, intr.cy, intr.width, intr.height)


def refine_pnp(pnp: PnPResult, pts3d: np.ndarray, kpts: np.ndarray, intr: Intrinsics, velocity: CameraVelocity,
               cfg: PnPConfig, iterations: int = 2, min_kept: float = 0.8) -> PnPResult:
    """A PnP pose (``x_cam = R X + t``) re-solved with the frame's keypoints rectified to its timestamp: each
    keypoint's depth comes from the current pose, the LM refinement runs on the rectified pixels, and the inliers
    are re-counted on them. Returns ``pnp`` unchanged when the refinement fails or keeps fewer than
    ``min_kept`` of its inliers (a wrong velocity makes the rectified keypoints disagree)."""
    pts3d = np.asarray(pts3d, np.float64).reshape(-1, 3)
    cam = pinhole(intr)
    R, t, inl = pnp.R, pnp.t, pnp.inliers
    for _ in range(iterations):
        z = (pts3d @ R.T + t)[:, 2]
        if np.count_nonzero(inl & (z > 0)) < cfg.min_inliers:
            return pnp
        obs = rectify_keypoints(kpts, np.maximum(z, 1e-6), intr, velocity)
        sel = inl & (z > 0)
        rvec, tvec = cv2.Rodrigues(R)[0], t.reshape(3, 1).astype(np.float64)
        try:
            rvec, tvec = cv2.solvePnPRefineLM(pts3d[sel], obs[sel], cam.K, None, rvec, tvec)
        except cv2.error:
            return pnp
        R, t = cv2.Rodrigues(rvec)[0], tvec.reshape(3)
        err = reprojection_errors(R, t, pts3d, obs, cam)
        inl = err < cfg.reproj_px
    if inl.sum() < max(cfg.min_inliers, min_kept * pnp.num_inliers):
        return pnp
    return PnPResult(True, R, t, inl, float(np.sqrt(np.mean(err[inl] ** 2))))
