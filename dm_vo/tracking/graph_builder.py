"""Building the keyframe pose graph: between factors for keyframe edges (``edge``), the weak link that starts a
segment (``anchor``), extra edges to recent keyframes and reconnections of other segments (``link_recent``),
the loop factor of a revisited keyframe (``revisit``) and the optional loop detector's proposals (``loops``).
Each keyframe pair gets at most one factor."""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from dm_vo.geometry.transforms import invert_pose
from dm_vo.graph import PoseGraph, sigmas_from_inliers
from dm_vo.tracking.config import FrontendConfig
from dm_vo.tracking.keyframes import Keyframe, KeyframeMemory
from dm_vo.tracking.local_ba_hook import LocalBAHook
from dm_vo.tracking.relative_pose import Relative, RelativePose
from dm_vo.tracking.relocalization import Relocalizer
from dm_vo.tracking.segments import Segments
from dm_vo.tracking.timing import Timings
from dm_vo.types import Frame, LoopConstraint


class LoopDetector(Protocol):
    """Loop closures for a new keyframe (``dm_vo.reloc.loop_closure.RetrievalLoopDetector``); ``points``: its sparse
    triangulated depth ``(uv, z)`` in monocular runs (None with dense depth); ``descriptor``: its global descriptor
    when relocalization computed one (None: the detector computes it)."""

    def propose(self, kf_id: int, frame: Frame, feats: Any, points: tuple[np.ndarray, np.ndarray] | None = None,
                descriptor: np.ndarray | None = None) -> list[LoopConstraint]: ...


def pair(i: int, j: int) -> tuple[int, int]:
    """The key of an unordered keyframe pair."""
    return (i, j) if i < j else (j, i)


class GraphBuilder:
    """Adds keyframes and factors to ``graph``; remembers which pairs are joined (``edges``: odometry and reuse
    factors, ``loop_pairs``: loop-detector factors)."""

    def __init__(self, graph: PoseGraph, cfg: FrontendConfig, memory: KeyframeMemory, segments: Segments,
                 relpose: RelativePose, reloc: Relocalizer, loop_detector: LoopDetector | None,
                 ba: LocalBAHook | None, stats: dict[str, int], timings: Timings):
        self.graph = graph
        self.cfg = cfg
        self.memory = memory
        self.segments = segments
        self.relpose = relpose
        self.reloc = reloc
        self.loop_detector = loop_detector
        self.ba = ba
        self.stats = stats
        self.timings = timings
        self.edges: set[tuple[int, int]] = set()
        self.loop_pairs: set[tuple[int, int]] = set()

    def sigmas(self, rel: Relative, median_depth: float) -> tuple[float, float]:
        return sigmas_from_inliers(rel.num_inliers, rel.rms_px, self.memory.focal(), median_depth, self.graph.config)

    def edge(self, i: int, j: int, rel: Relative, median_depth: float) -> None:
        """A between factor ``i`` -> ``j`` from ``rel`` (noise from its inliers and residual)."""
        s_rot, s_t = self.sigmas(rel, median_depth)
        self.graph.add_between(i, j, rel.T_kc, s_rot, s_t)
        self.edges.add(pair(i, j))
        if self.ba is not None:
            self.ba.add_edge(i, j, rel)

    def anchor(self, kf: Keyframe, pose: np.ndarray) -> None:
        """The first keyframe of a segment at ``pose``, weakly linked to the newest keyframe (graph connected)."""
        with self.timings.timed("graph"):
            prev = self.memory.order[-1] if self.memory.order else None
            self.graph.add_pose(kf.id, pose)
            if prev is not None:
                self.graph.add_weak_link(prev, kf.id, invert_pose(self.graph.pose(prev)) @ pose)
            self.graph.update()

    def register(self, kf: Keyframe) -> None:
        """A new graph keyframe: its segment, local BA, and (relocalization) its descriptor and info."""
        self.segments.find(kf.segment)
        if self.ba is not None:
            self.ba.add_keyframe(kf)
        if self.cfg.relocalize:
            self.reloc.register(kf)
            self.memory.remember(kf)

    def begin(self, kf: Keyframe, pose: np.ndarray) -> None:
        """``kf`` starts a segment at ``pose``: anchored, registered, current, and tried for loops."""
        self.anchor(kf, pose)
        self.stats["segments"] += 1
        self.register(kf)
        self.memory.make_current(kf)
        self.loops(kf)

    def revisit(self, kf: Keyframe, rel: Relative, old: Keyframe, r: Relative) -> None:
        """A loop factor ``kf`` -> ``old`` for a frame tracked by both (``rel``, ``r``), unless already joined."""
        if pair(kf.id, old.id) in self.edges:
            return
        # pose_old = pose_kf @ T_kc(kf) @ T_kc(old)^-1; the two measurements' noises add.
        s1 = self.sigmas(rel, kf.median_depth)
        s2 = self.sigmas(r, old.median_depth)
        with self.timings.timed("graph"):
            self.graph.add_loop(LoopConstraint(kf.id, old.id, rel.T_kc @ invert_pose(r.T_kc),
                                               float(np.hypot(s1[0], s2[0])), float(np.hypot(s1[1], s2[1]))))
            self.edges.add(pair(kf.id, old.id))
            self.graph.update()

    def loops(self, kf: Keyframe) -> None:
        if self.loop_detector is None:
            return
        points = None if kf.sparse is None else (kf.sparse.uv, kf.sparse.z)
        for lc in self.loop_detector.propose(kf.id, kf.frame, kf.feats, points=points, descriptor=kf.descriptor) or []:
            # A pair already joined (odometry edge, reuse or an earlier loop) would count its evidence twice. The
            # detector's pairs are not in edges: a later keyframe reuse of the same pair still adds its factor,
            # which is much tighter (two tracked relative poses; 0.4 mm against 9 mm on the seed-11 loop, where
            # letting the detector's factor stand in for it raised the ATE from 13.9 to 20.0 mm).
            key = pair(lc.kf_i, lc.kf_j)
            if lc.kf_i in self.graph and lc.kf_j in self.graph and key not in self.edges and key not in self.loop_pairs:
                self.graph.add_loop(lc)
                self.loop_pairs.add(key)
                self.stats["loop_closures"] += 1

    def link_recent(self, new: Keyframe, ref: Keyframe, gap: bool) -> None:
        """Extra edges to recent keyframes, and reconnection attempts to other segments: the previous segment's
        last keyframe, then (``relocalize``) retrieval over every keyframe of a segment not yet joined. ``gap``:
        the previous frame was not tracked."""
        mem, seg = self.memory, self.segments
        cands = [c for c in mem.recent(self.cfg.recent_keyframes + 1) if c.id != ref.id]
        cands = [c for c in cands if seg.connected(c.segment, new.segment)]
        prev = mem.prev_segment_kf
        if prev is not None and seg.connected(prev.segment, new.segment):
            mem.prev_segment_kf = prev = None  # joined already (relocalization or retrieval)
        if prev is not None and ref.segment == new.segment:
            cands.append(prev)
        tried = {ref.id}
        # Right after a gap (a relocalized keyframe) the recent keyframes may not see this place at all, and an
        # edge to another segment joins two maps: such edges need the relocalization verification.
        strict = gap and self.cfg.relocalize
        for kf in cands:
            tried.add(kf.id)
            rel = self.relpose.relative(kf, new.frame, new.feats)
            if rel is None or ((strict or kf is prev) and self.cfg.relocalize and not self.reloc.verified(rel)):
                continue
            with self.timings.timed("graph"):
                self.edge(kf.id, new.id, rel, kf.median_depth)
            if kf is mem.prev_segment_kf:
                self.stats["reconnections"] += 1
                seg.union(kf.segment, new.segment)
                mem.prev_segment_kf = None
        if self.cfg.relocalize:
            self._reconnect(new, tried)

    def _reconnect(self, new: Keyframe, tried: set[int]) -> None:
        """While other segments are not joined to ``new``'s: retrieval + verification of their keyframes; a
        verified one gets a real between factor to ``new`` and the two segments are joined."""
        if new.descriptor is None or self.segments.all_joined(new.segment):
            return
        root = self.segments.find(new.segment)
        found = self.reloc.search(new.frame, new.feats, new.descriptor, tried, other_than_root=root)
        if found is None:
            return
        kf, rel = found
        with self.timings.timed("graph"):
            self.edge(kf.id, new.id, rel, kf.median_depth)
        self.segments.union(kf.segment, new.segment)
        self.stats["reconnections"] += 1
