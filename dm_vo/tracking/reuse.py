"""Keyframe reuse on revisits: a frame about to become a keyframe first tries the old keyframes nearest its pose;
one that tracks it well becomes the current keyframe again, joined to the one just left by a loop factor, so a
path walked twice adds no keyframes and memory stays flat."""

from __future__ import annotations

from typing import Any

import numpy as np

from dm_vo.geometry.transforms import invert_pose, rotation_angle_deg
from dm_vo.graph import PoseGraph
from dm_vo.tracking.config import FrontendConfig
from dm_vo.tracking.graph_builder import GraphBuilder
from dm_vo.tracking.keyframe_policy import left_keyframe
from dm_vo.tracking.keyframes import Keyframe, KeyframeMemory
from dm_vo.tracking.relative_pose import Relative, RelativePose
from dm_vo.tracking.relocalization import Relocalizer
from dm_vo.tracking.segments import Segments
from dm_vo.types import Frame


class KeyframeReuse:
    """``reuse(frame, feats, kf, rel, pose)``: the revisited keyframe and the frame's pose against it, or None."""

    def __init__(self, cfg: FrontendConfig, graph: PoseGraph, memory: KeyframeMemory, segments: Segments,
                 relpose: RelativePose, reloc: Relocalizer, builder: GraphBuilder, stats: dict[str, int]):
        self.cfg = cfg
        self.graph = graph
        self.memory = memory
        self.segments = segments
        self.relpose = relpose
        self.reloc = reloc
        self.builder = builder
        self.stats = stats

    def candidates(self, kf: Keyframe, pose: np.ndarray) -> list[int]:
        """Old keyframes of the current map (not cached, not ``kf``) whose place ``pose`` is within the keyframe
        policy's translation and rotation bounds, nearest first, at most ``reuse_candidates``."""
        c = self.cfg
        cands: list[tuple[float, int]] = []
        seg = self.segments
        for kid, info in self.memory.info.items():
            if kid in self.memory.cache or kid == kf.id or not seg.connected(info.segment, seg.current):
                continue
            T = invert_pose(self.graph.pose(kid)) @ pose  # the frame in the old keyframe's camera frame
            d = self._translation_fraction(T[:3, 3], kid)
            if d < 1.0 and rotation_angle_deg(T[:3, :3]) < c.kf_rotation_deg:
                cands.append((d, kid))
        return [kid for _, kid in sorted(cands)[: c.reuse_candidates]]

    def disagreement(self, old: Keyframe, r: Relative, pose: np.ndarray) -> float:
        """How far the frame's position through ``old`` (``r``) lands from its position in ``pose`` (through the
        current keyframe), as a fraction of the keyframe policy's translation bound (kf_translation_ratio x
        ``old``'s median depth). Rotation is left out: a rotation drift is what the loop factor corrects."""
        D = invert_pose(pose) @ self.graph.pose(old.id) @ r.T_kc
        return self._translation_fraction(D[:3, 3], old.id)

    def _translation_fraction(self, t: np.ndarray, kf_id: int) -> float:
        """|t| as a fraction of the keyframe policy's translation bound at keyframe ``kf_id`` (kf_translation_ratio x
        its median depth as the memory records it)."""
        bound = self.cfg.kf_translation_ratio * self.memory.info[kf_id].median_depth
        return float(np.linalg.norm(t)) / max(bound, 1e-9)

    def reuse(self, frame: Frame, feats: Any, kf: Keyframe, rel: Relative,
              pose: np.ndarray, mono: bool = False) -> tuple[Keyframe, Relative] | None:
        """The frame has left ``kf``: if it is back where an older keyframe of the same map was made, that keyframe
        becomes the current one instead of a new keyframe (the map, graph and memory then stop growing on a
        revisited path) and a loop factor joins it to ``kf``. Each candidate is matched and must pass the
        relocalization verification without the keyframe policy leaving it; in a monocular run (``mono``) the
        frame's position through it must also agree with ``pose`` within ``mono_reuse_agreement``."""
        c = self.cfg
        if not (c.reuse_keyframes and c.relocalize and c.reuse_candidates > 0):
            return None
        if mono and c.mono_reuse_agreement <= 0:
            return None
        best: tuple[Keyframe, Relative] | None = None
        for kid in self.candidates(kf, pose):
            old = self.memory.load(kid)
            if old is None:
                continue
            r = self.relpose.relative(old, frame, feats, False)
            if not self.reloc.verified(r) or left_keyframe(old, r, c):
                continue
            if mono and self.disagreement(old, r, pose) > c.mono_reuse_agreement:
                self.stats["reuses_refused"] += 1
                continue
            if best is None or r.num_inliers > best[1].num_inliers:
                best = (old, r)
        if best is None:
            return None
        old, r = best
        self.builder.revisit(kf, rel, old, r)
        self.stats["keyframe_reuses"] += 1
        self.memory.make_current(old)
        return old, r
