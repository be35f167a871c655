"""Tracking a frame against the keyframes in the cache: the current one first, then the recent ones of the same
map, newest first."""

from __future__ import annotations

from typing import Any

from dm_vo.tracking.keyframes import Keyframe, KeyframeMemory
from dm_vo.tracking.relative_pose import Relative, RelativePose
from dm_vo.tracking.relocalization import Relocalizer
from dm_vo.tracking.segments import Segments
from dm_vo.types import Frame


class RecentTracker:
    """``track(frame, feats, refine, strict)``: the first cached keyframe that tracks the frame, its relative
    pose (None: none did) and the ids tried. ``strict``: each pose must also pass the relocalization
    verification (after skipped or lost frames the camera may be anywhere, and a few aliased matches of
    repetitive texture can give a confidently wrong pose)."""

    def __init__(self, memory: KeyframeMemory, segments: Segments, relpose: RelativePose, reloc: Relocalizer):
        self.memory = memory
        self.segments = segments
        self.relpose = relpose
        self.reloc = reloc

    def track(self, frame: Frame, feats: Any, refine: bool | None,
              strict: bool) -> tuple[Keyframe, Relative | None, set[int]]:
        mem = self.memory
        kf = mem.current
        tried = {kf.id}
        rel = self.track_against(kf, frame, feats, refine, strict)
        if rel is not None:
            return kf, rel, tried
        for kid in reversed(mem.order[:-1]):
            cand = mem.cache.get(kid)
            if cand is None or not self.segments.connected(cand.segment, self.segments.current):
                continue
            tried.add(cand.id)
            rel = self.track_against(cand, frame, feats, refine, strict)
            if rel is not None:
                return cand, rel, tried
        return kf, None, tried

    def track_against(self, kf: Keyframe, frame: Frame, feats: Any, refine: bool | None,
                      strict: bool) -> Relative | None:
        """``frame``'s pose relative to ``kf`` (None: it does not track; with ``strict``, or not verified)."""
        rel = self.relpose.relative(kf, frame, feats, refine)
        return rel if not strict or self.reloc.verified(rel) else None
