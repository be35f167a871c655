"""The camera's velocity from the last tracked poses, for rolling-shutter rectification (``dm_vo.geometry.
rolling_shutter``): a constant-velocity guess before a frame is tracked, its own backward difference after."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from dm_vo.geometry.rolling_shutter import velocity_between
from dm_vo.tracking.keyframes import Keyframe
from dm_vo.tracking.relative_pose import Relative, RelativePose
from dm_vo.tracking.timing import Timings
from dm_vo.types import CameraVelocity, Frame


class MotionModel:
    """``prepare(frame)`` gives a frame the configured readout (``readout_ms``; None keeps the source's) and the
    previous frame's velocity; ``retrack`` re-estimates a tracked frame with its own velocity; ``remember`` keeps
    a frame's final pose. No velocity across a gap of more than ``max_gap_s``."""

    def __init__(self, readout_ms: float | None = None, stats: dict | None = None, max_gap_s: float = 0.25,
                 iterations: int = 2):
        self.readout_ms = readout_ms
        self.stats = stats if stats is not None else {}  # rolling_shutter_frames, rolling_shutter_ms
        self.max_gap_s = max_gap_s
        self.iterations = iterations
        self._prev: tuple[float, np.ndarray, Frame] | None = None  # the last frame with a final pose
        self._prev2: tuple[float, np.ndarray, Frame] | None = None  # and the one before it
        self._velocity: CameraVelocity | None = None

    def prepare(self, frame: Frame) -> Frame:
        """A shallow copy of ``frame`` (the caller's stays untouched) with the configured readout and the previous
        frame's velocity."""
        intr = frame.intrinsics if self.readout_ms is None else replace(frame.intrinsics,
                                                                         readout_s=self.readout_ms / 1000.0)
        return replace(frame, intrinsics=intr, velocity=self._velocity if self._recent(frame.timestamp) else None)

    def retrack(self, frame: Frame, kf: Keyframe, kf_pose: np.ndarray, rel: Relative, relpose: RelativePose,
                refine: bool | None, timings: Timings) -> Relative:
        """``rel`` re-estimated (geometry only, same matches) with the frame's own velocity, from its pose and the
        previous frame's, when its camera has a rolling shutter: the prediction it was tracked with lags a frame."""
        if frame.intrinsics.readout_s <= 0.0:
            return rel
        self.stats["rolling_shutter_ms"] = frame.intrinsics.readout_s * 1000.0
        for _ in range(self.iterations):
            vel = self._velocity_at(frame, kf_pose @ rel.T_kc)
            if vel is None:
                break
            frame.velocity = vel
            with timings.timed("geometry"):
                again = relpose.from_matches(kf, frame, rel.matches, refine)
            if again is None:
                break
            rel = again
        if frame.velocity is not None:
            self.stats["rolling_shutter_frames"] = self.stats.get("rolling_shutter_frames", 0) + 1
        return rel

    def remember(self, frame: Frame, pose: np.ndarray) -> None:
        """The final pose of ``frame``: the next frame's velocity guess and difference start from it, and the
        previous frame (a keyframe's points are rectified with it later) gets the central difference."""
        pose = np.array(pose, np.float64)
        self._velocity = self._velocity_at(frame, pose)
        if self._velocity is not None and self._prev2 is not None and self._prev[0] - self._prev2[0] <= self.max_gap_s:
            central = velocity_between(self._prev2[1], pose, frame.timestamp - self._prev2[0], self._prev[1])
            if central is not None:
                self._prev[2].velocity = central
        self._prev2 = self._prev
        self._prev = (frame.timestamp, pose, frame)

    def _velocity_at(self, frame: Frame, pose: np.ndarray) -> CameraVelocity | None:
        if not self._recent(frame.timestamp):
            return None
        t_prev, pose_prev, prev = self._prev
        vel = velocity_between(pose_prev, pose, frame.timestamp - t_prev)
        if vel is not None and prev.velocity is None:
            prev.velocity = vel  # a segment's first keyframe gets the forward difference
        return vel

    def _recent(self, t: float) -> bool:
        return self._prev is not None and 0.0 < t - self._prev[0] <= self.max_gap_s
