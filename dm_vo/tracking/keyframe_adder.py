"""Making a tracked frame a keyframe: its structure (dense depth, or points triangulated against its reference),
its pose and factors in the pose graph, the graph update and the local bundle adjustment.

The adder also remembers how each keyframe was placed (its reference and its pose there as tracked, for spreading
keyframe corrections over the frames at the end) and the keyframe baselines (the monocular initialisation's
scale), and rescales both when a monocular BA rescales a keyframe's structure.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from dm_vo.frame_records import FrameRecords
from dm_vo.geometry.scale import SparseDepth
from dm_vo.geometry.two_view import TwoViewConfig
from dm_vo.graph import PoseGraph
from dm_vo.tracking.config import FrontendConfig
from dm_vo.tracking.graph_builder import GraphBuilder
from dm_vo.tracking.keyframes import Keyframe, KeyframeMemory
from dm_vo.tracking.local_ba_hook import LocalBAHook
from dm_vo.tracking.relative_pose import Relative
from dm_vo.tracking.results import KeyframeEvent
from dm_vo.tracking.segments import Segments
from dm_vo.tracking.structure import sparse_structure
from dm_vo.tracking.timing import Timings
from dm_vo.types import Frame


class KeyframeAdder:
    """``add(frame, ...)``: the new keyframe's event, or None when a frame without depth has too little structure
    to be one (the caller keeps tracking against the old keyframe)."""

    def __init__(self, cfg: FrontendConfig, tv_cfg: TwoViewConfig, graph: PoseGraph, keyframes: KeyframeMemory,
                 segments: Segments, builder: GraphBuilder, ba_hook: LocalBAHook | None, records: FrameRecords,
                 stats: dict[str, int], timings: Timings):
        self.cfg, self.tv_cfg, self.graph, self.keyframes, self.segments = cfg, tv_cfg, graph, keyframes, segments
        self.builder, self.ba_hook, self.records, self.stats, self.timings = builder, ba_hook, records, stats, timings
        self.links: dict[int, tuple[int, np.ndarray]] = {}  # keyframe -> (its reference, pose in it as tracked)
        self.baselines: list[float] = []  # |t| of each keyframe in its reference, in the order made

    def add(self, frame: Frame, feats: Any, ref: Keyframe, rel: Relative, *, mono: bool,
            after_gap: bool) -> KeyframeEvent | None:
        """``frame`` (tracked against ``ref`` by ``rel``) as the new current keyframe; ``after_gap``: the frame
        before it was skipped or lost (no recent-keyframe links across the gap)."""
        mem = self.keyframes
        new = mem.new(frame, feats, self.segments.current)
        uv = zc = None
        if new.depth is None:  # monocular, or a depth run's frame without usable depth (metric: rel is)
            uv, zc = sparse_structure(ref, frame, rel, self.cfg, self.tv_cfg, mem.focal())
            if len(zc) < self.cfg.min_structure_points:
                mem.give_back_id()
                return None
            new.sparse = SparseDepth(uv, zc)
            new.median_depth = float(np.median(zc))
            if not mono:
                self.stats["keyframes_without_depth"] += 1
        with self.timings.timed("graph"):
            self.links[new.id] = (ref.id, np.array(rel.T_kc, np.float64))
            self.graph.add_pose(new.id, self.graph.pose(ref.id) @ rel.T_kc)
            self.builder.edge(ref.id, new.id, rel, ref.median_depth)
        self.baselines.append(float(np.linalg.norm(rel.T_kc[:3, 3])))
        self.builder.register(new)
        self.builder.link_recent(new, ref, after_gap)
        mem.make_current(new)
        self.records.append(frame.index, frame.timestamp, new.id, np.eye(4), frame.gt_pose)
        self.builder.loops(new)
        with self.timings.timed("graph"):
            self.graph.update()
        if self.ba_hook is not None:
            for kf_id, ratio in self.ba_hook.refine(mem.cache.values()).items():
                self._rescale(kf_id, ratio)
            if uv is not None and new.sparse is not None:
                uv, zc = new.sparse.uv, new.sparse.z  # the map gets the refined points
        return KeyframeEvent(new.id, frame, self.graph.pose(new.id), uv, zc, new.descriptor, new.depth)

    def _rescale(self, kf_id: int, ratio: float) -> None:
        """Keyframe ``kf_id``'s structure was rescaled by ``ratio`` (monocular BA): the frames tracked against it,
        and the keyframes placed from it as tracked, were measured in its old units."""
        self.records.scale_translations(kf_id, ratio)
        for ref_id, T in self.links.values():
            if ref_id == kf_id:
                T[:3, 3] *= ratio
