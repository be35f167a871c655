"""Keyframe tracking: the VO loop from frames to a keyframe pose graph (no file I/O), as a short state machine
over the modules of ``dm_vo.tracking``.

Every frame passes the gate (``gate``: blank / blurred frames are skipped, unusable depth removed) and is matched
against the current keyframe (``relative_pose``: essential matrix, then PnP against the keyframe's dense depth,
metric, or its sparse triangulated points, map scale; monocular runs start with ``mono_init``), falling back to the
recent keyframes. A tracked frame that the keyframe policy (``keyframe_policy``) lets go first tries to reuse an
old keyframe at its place (``reuse``), else becomes a keyframe (``keyframe_adder``): linked to its reference, a few
recent keyframes and, through retrieval, other segments in a GTSAM pose graph (``graph_builder``, with the optional
``loop_detector`` and local bundle adjustment, ``local_ba_hook``). A frame no recent keyframe tracks is
relocalized against every earlier keyframe (``relocalization``); only after ``max_lost_frames`` frames that
neither track nor relocalize does a new segment start (``segments``, ``segment_start``), weakly linked to the last
keyframe.

Memory (``keyframes``): per keyframe the frontend keeps only its global descriptor, pose (in the graph) and a few
scalars; old keyframes come back from the ``KeyframeStore`` (``keyframe_store``: the map.db being written in
``run_sequence``, compressed RAM by default) with an LRU of ``reloc_cache_keyframes``.

Depth validity: until the first keyframe the mode follows the frames (monocular while none has usable depth,
RGB-D from the first that has); in an RGB-D run a frame without usable depth is tracked against depth keyframes
and, when it must become a keyframe, gets triangulated points at the reference's metric scale. It never starts a
segment: a frame nothing can track is ``lost``, never a pose invented.

Sinks: the keyframe store gets every keyframe event, and each ``FrameObserver`` every frame result and the final
``FrontendReport`` (recording, progress, logs).
"""

from __future__ import annotations

from typing import Any, Callable, Iterable

import numpy as np

from dm_vo.frame_records import FrameRecords
from dm_vo.geometry.pnp import PnPConfig
from dm_vo.geometry.two_view import TwoViewConfig
from dm_vo.graph import GraphConfig, PoseGraph
from dm_vo.local_ba import LocalBA, LocalBAConfig
from dm_vo.matchers.base import Matcher
from dm_vo.tracking.config import FrontendConfig
from dm_vo.tracking.corrections import spread_corrections
from dm_vo.tracking.gate import FrameGate
from dm_vo.tracking.graph_builder import GraphBuilder, LoopDetector
from dm_vo.tracking.keyframe_policy import needs_keyframe
from dm_vo.tracking.keyframe_store import KeyframeStore, MemoryKeyframeStore
from dm_vo.tracking.keyframes import Keyframe, KeyframeMemory
from dm_vo.tracking.local_ba_hook import LocalBAHook
from dm_vo.tracking.keyframe_adder import KeyframeAdder
from dm_vo.tracking.mono_init import MonoInitializer
from dm_vo.tracking.motion import MotionModel
from dm_vo.tracking.recent import RecentTracker
from dm_vo.tracking.relative_pose import Relative, RelativePose
from dm_vo.tracking.relocalization import Relocalizer
from dm_vo.tracking.results import FrameObserver, FrameResult, FrontendReport, KeyframeEvent, VOTrajectory
from dm_vo.tracking.reuse import KeyframeReuse
from dm_vo.tracking.segment_start import SegmentStart
from dm_vo.tracking.segments import Segments
from dm_vo.tracking.smoothing import SmoothingConfig, smooth_trajectory
from dm_vo.tracking.timing import Timings
from dm_vo.types import Frame

STATS = ("frames", "tracked", "skipped", "lost_frames", "tracking_losses", "segments", "reconnections",
         "loop_closures", "rotation_only", "relocalizations", "keyframe_reuses", "reuses_refused",
         "invalid_depth_frames", "keyframes_without_depth", "local_ba_runs", "rolling_shutter_frames",
         "rolling_shutter_ms", "rescued")


class Frontend:
    """The VO loop: ``process(frame)`` for each frame, ``finish()`` for the optimised trajectory and report.

    ``keyframe_store``: where keyframes go and old ones come back from (default: ``MemoryKeyframeStore`` when
    relocalization is on); ``observers``: receive every ``FrameResult`` and the ``FrontendReport``."""

    def __init__(
        self,
        matcher: Matcher,
        config: FrontendConfig | None = None,
        two_view: TwoViewConfig | None = None,
        pnp: PnPConfig | None = None,
        graph: GraphConfig | None = None,
        loop_detector: LoopDetector | None = None,
        keyframe_store: KeyframeStore | None = None,
        local_ba: LocalBAConfig | None = None,
        observers: Iterable[FrameObserver | None] = (),
        smoothing: SmoothingConfig | None = None,
    ):
        self.matcher = matcher
        self.cfg = cfg = config or FrontendConfig()
        self.tv_cfg = two_view or TwoViewConfig()
        self.graph = PoseGraph(graph)
        self.smoothing = smoothing or SmoothingConfig()
        self.stats = dict.fromkeys(STATS, 0)
        self.timings = Timings(("matcher", "geometry", "graph"))
        self.warnings: list[str] = []  # one line per kind of input problem met (unusable depth), first frame named
        self.observers = [o for o in observers if o is not None]
        self.keyframe_store = MemoryKeyframeStore() if keyframe_store is None and cfg.relocalize else keyframe_store
        self.gate = FrameGate(cfg, self.stats, self.warnings)
        self.relpose = RelativePose(matcher, cfg, self.tv_cfg, pnp or PnPConfig(), self.timings)
        self.keyframes = KeyframeMemory(cfg, self.keyframe_store, self._extract)
        self.segments = Segments()
        self.reloc = Relocalizer(cfg, self.relpose, self.keyframes, self.segments)
        # Local BA: on when enabled, or in a monocular / RGB-D run with local_ba.monocular / local_ba.rgbd and a
        # matcher with persistent keypoints (active once the mode is known).
        persistent = getattr(matcher, "persistent_keypoints", True)
        mono_ba = local_ba is not None and local_ba.monocular and persistent
        rgbd_ba = local_ba is not None and local_ba.rgbd and persistent
        self.ba_hook = (LocalBAHook(local_ba, cfg, self.graph, self.keyframes.focal, self.stats, self.timings,
                                    monocular=mono_ba, rgbd=rgbd_ba)
                        if local_ba is not None and (local_ba.enabled or mono_ba or rgbd_ba) else None)
        self.builder = GraphBuilder(self.graph, cfg, self.keyframes, self.segments, self.relpose, self.reloc,
                                    loop_detector, self.ba_hook, self.stats, self.timings)
        self.reuse = KeyframeReuse(cfg, self.graph, self.keyframes, self.segments, self.relpose, self.reloc,
                                   self.builder, self.stats)
        self.recent = RecentTracker(self.keyframes, self.segments, self.relpose, self.reloc)
        self.mono_init = MonoInitializer(matcher, cfg, self.tv_cfg, self.timings)
        self.motion = MotionModel(cfg.rolling_shutter_ms, self.stats)  # camera velocity for rolling-shutter cameras
        self._records = FrameRecords()  # per tracked frame: index, time, keyframe, T_kc, ground truth
        self.adder = KeyframeAdder(cfg, self.tv_cfg, self.graph, self.keyframes, self.segments, self.builder,
                                   self.ba_hook, self._records, self.stats, self.timings)
        self.start = SegmentStart(self.graph, self.keyframes, self.segments, self.builder, self.relpose,
                                  self.mono_init, self._records, self.stats, self._add_keyframe, self.adder.baselines,
                                  self._extract)
        self._mono: bool | None = None
        self._mode_fixed = False  # mono / RGB-D is decided by the first keyframe
        self._gap = False  # the previous frame was skipped or lost: the camera may have moved anywhere
        self._lost = 0
        self._last_pose = np.eye(4)
        self._previous: tuple | None = None  # (frame, feats, keyframe, Relative) of the last plain tracked frame
        self._late_keyframes: list[KeyframeEvent] = []  # keyframes made from an earlier frame while processing this

    @property
    def mono(self) -> bool | None:
        """Monocular run (None until the first frame decides)."""
        return self._mono

    @mono.setter
    def mono(self, value: bool | None) -> None:
        self._mono = self.relpose.mono = self.keyframes.mono = value
        if self.ba_hook is not None:
            self.ba_hook.set_mode(value)

    @property
    def local_ba(self) -> LocalBA | None:
        return None if self.ba_hook is None or not self.ba_hook.active else self.ba_hook.ba

    @property
    def first_depth_problem(self) -> str:
        return self.gate.first_depth_problem

    # ----- per frame ---------------------------------------------------------------------------------
    def process(self, frame: Frame) -> FrameResult:
        self.stats["frames"] += 1
        t0 = dict(self.timings)
        res = self._process(self.gate.usable_depth(self.motion.prepare(frame)))
        if self._late_keyframes:
            res.keyframes = [*self._late_keyframes, *res.keyframes]
            self._late_keyframes = []
        if not self._mode_fixed and self.keyframes.next_id > 0:
            self._mode_fixed = True
            if self.mono and self.stats["invalid_depth_frames"]:
                self.warnings.append(f"frame {frame.index}: no frame before tracking started had usable depth, so "
                                     "the run is monocular (no metric scale)")
        self._gap = res.status not in ("tracked", "keyframe")
        res.timings = {k: self.timings[k] - t0.get(k, 0.0) for k in self.timings}
        if self.keyframe_store is not None:
            for ev in res.keyframes:
                self.keyframe_store.put(ev)
        for obs in self.observers:
            obs.on_frame(frame, res)
        return res

    def _process(self, frame: Frame) -> FrameResult:
        bad = self.gate.image_problem(frame.image)
        if bad:
            self.stats["skipped"] += 1
            return FrameResult(frame.index, frame.timestamp, "skipped", reason=bad)
        if self.keyframes.next_id == 0:
            # Until the first keyframe the mode follows the frame: RGB-D from the first frame with usable depth
            # (a monocular initialisation waiting for parallax is dropped), monocular while there is none.
            mono = not (self.cfg.use_depth and frame.depth is not None)
            if self.mono and not mono:
                self.mono_init.reset()
                self.warnings.append(f"frame {frame.index}: the first frame with usable depth; RGB-D tracking starts "
                                     "here, the frames before it are not tracked")
            self.mono = mono
        self.keyframes.last_intrinsics = frame.intrinsics
        feats = self._extract(frame.image)
        if self.keyframes.current is None:
            # Re-initialising after a loss (or still waiting for depth): the old map may be in view again.
            found = self.reloc.relocalize(frame, feats, set())
            if found is not None:
                return self._resume(frame, feats, *found)
            if self.mono:
                return self._mono_initialise(frame, feats)
            return self._start_segment(frame, feats)
        return self._track(frame, feats)

    def _track(self, frame: Frame, feats: Any) -> FrameResult:
        """Track against the current (or a recent) keyframe; a keyframe, reuse, relocalization or loss from there."""
        refine = None if self.cfg.refine_tracking else False
        strict = self._gap and self.cfg.relocalize and self.cfg.reloc_verify_after_gap
        kf, rel, tried = self.recent.track(frame, feats, refine, strict)
        previous, self._previous = self._previous, None
        if rel is None and previous is not None and self.cfg.rescue_from_previous:
            rescued = self._rescue(frame, feats, previous, refine, strict)
            if rescued is not None:
                return rescued
        if rel is None:
            found = self.reloc.relocalize(frame, feats, tried)
            if found is not None:
                return self._resume(frame, feats, *found)
            return self._lose(frame, feats, "too few inliers against the keyframe")
        self._lost = 0
        rel = self.motion.retrack(frame, kf, self.graph.pose(kf.id), rel, self.relpose, refine, self.timings)
        pose = self._last_pose = self.graph.pose(kf.id) @ rel.T_kc
        if kf.first_inliers == 0:
            self.keyframes.set_first_inliers(kf, max(rel.two_view.num_inliers, rel.num_inliers))
        if rel.method == "rotation":
            self.stats["rotation_only"] += 1
        reason = ""
        needs = needs_keyframe(kf, self.keyframes.current, rel, frame, self.mono, self.cfg)
        reused = self.reuse.reuse(frame, feats, kf, rel, pose, bool(self.mono)) if needs else None
        if reused is not None:
            kf, rel = reused  # tracked against the revisited keyframe instead of making a new one
            reason = f"revisited keyframe {kf.id}"
        elif needs:
            if refine is False:
                # The keyframe edge gets the refined two-view pose (geometry only: the matches are reused).
                with self.timings.timed("geometry"):
                    refined = self.relpose.from_matches(kf, frame, rel.matches)
                rel = refined if refined is not None else rel
            event = self._add_keyframe(frame, feats, kf, rel)
            if event is not None:
                self.motion.remember(frame, event.pose)
                self.stats["tracked"] += 1
                return FrameResult(frame.index, frame.timestamp, "keyframe", event.pose, event.kf_id, rel.matches,
                                   rel.inliers, keyframes=[event])
        return self._tracked_plain(frame, feats, kf, rel, reason)

    def _tracked_plain(self, frame: Frame, feats: Any, kf: Keyframe, rel: Relative, reason: str) -> FrameResult:
        """``frame`` tracked against ``kf`` and not made a keyframe: refined against the window's landmarks,
        recorded, and kept as the frame a next untracked frame can be rescued from."""
        if self.ba_hook is not None:
            rel = self.ba_hook.track(kf, frame, rel, self.relpose.pnp_cfg)  # against the window's landmarks
        self.stats["tracked"] += 1
        self._previous = (frame, feats, kf, rel)
        return self._tracked(frame, kf, rel, reason)

    def _rescue(self, frame: Frame, feats: Any, previous: tuple, refine: bool | None,
                strict: bool) -> FrameResult | None:
        """``frame`` tracked by no cached keyframe: the frame just before it (tracked against ``ref``) becomes a
        keyframe, and ``frame`` is tracked against that. None when it cannot be made a keyframe (monocular: too
        little structure) or ``frame`` does not track against it either (the keyframe stays)."""
        prev, prev_feats, ref, prev_rel = previous
        if self._records.last_index() != prev.index or ref.id not in self.keyframes.cache:
            return None
        self._records.drop_last()  # its tracked row gives way to the keyframe's
        event = self._add_keyframe(prev, prev_feats, ref, prev_rel)
        if event is None:
            self._records.append(prev.index, prev.timestamp, ref.id, prev_rel.T_kc, prev.gt_pose)
            return None
        self._late_keyframes.append(event)  # reported with this frame's result
        kf = self.keyframes.current
        rel = self.recent.track_against(kf, frame, feats, refine, strict)
        if rel is None:
            return None  # the new keyframe stays; relocalization and loss go on from it
        self.stats["rescued"] += 1
        self._lost = 0
        rel = self.motion.retrack(frame, kf, self.graph.pose(kf.id), rel, self.relpose, refine, self.timings)
        return self._tracked_plain(frame, feats, kf, rel, f"the frame before became keyframe {kf.id}")

    def _tracked(self, frame: Frame, kf: Keyframe, rel: Relative, reason: str = "") -> FrameResult:
        """``frame`` tracked against ``kf``: recorded, and its pose kept for the next frame's motion."""
        pose = self._last_pose = self.graph.pose(kf.id) @ rel.T_kc
        self._records.append(frame.index, frame.timestamp, kf.id, rel.T_kc, frame.gt_pose)
        self.motion.remember(frame, pose)
        return FrameResult(frame.index, frame.timestamp, "tracked", pose, kf.id, rel.matches, rel.inliers,
                           reason=reason)

    def _extract(self, image: np.ndarray) -> Any:
        with self.timings.timed("matcher"):
            return self.matcher.extract(image)

    # ----- keyframes ---------------------------------------------------------------------------------
    def _add_keyframe(self, frame: Frame, feats: Any, ref: Keyframe, rel: Relative) -> KeyframeEvent | None:
        event = self.adder.add(frame, feats, ref, rel, mono=bool(self.mono), after_gap=self._gap)
        if event is not None:
            self._last_pose = event.pose
        return event

    # ----- segments, relocalization, loss, initialisation --------------------------------------------
    def _start_segment(self, frame: Frame, feats: Any) -> FrameResult:
        """First keyframe of a segment (depth runs): anchored at the last known pose."""
        res = self.start.from_depth(frame, feats, self._last_pose)
        if res.status == "keyframe":
            self.motion.remember(frame, res.pose)
        return res

    def _resume(self, frame: Frame, feats: Any, kf: Keyframe, rel: Relative) -> FrameResult:
        """Tracking resumes after a relocalization against ``kf``: the frame becomes a keyframe with a between
        factor to ``kf``, in ``kf``'s segment (or, when it cannot be a keyframe, is tracked against ``kf``)."""
        self.stats["relocalizations"] += 1
        self._lost = 0
        self.mono_init.reset()
        self.segments.current = kf.segment
        reason = f"relocalized against keyframe {kf.id} ({rel.num_inliers} inliers)"
        event = self._add_keyframe(frame, feats, kf, rel) if (self.mono or frame.depth is not None) else None
        self.stats["tracked"] += 1
        if event is not None:
            self.motion.remember(frame, event.pose)
            return FrameResult(frame.index, frame.timestamp, "keyframe", event.pose, event.kf_id, rel.matches,
                               rel.inliers, reason=reason, keyframes=[event])
        self.keyframes.make_current(kf)  # the old keyframe is the tracking reference again
        return self._tracked(frame, kf, rel, reason)

    def _lose(self, frame: Frame, feats: Any, reason: str) -> FrameResult:
        self._lost += 1
        self.stats["lost_frames"] += 1
        if self._lost <= self.cfg.max_lost_frames:
            return FrameResult(frame.index, frame.timestamp, "lost", reason=reason)
        # Re-initialise: a new segment starting here, remembering the old one's last keyframe to reconnect.
        self.stats["tracking_losses"] += 1
        self._lost = 0
        self.keyframes.prev_segment_kf = self.keyframes.current
        self.segments.start_new()
        self.keyframes.current = None
        if self.mono:
            return self._mono_initialise(frame, feats)
        res = self._start_segment(frame, feats)
        res.reason = f"{reason}; new segment" if res.status == "keyframe" else f"{reason}; {res.reason}"
        return res

    def _mono_initialise(self, frame: Frame, feats: Any) -> FrameResult:
        return self.start.monocular(frame, feats, self._last_pose)

    # ----- end of sequence -----------------------------------------------------------------------------
    def finish(self) -> FrontendReport:
        """Final batch optimisation; every tracked frame's pose = its keyframe's optimised pose @ T_kc. The cached
        keyframes' refined structure goes to the keyframe store first."""
        self.keyframes.flush()
        with self.timings.timed("graph"):
            kf_poses = self.graph.optimize()
        recs = self._records.rows()
        if self.cfg.spread_corrections == "all" or (self.cfg.spread_corrections == "monocular" and self.mono):
            recs = spread_corrections(recs, kf_poses, self.keyframes.times, self.adder.links)
        traj = VOTrajectory.from_records(recs, kf_poses, self.keyframes.times)
        frame_kf = recs["kf_id"][np.argsort(recs["index"], kind="stable")]  # the trajectory's order
        with self.timings.timed("graph"):
            traj = smooth_trajectory(traj, self.keyframes.info, frame_kf, self.smoothing, self.warnings.append)
        report = FrontendReport(traj, bool(self.mono), dict(self.stats), dict(self.timings), list(self.warnings),
                                self.first_depth_problem, self.graph, self.local_ba is not None, self._records.nbytes)
        for obs in self.observers:
            obs.on_finish(report)
        return report


def drive(frontend: Frontend, frames: Iterable[Frame],
          on_result: Callable[[FrameResult], None] | None = None) -> VOTrajectory:
    """Run a frontend over an iterable of frames; the optimised trajectory (convenience for tests and scripts)."""
    for f in frames:
        r = frontend.process(f)
        if on_result is not None:
            on_result(r)
    return frontend.finish().trajectory
