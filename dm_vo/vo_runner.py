"""``run_sequence``: frame source -> frontend -> pose graph -> outputs, written atomically into one directory.

Outputs (``dm-vo run``): ``trajectory.tum`` (every tracked frame, camera-to-world), ``keyframes.tum``,
``map.db`` (keyframes with optimised poses, images, depth or triangulated points, global descriptors),
``recording.rrd`` (rerun), ``trajectory.png`` (top and side views, ground truth when known) and
``summary.json`` (counts, fps, time breakdown, ATE when ground truth is known: SE(3)-aligned for metric depth
runs, Sim(3) for monocular ones). A failure leaves no directory behind; a finished run is never lost to its
evaluation (an ATE that cannot be computed is ``null`` with a line in ``warnings``). ``summary.json`` also counts
frames without usable depth and untracked frames with their reasons. Frames above ``max_image_side`` are
downscaled (``dm_vo.frame_checks``).

The frontend gets its sinks through its constructor: map.db is its keyframe store (``MapKeyframeStore`` writes
each keyframe and reads old ones back for relocalization), the recording, progress bar and untracked-frame log
are ``FrameObserver``s, and ``finish()`` returns the ``FrontendReport`` the outputs are written from.

Configuration: ``VOConfig`` holds the defaults; ``load_vo_config`` merges a YAML file (``dm_vo/configs/vo.yaml``
documents every key) over them and rejects unknown keys.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Iterable

import numpy as np

from dm_vo.atomic import atomic_dir
from dm_vo.config_merge import NON_NEGATIVE, between, merge_config, read_yaml_mapping
from dm_vo.errors import DmVoError
from dm_vo.eval.ate_summary import ate_summary
from dm_vo.eval.motion_scale import scale_warning
from dm_vo.frame_checks import DEFAULT_MAX_IMAGE_SIDE, FrameSizeGuard, checked_frames, frame_count
from dm_vo.geometry.pnp import PnPConfig
from dm_vo.geometry.transforms import invert_pose
from dm_vo.geometry.two_view import TwoViewConfig
from dm_vo.graph import GraphConfig
from dm_vo.local_ba import LocalBAConfig
from dm_vo.mapdb import MapWriter
from dm_vo.matchers import Matcher, create_matcher
from dm_vo.matchers.auto import choose_matcher
from dm_vo.reloc.descriptor import DESCRIPTOR_KIND, global_descriptor
from dm_vo.tracking.config import FrontendConfig
from dm_vo.tracking.frontend import Frontend
from dm_vo.tracking.keyframe_store import MapKeyframeStore
from dm_vo.tracking.results import FrameObserver, FrameResult, FrontendReport, VOTrajectory
from dm_vo.tracking.smoothing import SmoothingConfig
from dm_vo.tracking.timing import Timings
from dm_vo.trajectory_io import Trajectory, write_tum
from dm_vo.types import Frame
from dm_vo.viz.plots import plot_trajectories
from dm_vo.viz.rerun_log import RerunConfig, RerunLogger

DEFAULT_CONFIG_FILE = Path(__file__).resolve().parent / "configs" / "vo.yaml"  # package data: every key, its default
log = logging.getLogger("dm_vo.vo")


@dataclass
class MapConfig:
    descriptors: bool = True  # global descriptor per keyframe (retrieval for relocalization)
    jpeg_quality: int = 90

    RANGES: ClassVar[dict] = {"jpeg_quality": between(1, 100)}  # checked by merge_config


@dataclass
class LoopClosureConfig:
    enabled: bool = False  # keeps every keyframe's features in memory; off by default
    options: dict = field(default_factory=dict)  # dm_vo.reloc.loop_closure.LoopConfig fields


# Matcher options VO applies unless the config sets them. SIFT's stock contrast threshold (0.04, tuned for
# photographs) leaves under 10 keypoints on low-contrast or motion-blurred frames, and tracking is then lost
# even with metric depth; 0.01 keeps a few hundred.
VO_MATCHER_DEFAULTS: dict[str, dict] = {"sift": {"contrast_threshold": 0.01}}


@dataclass
class VOConfig:
    matcher: str = "auto"  # auto: DeepMatcher where it is fast and validated for VO, else sift (dm_vo.matchers.auto)
    matcher_options: dict = field(default_factory=dict)
    frontend: FrontendConfig = field(default_factory=FrontendConfig)
    two_view: TwoViewConfig = field(default_factory=TwoViewConfig)
    pnp: PnPConfig = field(default_factory=lambda: PnPConfig(ransac_max_points=400))  # VO: bounded RANSAC cost
    graph: GraphConfig = field(default_factory=GraphConfig)
    rerun: RerunConfig = field(default_factory=RerunConfig)
    map: MapConfig = field(default_factory=MapConfig)
    loop_closure: LoopClosureConfig = field(default_factory=LoopClosureConfig)
    local_ba: LocalBAConfig = field(default_factory=LocalBAConfig)  # sliding-window bundle adjustment (dm_vo.local_ba)
    smoothing: SmoothingConfig = field(default_factory=SmoothingConfig)  # motion prior over the final frames
    max_frames: int = 0  # 0 = all

    RANGES: ClassVar[dict] = {"max_frames": NON_NEGATIVE}  # checked by merge_config
    max_image_side: int = DEFAULT_MAX_IMAGE_SIDE  # larger frames are downscaled (intrinsics, depth too); 0 = never


def load_vo_config(
    path: str | os.PathLike | None = None, overrides: dict | None = None, overrides_from: str = "overrides"
) -> VOConfig:
    """Defaults, then the YAML file ``path`` (if given), then ``overrides`` (a nested mapping; ``overrides_from``
    names where they came from in error messages)."""
    cfg = VOConfig()
    if path is not None:
        data = read_yaml_mapping(path, "see dm_vo/configs/vo.yaml (installed with dm-vo) for the format")
        cfg = merge_config(cfg, data, str(path))
    if overrides:
        cfg = merge_config(cfg, overrides, overrides_from)
    return cfg


def config_to_dict(cfg: VOConfig) -> dict:
    return dataclasses.asdict(cfg)


def _gt_frames(traj: VOTrajectory) -> list[int]:
    """Tracked frames with a finite ground-truth pose (a NaN / inf one counts as none)."""
    return [i for i, g in enumerate(traj.gt_poses) if g is not None and np.all(np.isfinite(g))]


def _ate(traj: VOTrajectory, mono: bool) -> dict | None:
    """ATE of the tracked frames that have ground truth (Sim(3) monocular, SE(3) metric)."""
    have = _gt_frames(traj)
    if len(have) < 3:
        return None
    ref = Trajectory(traj.timestamps[have], np.stack([traj.gt_poses[i] for i in have]))
    est = Trajectory(traj.timestamps[have], traj.poses[have])
    out, alignment = ate_summary(ref, est, "sim3" if mono else "se3")
    out["_alignment_matrix"] = alignment
    return out


def _evaluate(traj: VOTrajectory, mono: bool, warnings: list[str]) -> tuple[dict | None, np.ndarray | None]:
    """ATE and the ground truth mapped into the VO frame (for the plot and recording). A finished run is never
    lost to its evaluation: when the ATE cannot be computed (degenerate or non-finite positions) it is None and
    ``warnings`` says why."""
    bad_gt = sum(g is not None for g in traj.gt_poses) - len(_gt_frames(traj))
    if bad_gt:
        warnings.append(f"{bad_gt} ground-truth poses hold NaN or inf; the ATE leaves those frames out")
    try:
        ate = _ate(traj, mono)
        if ate is None:
            return None, None
        A = ate.pop("_alignment_matrix")
        if not np.isfinite(ate["rmse"]) or not np.all(np.isfinite(A)):
            raise DmVoError("ATE: the alignment is not finite")
        gts = np.stack([traj.gt_poses[i][:3, 3] for i in _gt_frames(traj)])
        gt_vo = (gts - A[:3, 3]) @ np.linalg.inv(A[:3, :3]).T  # ground truth mapped into the VO frame
        return ate, gt_vo
    except (DmVoError, ValueError, np.linalg.LinAlgError) as e:
        warnings.append(f"ATE not computed ({e}); the outputs are complete: compare trajectory.tum with the ground "
                        "truth yourself, e.g. 'dm-vo eval' with another alignment")
        return None, None


def _nothing_tracked(where: str, n: int, report: FrontendReport, untracked: Counter) -> str:
    """The one-line error of a run that tracked no frame: what happened to the frames, and what to try."""
    s = report.stats
    waiting = sum(c for r, c in untracked.items() if r.startswith("monocular initialisation"))
    what = (f"{s['skipped']} blank/blurred, {s['lost_frames']} lost, {waiting} waiting for monocular initialisation "
            f"of {n} frames")
    if s["invalid_depth_frames"]:
        what += f"; {s['invalid_depth_frames']} without usable depth, {report.first_depth_problem}"
    todo = "check the images, the intrinsics and that the camera moves"
    if waiting:
        todo = ("the monocular initialisation saw too little parallax: give a longer sequence or lower "
                "frontend.mono_init_parallax_deg" + (", or fix the depth" if s["invalid_depth_frames"] else ""))
    return f"{where}: no frame could be tracked ({what}); {todo}"


def _untracked(not_tracked: dict[int, str], traj: VOTrajectory) -> Counter:
    """Reason -> number of frames that did not end up in the trajectory."""
    tracked = set(traj.frame_indices)
    return Counter(r for i, r in not_tracked.items() if i not in tracked)


class _Untracked(FrameObserver):
    """Why each frame was not tracked (frame index -> reason; pending ones may be resolved later)."""

    def __init__(self) -> None:
        self.reasons: dict[int, str] = {}

    def on_frame(self, frame: Frame, result: FrameResult) -> None:
        if result.status in ("lost", "skipped", "pending"):
            self.reasons[frame.index] = result.reason or result.status


class _Recorder(FrameObserver):
    """Logs every frame and keyframe to the rerun recording (ground truth relative to the first known pose)."""

    def __init__(self, rec: RerunLogger, timings: Timings):
        self.rec = rec
        self.timings = timings
        self._gt0_inv: np.ndarray | None = None

    def on_frame(self, frame: Frame, result: FrameResult) -> None:
        with self.timings.timed("rerun"):
            for ev in result.keyframes:
                self.rec.log_keyframe(ev.kf_id, ev.pose)
            gt = None
            if frame.gt_pose is not None:
                self._gt0_inv = invert_pose(frame.gt_pose) if self._gt0_inv is None else self._gt0_inv
                gt = self._gt0_inv @ frame.gt_pose
            r = result
            kp = r.matches.kpts1[r.inliers] if r.matches is not None and r.inliers is not None else None
            self.rec.log_frame(frame.index, frame.timestamp, frame.image, frame.intrinsics, r.pose, r.status, kp,
                               r.reason, gt)


class _Progress(FrameObserver):
    """The tqdm progress bar: frames, fps, keyframes and lost frames so far."""

    def __init__(self, total: int | None):
        from tqdm import tqdm

        self.bar = tqdm(total=total, unit="frame", desc="dm-vo run", dynamic_ncols=True, leave=True)
        self.t0 = time.perf_counter()
        self.n = self.keyframes = self.lost = 0

    def on_frame(self, frame: Frame, result: FrameResult) -> None:
        self.n += 1
        self.keyframes += len(result.keyframes)
        self.lost += result.status == "lost"
        self.bar.update(1)
        el = time.perf_counter() - self.t0
        self.bar.set_postfix(fps=f"{self.n / max(el, 1e-9):.1f}", kf=self.keyframes, lost=self.lost, refresh=False)

    def close(self) -> None:
        self.bar.close()


def vo_matcher(matcher: Matcher | str | None, cfg: VOConfig) -> Matcher:
    """The matcher of a VO run: ``matcher`` itself, or the one it names (None: the config's; ``auto`` chooses,
    ``.choice`` says why) with VO's option defaults under the config's ``matcher_options``."""
    if matcher is not None and not isinstance(matcher, str):
        return matcher
    choice = choose_matcher(matcher or cfg.matcher)
    name = choice.name
    m = create_matcher(name, **{**choice.options, **VO_MATCHER_DEFAULTS.get(name, {}), **cfg.matcher_options})
    m.choice = choice
    return m


def _as_config(config: VOConfig | dict | str | os.PathLike | None) -> VOConfig:
    if isinstance(config, VOConfig):
        return config
    if isinstance(config, dict):
        return load_vo_config(None, config)
    return load_vo_config(config)


def run_sequence(
    source: Iterable[Frame],
    out_dir: str | os.PathLike,
    matcher: Matcher | str | None = None,
    config: VOConfig | dict | str | os.PathLike | None = None,
    rerun: str | bool | None = None,
    progress: bool = True,
    loop_detector: Any = None,
    observers: Iterable[FrameObserver] = (),
) -> dict:
    """Run VO over ``source`` (a FrameSource or any iterable of Frames) and write the outputs into ``out_dir``.

    ``rerun``: also stream the recording to a viewer (True: the default local viewer, a URL, or "spawn").
    ``observers``: more ``FrameObserver``s of the frontend (e.g. a benchmark's). Returns the summary (also
    written as summary.json); its ``seconds`` include ``map`` (map.db) and ``rerun`` (recording) writes.
    """
    cfg = _as_config(config)
    matcher = vo_matcher(matcher, cfg)
    where = str(getattr(source, "path", "") or "frames")
    if loop_detector is None and cfg.loop_closure.enabled:
        from dm_vo.reloc.loop_closure import LoopConfig, RetrievalLoopDetector

        loop_detector = RetrievalLoopDetector(matcher, LoopConfig.from_mapping(cfg.loop_closure.options,
                                                                               "loop_closure.options"))
    meta = {"pose_source": "vo", "matcher": getattr(matcher, "name", type(matcher).__name__), "source": where}
    if cfg.map.descriptors:
        meta["descriptor_kind"] = DESCRIPTOR_KIND
    warnings: list[str] = []
    size_guard = FrameSizeGuard(cfg.max_image_side, where, warnings.append)
    io = Timings(("decode", "map", "rerun"))  # outside the frontend: reading frames, map.db, the recording
    untracked = _Untracked()
    t_start = time.perf_counter()
    with atomic_dir(out_dir, command="run") as tmp:  # marked: a later run may replace it
        rec = bar = None
        try:
            with io.timed("rerun"):
                rec = RerunLogger(tmp / "recording.rrd", rerun, cfg.rerun) if cfg.rerun.enabled else None
            bar = _Progress(frame_count(source, cfg.max_frames)) if progress else None
            with io.timed("map"):
                mapw = MapWriter(tmp / "map.db", meta=meta, jpeg_quality=cfg.map.jpeg_quality)
            with mapw:
                store = MapKeyframeStore(mapw, global_descriptor if cfg.map.descriptors else None, io)
                frontend = Frontend(matcher, cfg.frontend, cfg.two_view, cfg.pnp, cfg.graph, loop_detector, store,
                                    cfg.local_ba, [untracked, rec and _Recorder(rec, io), bar, *observers],
                                    smoothing=cfg.smoothing)
                n = 0
                for frame in checked_frames(source, cfg.max_frames, where, size_guard, io):
                    n += 1
                    frontend.process(frame)
                if n == 0:
                    raise DmVoError(f"{where}: the source yielded no frames; check the path and topic")
                report = frontend.finish()
                traj = report.trajectory
                reasons = _untracked(untracked.reasons, traj)
                if len(traj.poses) == 0:
                    raise DmVoError(_nothing_tracked(where, n, report, reasons))
                with io.timed("map"):
                    for kid, pose in zip(traj.kf_ids, traj.kf_poses):
                        mapw.update_pose(kid, pose)
                    mapw.set_meta("keyframes", len(traj.kf_ids))
                    mapw.set_meta("monocular", int(report.mono))
                    mapw.close()
            elapsed = time.perf_counter() - t_start
            ate = _write_results(tmp, where, report, rec, warnings)
            summary = _summary(report, n, elapsed, io, matcher, where, ate, cfg)
            summary["untracked_frames"] = n - len(traj.poses)
            summary["untracked_reasons"] = dict(reasons.most_common())
            summary["downscaled_frames"] = size_guard.downscaled
            summary["warnings"] = warnings = report.warnings + warnings
            for w in warnings:
                log.warning("%s: warning: %s", where, w)
            (tmp / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
        finally:
            if bar is not None:
                bar.close()
            if rec is not None:
                rec.close()
    return summary


def _write_results(tmp: Path, where: str, report: FrontendReport, rec: RerunLogger | None,
                   warnings: list[str]) -> dict | None:
    """trajectory.tum, keyframes.tum, the plot and the recording's final paths; the ATE (None: no ground truth
    or not computable, then ``warnings`` says why)."""
    traj = report.trajectory
    write_tum(tmp / "trajectory.tum", Trajectory(traj.timestamps, traj.poses))
    write_tum(tmp / "keyframes.tum", Trajectory(traj.kf_timestamps, traj.kf_poses))
    ate, gt_vo = _evaluate(traj, report.mono, warnings)
    if ate is not None:
        drift = scale_warning(ate["motion_ratio"], ate["rmse"], ate["rmse_standing_still"])
        if drift:
            warnings.append(drift)
    if ate is not None and traj.unsmoothed_poses is not None:  # the same frames before the motion prior
        before = _ate(dataclasses.replace(traj, poses=traj.unsmoothed_poses), report.mono)
        ate["rmse_unsmoothed"] = before["rmse"] if before is not None else None
    if rec is not None:
        rec.log_final(traj.poses[:, :3, 3], traj.kf_poses[:, :3, 3], gt_vo)
    # The VO frame is the first camera's (OpenCV: y down), so the top view is x-z.
    title = f"{Path(where).name}: {len(traj.poses)} tracked frames"
    if ate is not None:
        title += f", ATE {ate['alignment']} {ate['rmse'] * 100:.2f} cm"
    plot_trajectories(tmp / "trajectory.png", gt_vo, traj.poses[:, :3, 3], title=title, up_axis=1)
    return ate


def _summary(report: FrontendReport, n: int, elapsed: float, io: Timings, matcher, where: str, ate: dict | None,
             cfg: VOConfig) -> dict:
    s, traj = report.stats, report.trajectory
    tm = {**report.timings, **io}
    tm["total"] = elapsed
    # local_ba: only when enabled; tracking_icp: RGB-D tracking frames' depth ICP (local_ba.track_icp)
    timed = ("decode", "matcher", "geometry", "graph", "local_ba", "tracking_icp", "map", "rerun")
    tm["other"] = max(elapsed - sum(tm.get(k, 0.0) for k in timed), 0.0)
    return {
        "source": where,
        "matcher": getattr(matcher, "name", type(matcher).__name__),
        "matcher_choice": choice.to_json() if (choice := getattr(matcher, "choice", None)) is not None else None,
        "matcher_info": matcher.run_info() if hasattr(matcher, "run_info") else None,  # e.g. the input size used
        "mode": "monocular" if report.mono else "rgbd",
        "frames": n,
        "tracked_frames": len(traj.poses),
        "keyframes": len(traj.kf_ids),
        "skipped_frames": s["skipped"],
        "lost_frames": s["lost_frames"],
        "tracking_losses": s["tracking_losses"],
        "segments": s["segments"],
        "reconnections": s["reconnections"],
        "relocalizations": s["relocalizations"],
        "loop_closures": s["loop_closures"],
        "keyframe_reuses": s["keyframe_reuses"],
        "keyframe_reuses_refused": s["reuses_refused"],  # monocular: the two poses disagreed (mono_reuse_agreement)
        "rescued_frames": s["rescued"],  # tracked against the frame before, made a keyframe (rescue_from_previous)
        "rotation_only_frames": s["rotation_only"],
        "invalid_depth_frames": s["invalid_depth_frames"],  # depth not usable (NaN/inf/0/out of range): no depth
        "keyframes_without_depth": s["keyframes_without_depth"],  # RGB-D run: keyframes with triangulated points
        "fps": n / elapsed if elapsed > 0 else None,
        "seconds": {k: round(v, 4) for k, v in tm.items()},
        "ate": ate,
        "graph": {"nodes": len(traj.kf_ids), "robust": cfg.graph.robust, "loop_kernel": cfg.graph.loop_robust,
                  "rejected_loops": int(getattr(report.graph, "rejected_loops", 0))},
        "smoothing": {"enabled": traj.unsmoothed_poses is not None},  # motion prior (dm_vo.tracking.smoothing)
        "local_ba": {"enabled": report.local_ba, "runs": s.get("local_ba_runs", 0),
                     "local_map_tracked": s.get("local_map_tracked", 0),  # frames posed from the window's landmarks
                     "blurred_keyframes": s.get("blurred_keyframes", 0),  # keyframes whose projection sigma was widened
                     # depth-ICP factors over all solves, and those the solution agreed with (local_ba.icp)
                     "icp_factors": s.get("icp_factors", 0), "icp_consistent": s.get("icp_consistent", 0),
                     "icp_track_tried": s.get("icp_track_tried", 0), "icp_track_fused": s.get("icp_track_fused", 0)},
        # readout of the camera's rolling shutter (0: global shutter) and the frames rectified with their velocity
        "rolling_shutter": {"readout_ms": s["rolling_shutter_ms"], "frames": s["rolling_shutter_frames"]},
    }
