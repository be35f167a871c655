"""What tracking hands out: per frame a ``FrameResult`` (with the ``KeyframeEvent`` of each new keyframe), at
the end a ``FrontendReport`` (the optimised ``VOTrajectory``, graph, counters, timings); and the
``FrameObserver`` interface through which recording, progress and logs receive them."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from dm_vo.frame_records import to_pose
from dm_vo.matchers.base import Matches
from dm_vo.types import Frame

if TYPE_CHECKING:
    from dm_vo.graph import PoseGraph


@dataclass
class KeyframeEvent:
    """A new keyframe: id, its frame, the pose estimate now, its dense metric depth (None in monocular runs and
    for frames without usable depth) and sparse points (monocular) for the map."""

    kf_id: int
    frame: Frame
    pose: np.ndarray
    points_uv: np.ndarray | None = None
    points_depth: np.ndarray | None = None
    descriptor: np.ndarray | None = None  # global descriptor (computed when relocalization is on)
    depth: np.ndarray | None = None


@dataclass
class FrameResult:
    index: int
    timestamp: float
    status: str  # keyframe | tracked | pending (monocular initialisation) | lost | skipped
    pose: np.ndarray | None = None  # camera-to-world estimate at this time
    kf_id: int | None = None
    matches: Matches | None = None  # against the keyframe it was tracked to
    inliers: np.ndarray | None = None
    reason: str = ""  # why not tracked; "relocalized against keyframe N (M inliers)" after a relocalization
    keyframes: list[KeyframeEvent] = field(default_factory=list)
    timings: dict[str, float] = field(default_factory=dict)


@dataclass
class VOTrajectory:
    """Final result: poses of every tracked frame and keyframe after the last optimisation."""

    frame_indices: list[int]
    timestamps: np.ndarray
    poses: np.ndarray  # [N,4,4]
    kf_ids: list[int]
    kf_timestamps: np.ndarray
    kf_poses: np.ndarray
    gt_poses: list[np.ndarray | None]
    unsmoothed_poses: np.ndarray | None = None  # [N,4,4] before the motion prior (None: not smoothed)

    @classmethod
    def from_records(cls, recs: np.ndarray, kf_poses: dict[int, np.ndarray],
                     kf_times: dict[int, float]) -> VOTrajectory:
        """Every tracked frame's pose = its keyframe's (optimised) pose @ T_kc; ``recs``: ``FrameRecords`` rows."""
        recs = recs[np.argsort(recs["index"], kind="stable")]
        kf_T = np.array([kf_poses[int(k)] for k in recs["kf_id"]]).reshape(-1, 4, 4)
        gts = to_pose(recs["gt"])
        kids = sorted(kf_poses)
        return cls(
            frame_indices=recs["index"].tolist(),
            timestamps=recs["timestamp"].astype(np.float64),
            poses=kf_T @ to_pose(recs["T_kc"]),
            kf_ids=kids,
            kf_timestamps=np.array([kf_times[k] for k in kids], np.float64),
            kf_poses=np.array([kf_poses[k] for k in kids]).reshape(-1, 4, 4),
            gt_poses=[g if h else None for g, h in zip(gts, recs["has_gt"])],
        )


@dataclass
class FrontendReport:
    """``Frontend.finish()``: the trajectory and what the run did (counters, seconds per part, input warnings)."""

    trajectory: VOTrajectory
    mono: bool
    stats: dict[str, int]
    timings: dict[str, float]
    warnings: list[str]
    first_depth_problem: str  # "frame N: ..." of the first frame without usable depth, "" if none
    graph: PoseGraph
    local_ba: bool  # local bundle adjustment was on
    record_bytes: int  # memory the per-frame trajectory records took


class FrameObserver:
    """Receives every processed frame and the final report (recording, progress, logs); override either."""

    def on_frame(self, frame: Frame, result: FrameResult) -> None:
        """After ``Frontend.process(frame)``; ``frame`` is the frame as given (before the depth checks)."""

    def on_finish(self, report: FrontendReport) -> None:
        """After ``Frontend.finish()``."""
