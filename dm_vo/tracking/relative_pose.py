"""Relative pose of a frame against a keyframe: confidence-weighted essential matrix, then PnP against the
keyframe's 3-D structure (dense depth: metric; sparse triangulated points: map scale), with the fallbacks of
degenerate motion (PnP alone, depth-ratio scale, pure rotation). Holds no tracking state."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from dm_vo.geometry.pnp import PnPConfig, PnPResult, solve_pnp
from dm_vo.geometry.rolling_shutter import is_rolling, refine_pnp
from dm_vo.geometry.scale import scale_from_known_depth
from dm_vo.geometry.transforms import invert_pose, make_pose
from dm_vo.geometry.triangulate import triangulate
from dm_vo.geometry.two_view import (
    TwoViewConfig,
    TwoViewResult,
    compensated_parallax_deg,
    estimate_relative_pose,
    normalize_points,
)
from dm_vo.matchers.base import Matcher, Matches
from dm_vo.tracking.config import FrontendConfig
from dm_vo.tracking.keyframes import Keyframe, keyframe_points, structure_depth
from dm_vo.tracking.timing import Timings
from dm_vo.types import Frame, Intrinsics


@dataclass
class Relative:
    """Relative pose of a frame w.r.t. a keyframe: T_kc = pose of the frame in the keyframe's camera frame."""

    T_kc: np.ndarray
    num_inliers: int
    rms_px: float
    two_view: TwoViewResult
    matches: Matches
    inliers: np.ndarray  # over matches
    method: str  # pnp | ratio | rotation | essential


class RelativePose:
    """``relative(kf, frame, feats)``: match and estimate; ``from_matches`` for matches already made. ``mono``
    (set by the frontend once the mode is known) selects the monocular paths."""

    def __init__(self, matcher: Matcher, cfg: FrontendConfig, two_view: TwoViewConfig, pnp: PnPConfig,
                 timings: Timings):
        self.matcher = matcher
        self.cfg = cfg
        self.tv_cfg = two_view
        self.pnp_cfg = pnp
        # Direct PnP replaces the essential matrix's 1 px gate on tracking frames: its own inlier bar is as tight.
        self._direct_pnp_cfg = replace(pnp, reproj_px=cfg.direct_pnp_reproj_px)
        self.timings = timings
        self.mono: bool | None = None

    def relative(self, kf: Keyframe, frame: Frame, feats: Any, refine: bool | None = None) -> Relative | None:
        with self.timings.timed("matcher"):
            m = self.matcher.match_features(kf.feats, feats)
        with self.timings.timed("geometry"):
            return self.from_matches(kf, frame, m, refine)

    def from_matches(self, kf: Keyframe, frame: Frame, m: Matches, refine: bool | None = None) -> Relative | None:
        """``refine``: override of the two-view refinement (None: the two_view config's)."""
        intr0, intr1 = kf.frame.intrinsics, frame.intrinsics
        # Plain tracking frames of a depth run (refine False) get their pose from PnP: no planar model selection.
        fast = refine is False and not self.mono
        if fast and self.cfg.direct_pnp and kf.depth is not None:
            # Metric PnP alone fixes the pose; the essential matrix (and its scale seed) is only needed for the
            # edges that become keyframe factors, which are re-estimated on the full path. Falls through to it
            # when the keyframe's depth does not cover enough of the matches.
            rel = self._pnp_only(kf, frame, m, None)
            if rel is not None:
                return rel
        tv = estimate_relative_pose(m.kpts0, m.kpts1, m.confidence, intr0, intr1, self.tv_cfg, refine=refine,
                                    select_model=not fast)
        if not tv.ok or tv.num_inliers < self.cfg.min_track_inliers:
            return self._pnp_only(kf, frame, m, tv)
        if kf.depth is not None and is_rolling(intr1, frame.velocity):
            # The essential matrix saw unrectified pixels: PnP on every match with depth, rectified, decides.
            rel = self._pnp_only(kf, frame, m, tv)
            if rel is not None:
                return rel
        k0, k1 = m.kpts0[tv.inliers], m.kpts1[tv.inliers]
        z = structure_depth(kf, k0, self.cfg)
        known = z > 0
        x0 = normalize_points(k0, intr0)
        s = self._scale_seed(tv, x0, k1, intr1, z, known)
        if self.mono and s > 0 and tv.model != "rotation" and tv.parallax_deg >= self.cfg.mono_ratio_parallax_deg:
            # Enough parallax: the essential matrix (all inliers) gives R and the direction, the keyframe's
            # triangulated points give the scale (propagated from the previous keyframe pair).
            return Relative(invert_pose(make_pose(tv.R, tv.t * s)), tv.num_inliers, tv.rms_px, tv, m, tv.inliers, "ratio")
        if known.sum() >= self.pnp_cfg.min_inliers:
            X3 = keyframe_points(kf, k0[known], x0[known], z[known])
            pnp = self._solve(X3, k1[known], frame, self.pnp_cfg, tv.R, tv.t * s)
            if pnp.ok and pnp.num_inliers >= self.cfg.min_track_inliers:
                inl = np.zeros(len(m), bool)
                idx = np.flatnonzero(tv.inliers)[known]
                inl[idx[pnp.inliers]] = True
                if fast:
                    # Without model selection E's rotation can be the wrong planar twin: the keyframe policy's
                    # parallax comes from the metric PnP rotation instead.
                    tv.parallax_deg = float(np.median(compensated_parallax_deg(
                        pnp.R, normalize_points(m.kpts0[inl], intr0), normalize_points(m.kpts1[inl], intr1))))
                T_kc = invert_pose(make_pose(pnp.R, pnp.t))
                return Relative(T_kc, pnp.num_inliers, pnp.rms_px, tv, m, inl, "pnp")
        if tv.model == "rotation" and self.mono:
            return Relative(invert_pose(make_pose(tv.R, np.zeros(3))), tv.num_inliers, tv.rms_px, tv, m, tv.inliers, "rotation")
        if s > 0:
            return Relative(invert_pose(make_pose(tv.R, tv.t * s)), tv.num_inliers, tv.rms_px, tv, m, tv.inliers, "ratio")
        return None

    @staticmethod
    def _solve(X3: np.ndarray, kpts1: np.ndarray, frame: Frame, cfg: PnPConfig, R0: np.ndarray | None = None,
               t0: np.ndarray | None = None) -> PnPResult:
        """PnP of ``frame`` against keyframe points, re-solved on rolling-shutter rectified keypoints when the frame's
        camera has a rolling shutter and its velocity is known."""
        pnp = solve_pnp(X3, kpts1, frame.intrinsics, cfg, R0, t0)
        if pnp.ok and is_rolling(frame.intrinsics, frame.velocity):
            pnp = refine_pnp(pnp, X3, kpts1, frame.intrinsics, frame.velocity, cfg)
        return pnp

    def _scale_seed(self, tv: TwoViewResult, x0: np.ndarray, k1: np.ndarray, intr1: Intrinsics, z: np.ndarray,
                    known: np.ndarray) -> float:
        """Scale guess for the PnP seed: known depth vs unit-baseline triangulation (0: none)."""
        if tv.model == "rotation":
            return 0.0
        # A depth ratio is a median: an evenly spaced subset of the known-depth matches gives the same scale.
        sel = np.flatnonzero(known)
        if len(sel) > self.cfg.scale_seed_points > 0:
            sel = sel[np.linspace(0, len(sel) - 1, self.cfg.scale_seed_points).astype(int)]
        X, ok = triangulate(tv.R, tv.t, x0[sel], normalize_points(k1[sel], intr1), min_angle_deg=0.2)
        s, _, _ = scale_from_known_depth(z[sel][ok], X[ok, 2], min_points=6)
        return 0.0 if not np.isfinite(s) else s

    def _pnp_only(self, kf: Keyframe, frame: Frame, m: Matches, tv: TwoViewResult | None) -> Relative | None:
        """PnP RANSAC on every match with known depth: when there is no usable essential matrix (tiny or
        degenerate motion), or directly (``tv`` None) for RGB-D tracking frames, whose two-view summary (inliers,
        rotation-compensated parallax for the keyframe policy) is then derived from the metric pose."""
        if len(m) < self.cfg.min_track_inliers:
            return None
        z = structure_depth(kf, m.kpts0, self.cfg)
        known = z > 0
        if known.sum() < max(self.pnp_cfg.min_inliers, self.cfg.min_track_inliers):
            return None
        x0 = normalize_points(m.kpts0[known], kf.frame.intrinsics)
        X3 = keyframe_points(kf, m.kpts0[known], x0, z[known])
        pnp = self._solve(X3, m.kpts1[known], frame, self.pnp_cfg if tv is not None else self._direct_pnp_cfg)
        if not pnp.ok or pnp.num_inliers < self.cfg.min_track_inliers:
            return None
        inl = np.zeros(len(m), bool)
        inl[np.flatnonzero(known)[pnp.inliers]] = True
        if tv is None:
            par = compensated_parallax_deg(pnp.R, x0[pnp.inliers],
                                           normalize_points(m.kpts1[known][pnp.inliers], frame.intrinsics))
            tn = float(np.linalg.norm(pnp.t))
            tv = TwoViewResult(True, pnp.R, pnp.t / tn if tn > 0 else np.zeros(3), inl, "pnp",
                               float(np.median(par)), pnp.rms_px, reason="metric PnP (no essential matrix)")
        return Relative(invert_pose(make_pose(pnp.R, pnp.t)), pnp.num_inliers, pnp.rms_px, tv, m, inl, "pnp")
