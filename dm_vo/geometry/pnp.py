"""Absolute pose from 3-D/2-D correspondences: ``cv2.solvePnPRansac`` then ``cv2.solvePnPRefineLM``.

Used by VO (keyframe structure -> current frame) and by relocalization (map points -> query image).
Returned poses map point coordinates into the camera: ``x_cam = R @ X + t``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import cv2
import numpy as np

from dm_vo.config_merge import NON_NEGATIVE, POSITIVE, Range, at_least
from dm_vo.types import Intrinsics


@dataclass
class PnPConfig:
    reproj_px: float = 2.0
    iterations: int = 300
    confidence: float = 0.999
    min_inliers: int = 12
    refine: bool = True
    ransac_max_points: int = 0  # RANSAC on at most this many evenly spaced points (0: all); inliers and LM use all

    RANGES: ClassVar[dict] = {  # checked by dm_vo.config_merge.merge_config
        "reproj_px": POSITIVE, "iterations": at_least(1), "confidence": Range(0, 1, lo_open=True),
        "min_inliers": at_least(4), "ransac_max_points": NON_NEGATIVE,
    }


@dataclass
class PnPResult:
    ok: bool
    R: np.ndarray = field(default_factory=lambda: np.eye(3))
    t: np.ndarray = field(default_factory=lambda: np.zeros(3))
    inliers: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    rms_px: float = float("inf")
    reason: str = ""

    @property
    def num_inliers(self) -> int:
        return int(np.count_nonzero(self.inliers))


def reprojection_errors(R: np.ndarray, t: np.ndarray, pts3d: np.ndarray, kpts: np.ndarray, intr: Intrinsics) -> np.ndarray:
    rvec, _ = cv2.Rodrigues(np.asarray(R, np.float64))
    dist = None if intr.dist is None else np.asarray(intr.dist, np.float64)
    proj, _ = cv2.projectPoints(np.asarray(pts3d, np.float64), rvec, np.asarray(t, np.float64).reshape(3, 1), intr.K, dist)
    err = np.linalg.norm(proj.reshape(-1, 2) - kpts, axis=1)
    behind = (np.asarray(pts3d) @ np.asarray(R).T + np.asarray(t).reshape(3))[:, 2] <= 0
    err[behind] = np.inf
    return err


def solve_pnp(
    pts3d: np.ndarray,
    kpts: np.ndarray,
    intr: Intrinsics,
    config: PnPConfig | None = None,
    R_init: np.ndarray | None = None,
    t_init: np.ndarray | None = None,
) -> PnPResult:
    """Robust PnP. An initial guess (e.g. from the essential matrix) seeds the iterative solver when given."""
    cfg = config or PnPConfig()
    pts3d = np.asarray(pts3d, np.float64).reshape(-1, 3)
    kpts = np.asarray(kpts, np.float64).reshape(-1, 2)
    n = len(pts3d)
    if n < max(cfg.min_inliers, 6):
        return PnPResult(False, inliers=np.zeros(n, bool), reason=f"{n} 3-D/2-D correspondences < {cfg.min_inliers}")
    dist = None if intr.dist is None else np.asarray(intr.dist, np.float64)
    use_guess = R_init is not None and t_init is not None
    rvec0 = cv2.Rodrigues(np.asarray(R_init, np.float64))[0] if use_guess else None
    tvec0 = np.asarray(t_init, np.float64).reshape(3, 1).copy() if use_guess else None
    sub = np.arange(n)
    if 0 < cfg.ransac_max_points < n:
        sub = np.linspace(0, n - 1, cfg.ransac_max_points).astype(int)
    try:
        ok, rvec, tvec, idx = cv2.solvePnPRansac(
            pts3d[sub], kpts[sub], intr.K, dist, rvec=rvec0, tvec=tvec0, useExtrinsicGuess=use_guess,
            iterationsCount=cfg.iterations, reprojectionError=cfg.reproj_px, confidence=cfg.confidence,
            flags=cv2.SOLVEPNP_ITERATIVE if use_guess else cv2.SOLVEPNP_SQPNP,
        )
    except cv2.error as e:
        return PnPResult(False, inliers=np.zeros(n, bool), reason=f"solvePnPRansac failed: {str(e).strip().splitlines()[-1]}")
    if not ok or idx is None or len(idx) < cfg.min_inliers:
        return PnPResult(False, inliers=np.zeros(n, bool), reason="too few PnP inliers")
    if len(sub) < n:
        inl = reprojection_errors(cv2.Rodrigues(rvec)[0], tvec.reshape(3), pts3d, kpts, intr) < cfg.reproj_px
    else:
        inl = np.zeros(n, bool)
        inl[idx.reshape(-1)] = True
    if inl.sum() < cfg.min_inliers:
        return PnPResult(False, inliers=np.zeros(n, bool), reason="too few PnP inliers")
    if cfg.refine:
        try:
            rvec, tvec = cv2.solvePnPRefineLM(pts3d[inl], kpts[inl], intr.K, dist, rvec, tvec)
        except cv2.error:
            pass
    R, _ = cv2.Rodrigues(rvec)
    t = tvec.reshape(3)
    err = reprojection_errors(R, t, pts3d, kpts, intr)
    inl = err < cfg.reproj_px
    if inl.sum() < cfg.min_inliers:
        return PnPResult(False, inliers=inl, reason="too few inliers after refinement")
    return PnPResult(True, R, t, inl, float(np.sqrt(np.mean(err[inl] ** 2))))
