"""Relocalization: a global descriptor (``dm_vo.reloc.descriptor``) per keyframe, in the retrieve-and-verify
service of ``dm_vo.reloc.retrieval`` (the same index and loop as ``dm-vo relocalize`` and the loop detector, which
gets this descriptor rather than computing its own); a frame (or a new keyframe of a disconnected segment)
retrieves the ``reloc_candidates`` most similar keyframes of the whole run, each is loaded
(``KeyframeMemory.load``), matched and verified like a tracking frame, and the best with ``reloc_min_inliers``
inliers (and ``reloc_min_inlier_ratio`` of its matches) is the answer.

The interface the frontend uses: ``register(kf)``, ``relocalize(frame, feats, tried)``,
``search(frame, feats, desc, exclude, other_than_root)`` and ``verified(rel)``."""

from __future__ import annotations

from typing import Any

import numpy as np

from dm_vo.reloc.descriptor import global_descriptor
from dm_vo.reloc.retrieval import Candidate, KeyframeIndex
from dm_vo.tracking.config import FrontendConfig
from dm_vo.tracking.keyframes import Keyframe, KeyframeMemory
from dm_vo.tracking.relative_pose import Relative, RelativePose
from dm_vo.tracking.segments import Segments
from dm_vo.types import Frame


class Relocalizer:
    """Retrieval over every registered keyframe + verification by matching and PnP (``RelativePose``)."""

    def __init__(self, cfg: FrontendConfig, relpose: RelativePose, memory: KeyframeMemory, segments: Segments):
        self.cfg = cfg
        self.relpose = relpose
        self.memory = memory
        self.segments = segments
        self.index = KeyframeIndex()
        self._segment_of: dict[int, int] = {}  # segment of each indexed keyframe
        self._last: tuple[np.ndarray, np.ndarray] | None = None  # the last (image, descriptor) computed

    def __len__(self) -> int:
        return len(self.index)

    def register(self, kf: Keyframe) -> None:
        """Index a new graph keyframe: its global descriptor (kept on ``kf``) and segment."""
        kf.descriptor = self._descriptor(kf.frame.image)
        self.index.add(kf.id, kf.descriptor)
        self._segment_of[kf.id] = kf.segment

    def verified(self, rel: Relative | None) -> bool:
        """Whether ``rel`` passes the relocalization bar (enough inliers, absolute and as a fraction)."""
        c = self.cfg
        return (rel is not None and rel.num_inliers >= c.reloc_min_inliers
                and rel.num_inliers >= c.reloc_min_inlier_ratio * max(len(rel.matches), 1))

    def relocalize(self, frame: Frame, feats: Any, tried: set[int]) -> tuple[Keyframe, Relative] | None:
        """A frame no recent keyframe tracks: retrieval + verification against every earlier keyframe."""
        if not self.cfg.relocalize or len(self.index) == 0:
            return None
        return self.search(frame, feats, self._descriptor(frame.image), tried)

    def _descriptor(self, image: np.ndarray) -> np.ndarray:
        """``global_descriptor(image)``, once: a relocalized frame that becomes a keyframe keeps its query's."""
        if self._last is None or self._last[0] is not image:
            self._last = (image, global_descriptor(image))
        return self._last[1]

    def search(self, frame: Frame, feats: Any, desc: np.ndarray, exclude: set[int],
               other_than_root: int | None = None) -> tuple[Keyframe, Relative] | None:
        """Retrieve the ``reloc_candidates`` keyframes most similar to ``desc`` (optionally only those outside the
        segment component ``other_than_root``), verify each against ``frame``; the best verified one, if any."""
        c = self.cfg
        if len(self.index) == 0 or c.reloc_candidates <= 0:
            return None
        keep = None if other_than_root is None else (
            lambda kf_id: self.segments.find(self._segment_of[kf_id]) != other_than_root)
        found = self.index.search(desc, c.reloc_candidates, lambda cand: self._verify(cand, frame, feats),
                                  exclude=exclude, min_score=c.reloc_min_score, keep=keep)
        best: tuple[Keyframe, Relative] | None = None
        for _, hit in found:
            if hit is not None and (best is None or hit[1].num_inliers > best[1].num_inliers):
                best = hit
        return best

    def _verify(self, cand: Candidate, frame: Frame, feats: Any) -> tuple[Keyframe, Relative] | None:
        """The candidate keyframe and its relative pose to ``frame`` when they pass ``verified``."""
        kf = self.memory.load(cand.keyframe_id)
        if kf is None:
            return None
        rel = self.relpose.relative(kf, frame, feats)
        return (kf, rel) if self.verified(rel) else None
