"""Monocular initialisation: the first frame is a reference; later frames are matched to it until the
parallax is large enough to triangulate the first structure (at the scale of the previous keyframe baselines, or
``mono_init_baseline``). The frames seen meanwhile are buffered and resolved once the map exists."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dm_vo.geometry.transforms import invert_pose, make_pose
from dm_vo.geometry.triangulate import triangulate
from dm_vo.geometry.two_view import TwoViewConfig, estimate_relative_pose, normalize_points
from dm_vo.matchers.base import Matcher, Matches
from dm_vo.tracking.config import FrontendConfig
from dm_vo.tracking.relative_pose import Relative
from dm_vo.tracking.results import FrameResult
from dm_vo.tracking.timing import Timings
from dm_vo.types import Frame


@dataclass
class _Attempt:
    ref: Frame
    ref_feats: Any
    tries: int = 0
    pending: list[tuple[Frame, Matches]] = field(default_factory=list)  # frames seen since, with inlier matches


@dataclass
class MonoInitReady:
    """A successful initialisation: the reference frame (first keyframe) with its triangulated points, the
    current frame's pose against it (``rel``, map scale) and the buffered frames to resolve against it."""

    ref: Frame
    ref_feats: Any
    points_uv: np.ndarray
    points_depth: np.ndarray
    rel: Relative
    pending: list[tuple[Frame, Matches]]


class MonoInitializer:
    """``step(frame, feats, baselines)``: a "pending" ``FrameResult`` while waiting, a ``MonoInitReady`` once
    the first structure is triangulated; ``reset()`` drops a running attempt."""

    def __init__(self, matcher: Matcher, cfg: FrontendConfig, two_view: TwoViewConfig, timings: Timings):
        self.matcher = matcher
        self.cfg = cfg
        self.tv_cfg = two_view
        self.timings = timings
        self._attempt: _Attempt | None = None

    def reset(self) -> None:
        self._attempt = None

    def step(self, frame: Frame, feats: Any, baselines: list[float]) -> FrameResult | MonoInitReady:
        c = self.cfg
        st = self._attempt
        if st is None or st.tries >= c.mono_init_max_frames:
            self._attempt = _Attempt(frame, feats)
            return self._pending(frame, "monocular initialisation")
        st.tries += 1
        with self.timings.timed("matcher"):
            m = self.matcher.match_features(st.ref_feats, feats)
        with self.timings.timed("geometry"):
            tv = estimate_relative_pose(m.kpts0, m.kpts1, m.confidence, st.ref.intrinsics, frame.intrinsics,
                                        self.tv_cfg)
        if not tv.ok or tv.num_inliers < c.min_track_inliers:
            if st.tries > c.max_lost_frames and not st.pending:
                st.tries = c.mono_init_max_frames  # restart from the next frame
            return self._pending(frame, "monocular initialisation: no motion")
        if not (tv.model != "rotation" and tv.parallax_deg >= c.mono_init_parallax_deg):
            st.pending.append((frame, m.subset(tv.inliers)))
            return self._pending(frame, "monocular initialisation: parallax")
        base = float(np.median(baselines[-5:])) if baselines else c.mono_init_baseline
        k0, k1 = m.kpts0[tv.inliers], m.kpts1[tv.inliers]
        with self.timings.timed("geometry"):
            x0 = normalize_points(k0, st.ref.intrinsics)
            x1 = normalize_points(k1, frame.intrinsics)
            X, ok = triangulate(tv.R, tv.t * base, x0, x1, c.mono_min_tri_angle_deg,
                                2.0 * self.tv_cfg.threshold_px / st.ref.intrinsics.fx)
        if ok.sum() < c.min_structure_points:
            st.pending.append((frame, m.subset(tv.inliers)))
            return self._pending(frame, "monocular initialisation: structure")
        self._attempt = None
        rel = Relative(invert_pose(make_pose(tv.R, tv.t * base)), tv.num_inliers, tv.rms_px, tv, m, tv.inliers,
                       "essential")
        return MonoInitReady(st.ref, st.ref_feats, k0[ok], X[ok, 2], rel, st.pending)

    @staticmethod
    def _pending(frame: Frame, reason: str) -> FrameResult:
        return FrameResult(frame.index, frame.timestamp, "pending", reason=reason)
