"""The first keyframes of a segment: one from a frame's own depth (RGB-D runs), or, monocular, the two keyframes
of a two-view initialisation (``mono_init``) with the frames buffered while it waited for parallax. A buffered frame
that cannot be posed against the first keyframe (few of its matches land on the first structure) is matched again
against the second one."""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from dm_vo.frame_records import FrameRecords
from dm_vo.geometry.scale import SparseDepth
from dm_vo.graph import PoseGraph
from dm_vo.tracking.graph_builder import GraphBuilder
from dm_vo.tracking.keyframes import Keyframe, KeyframeMemory
from dm_vo.tracking.mono_init import MonoInitializer, MonoInitReady
from dm_vo.tracking.relative_pose import Relative, RelativePose
from dm_vo.tracking.results import FrameResult, KeyframeEvent
from dm_vo.tracking.segments import Segments
from dm_vo.types import Frame

AddKeyframe = Callable[[Frame, Any, Keyframe, Relative], "KeyframeEvent | None"]
Extract = Callable[[np.ndarray], Any]


class SegmentStart:
    """``from_depth`` / ``monocular``: a segment's first keyframe(s), anchored at ``anchor`` (the last known pose);
    ``add_keyframe`` makes the monocular initialisation's second keyframe."""

    def __init__(self, graph: PoseGraph, keyframes: KeyframeMemory, segments: Segments, builder: GraphBuilder,
                 relpose: RelativePose, mono_init: MonoInitializer, records: FrameRecords, stats: dict[str, int],
                 add_keyframe: AddKeyframe, baselines: list[float], extract: Extract):
        self.graph, self.keyframes, self.segments, self.builder = graph, keyframes, segments, builder
        self.relpose, self.mono_init, self.records, self.stats = relpose, mono_init, records, stats
        self.add_keyframe, self.baselines, self.extract = add_keyframe, baselines, extract

    def from_depth(self, frame: Frame, feats: Any, anchor: np.ndarray) -> FrameResult:
        """First keyframe of a segment in a depth run (``lost`` when the frame has no usable depth)."""
        if frame.depth is None:
            self.stats["lost_frames"] += 1
            why = frame.meta.get("depth_problem", "the frame has no depth")
            return FrameResult(frame.index, frame.timestamp, "lost",
                               reason=f"no usable depth to start a segment ({why})")
        kf = self.keyframes.new(frame, feats, self.segments.current)
        self.builder.begin(kf, anchor)
        self.records.append(frame.index, frame.timestamp, kf.id, np.eye(4), frame.gt_pose)
        self.stats["tracked"] += 1
        event = KeyframeEvent(kf.id, frame, self.graph.pose(kf.id), descriptor=kf.descriptor, depth=kf.depth)
        return FrameResult(frame.index, frame.timestamp, "keyframe", event.pose, kf.id, keyframes=[event])

    def monocular(self, frame: Frame, feats: Any, anchor: np.ndarray) -> FrameResult:
        """Two-view initialisation; once ready, the first keyframe with its triangulated points, the buffered
        frames tracked against it (PnP), the current frame as the second keyframe, and the buffered frames the
        first keyframe could not pose tracked against the second."""
        ready = self.mono_init.step(frame, feats, self.baselines)
        if not isinstance(ready, MonoInitReady):
            return ready
        ref = ready.ref
        kf0 = self.keyframes.new(ref, ready.ref_feats, self.segments.current)
        kf0.sparse = SparseDepth(ready.points_uv, ready.points_depth)
        kf0.median_depth = float(np.median(ready.points_depth))
        self.builder.begin(kf0, anchor)
        self.records.append(ref.index, ref.timestamp, kf0.id, np.eye(4), ref.gt_pose)
        events = [KeyframeEvent(kf0.id, ref, self.graph.pose(kf0.id), ready.points_uv.astype(np.float64),
                                ready.points_depth, kf0.descriptor, kf0.depth)]
        unposed: list[Frame] = []
        for pf, pm in ready.pending:  # buffered frames: PnP against the new structure
            rel = self.relpose.from_matches(kf0, pf, pm)
            if rel is not None:
                self.records.append(pf.index, pf.timestamp, kf0.id, rel.T_kc, pf.gt_pose)
                self.stats["tracked"] += 1
            else:
                unposed.append(pf)
        self.stats["tracked"] += 1
        rel = ready.rel
        kf0.first_inliers = rel.num_inliers
        event = self.add_keyframe(frame, feats, kf0, rel)
        self.stats["tracked"] += 1
        if event is None:  # cannot happen with enough triangulated points, but stay consistent
            self.records.append(frame.index, frame.timestamp, kf0.id, rel.T_kc, frame.gt_pose)
            return FrameResult(frame.index, frame.timestamp, "tracked", self.graph.pose(kf0.id) @ rel.T_kc, kf0.id,
                               rel.matches, rel.inliers, keyframes=events)
        events.append(event)
        self._track_against_second(unposed, event.kf_id)
        return FrameResult(frame.index, frame.timestamp, "keyframe", event.pose, event.kf_id, rel.matches,
                           rel.inliers, keyframes=events)

    def _track_against_second(self, frames: list[Frame], kf_id: int) -> None:
        """Buffered frames the first keyframe could not pose, matched against the second keyframe ``kf_id``
        (its own points, triangulated against the first, and nearer in time to the later buffered frames)."""
        kf1 = self.keyframes.current
        if kf1 is None or kf1.id != kf_id:
            return
        for pf in frames:
            rel = self.relpose.relative(kf1, pf, self.extract(pf.image))
            if rel is not None:
                self.records.append(pf.index, pf.timestamp, kf1.id, rel.T_kc, pf.gt_pose)
                self.stats["tracked"] += 1
