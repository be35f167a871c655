"""Rerun recording of a VO run: camera frustum, trajectory, current image with matches, keyframes, ground truth.

Entity layout (world is right-handed, camera poses are OpenCV camera-to-world)::

    world/camera                 Transform3D of the current camera + Pinhole (its frustum)
    world/camera/image           the current frame (JPEG) with world/camera/image/matches (2-D points)
    world/trajectory/<k>         the tracked positions, as line-strip segments of at most strip_segment_points
    world/keyframes/<k>          3-D points at keyframe positions (segments too); world/keyframes_final after
                                 optimisation, world/trajectory_final likewise
    world/ground_truth/live/<k>  ground truth as it streams in (when the source has it); world/ground_truth: the
                                 ground truth aligned to the VO frame, logged at the end
    status                       text log of tracking events (lost, new segment, ...)

Recordings go to a file (``rr.FileSink``) and, with ``stream``, to a running viewer (``rr.GrpcSink``) or a
spawned one.

Cost and memory stay flat in the sequence length: a growing polyline is never re-logged whole. It is split into
segment entities of at most ``strip_segment_points`` points; only the open segment is re-logged (every
``strip_every`` frames) and kept in memory, closed segments stay in the recording as they are, and segments
beyond ``max_strip_points`` live points are cleared (re-logging a whole 5000-point strip every 10 frames, alone,
grew RSS by ~10 MB per 1000 frames until the cap). Match points get their colour and radius once, statically,
so each frame logs only positions. The SDK itself keeps ~3 KB per chunk it has written until the stream closes
(measured with and without the .rrd footer), so a file-only recording batches ``batch_seconds`` of data per
chunk: rerun's 0.2 s default means one chunk per entity per frame at VO frame rates, ~10 MB per 1000 frames.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import ClassVar

import cv2
import numpy as np
import rerun as rr

from dm_vo.atomic import interrupts_deferred
from dm_vo.config_merge import NON_NEGATIVE, at_least, between
from dm_vo.geometry.transforms import rot_to_quat


@dataclass
class RerunConfig:
    enabled: bool = True  # write recording.rrd
    image_every: int = 1  # log the current image every N frames
    image_max_width: int = 640
    jpeg_quality: int = 75
    strip_every: int = 10  # re-log the open trajectory segment every N frames
    max_strip_points: int = 5000  # live trajectory points shown; older segments are cleared (0: keep all)
    strip_segment_points: int = 200  # points per trajectory / keyframe segment entity (bounds each message)
    batch_seconds: float = 5.0  # file-only recordings: data batched into one chunk per entity for this long

    RANGES: ClassVar[dict] = {  # checked by dm_vo.config_merge.merge_config
        "image_every": at_least(1), "image_max_width": at_least(16), "jpeg_quality": between(1, 100),
        "strip_every": at_least(1), "max_strip_points": NON_NEGATIVE, "strip_segment_points": at_least(2),
        "batch_seconds": NON_NEGATIVE,
    }


class SegmentedPath:
    """A growing set of 3-D positions logged as fixed-size segment entities ``<path>/<k>``.

    ``lines``: consecutive segments share their end point so the polyline is continuous. Only the open segment
    is kept here; ``max_points`` > 0 clears the oldest segments once more points than that are live.
    """

    def __init__(self, rec: rr.RecordingStream, path: str, segment_points: int, max_points: int = 0,
                 lines: bool = True, color: tuple[int, int, int] = (255, 255, 255), radius: float | None = None):
        self.rec = rec
        self.path = path
        self.segment_points = max(int(segment_points), 2)
        self.max_points = int(max_points)
        self.lines = lines
        self.color = list(color)
        self.radius = radius
        self.total = 0  # positions added so far
        self._open: list[np.ndarray] = []
        self._k = 0
        self._live: list[tuple[int, int]] = []  # (segment, points) of the closed segments still shown
        self._dirty = False

    def entity(self, k: int) -> str:
        return f"{self.path}/{k:05d}"

    def add(self, p: np.ndarray) -> None:
        self._open.append(np.asarray(p, np.float64)[:3].copy())
        self.total += 1
        self._dirty = True
        if len(self._open) >= self.segment_points:
            self.flush()
            self._live.append((self._k, len(self._open)))
            self._k += 1
            self._open = [self._open[-1]] if self.lines else []
            self._trim()

    def _trim(self) -> None:
        if self.max_points <= 0:
            return
        shown = len(self._open) + sum(n for _, n in self._live)
        while self._live and shown > self.max_points:
            k, n = self._live.pop(0)
            self.rec.log(self.entity(k), rr.Clear(recursive=False))
            shown -= n

    def flush(self) -> None:
        """Log the open segment if it changed since it was last logged."""
        if not self._dirty or len(self._open) < (2 if self.lines else 1):
            return
        pts = np.array(self._open)
        if self.lines:
            self.rec.log(self.entity(self._k), rr.LineStrips3D([pts], colors=[self.color]))
        else:
            self.rec.log(self.entity(self._k), rr.Points3D(pts, radii=self.radius, colors=[self.color]))
        self._dirty = False

    def clear_all(self) -> None:
        """Clear every segment from now on (e.g. live data replaced by a final version)."""
        # One flat clear per logged segment: rerun deprecates recursive clears.
        for k in [k for k, _ in self._live] + [self._k]:
            self.rec.log(self.entity(k), rr.Clear(recursive=False))
        self._live = []


class RerunLogger:
    """Logs one VO run into a recording; ``close()`` flushes the file."""

    def __init__(self, path: str | os.PathLike | None, stream: str | bool | None = None, config: RerunConfig | None = None,
                 application_id: str = "dm-vo"):
        self.cfg = config or RerunConfig()
        # The SDK keeps ~3 KB per chunk for the whole run (with or without the .rrd footer), so a slow VO loop
        # with rerun's 0.2 s default batching (3-4 chunks per frame) grows ~10 MB per 1000 frames. A file-only
        # recording batches longer; a live viewer keeps rerun's low-latency default.
        batcher = None
        if not stream and self.cfg.batch_seconds > 0:
            batcher = rr.ChunkBatcherConfig(flush_tick=float(self.cfg.batch_seconds), flush_num_bytes=8 << 20)
        with interrupts_deferred():  # interrupted inside, the half-built stream's __del__ fails at exit
            self.rec = rr.RecordingStream(application_id, batcher_config=batcher)
        sinks = []
        if path is not None:
            sinks.append(rr.FileSink(str(path)))
        if stream:
            if stream == "spawn":
                rr.spawn(connect=False, recording=self.rec)
                sinks.append(rr.GrpcSink())
            else:
                sinks.append(rr.GrpcSink(stream) if isinstance(stream, str) else rr.GrpcSink())
        if sinks:
            self.rec.set_sinks(*sinks)
        self.rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self.rec.log("world/camera/image/matches", rr.Points2D.from_fields(radii=1.5, colors=[0, 255, 0]), static=True)
        seg, cap = self.cfg.strip_segment_points, self.cfg.max_strip_points
        self.trajectory = SegmentedPath(self.rec, "world/trajectory", seg, cap, color=(40, 120, 255))
        self.ground_truth = SegmentedPath(self.rec, "world/ground_truth/live", seg, cap, color=(120, 120, 120))
        self.keyframes = SegmentedPath(self.rec, "world/keyframes", seg, lines=False, color=(255, 160, 0), radius=0.01)
        self._n = 0
        self._intr_logged: tuple | None = None

    def _time(self, index: int, timestamp: float) -> None:
        self.rec.set_time("frame", sequence=int(index))
        self.rec.set_time("time", duration=float(timestamp))

    def log_frame(self, index: int, timestamp: float, image: np.ndarray, intrinsics, pose: np.ndarray | None,
                  status: str, kpts: np.ndarray | None = None, reason: str = "", gt_pose: np.ndarray | None = None) -> None:
        """One processed frame: pose (if tracked), image with its inlier keypoints, status text."""
        self._time(index, timestamp)
        self._n += 1
        if pose is not None:
            q = rot_to_quat(pose[:3, :3])
            self.rec.log("world/camera", rr.Transform3D(translation=pose[:3, 3], quaternion=rr.Quaternion(xyzw=q)))
            self.trajectory.add(pose[:3, 3])
        key = (intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy, intrinsics.width, intrinsics.height)
        if key != self._intr_logged:
            self.rec.log("world/camera", rr.Pinhole(image_from_camera=intrinsics.K, resolution=[intrinsics.width, intrinsics.height],
                                                   camera_xyz=rr.ViewCoordinates.RDF, image_plane_distance=0.1))
            self._intr_logged = key
        if gt_pose is not None:
            self.ground_truth.add(gt_pose[:3, 3])
        if self.cfg.image_every > 0 and self._n % self.cfg.image_every == 0:
            self._log_image(image, intrinsics, kpts)
        if status in ("lost", "skipped") or "segment" in reason:
            self.rec.log("status", rr.TextLog(f"frame {index}: {status} {reason}".strip(), level="WARN"))
        if self._n % max(self.cfg.strip_every, 1) == 0:
            self._log_strips()

    def _log_image(self, image: np.ndarray, intrinsics, kpts: np.ndarray | None) -> None:
        h, w = image.shape[:2]
        s = min(1.0, self.cfg.image_max_width / w)
        small = cv2.resize(image, (round(w * s), round(h * s)), interpolation=cv2.INTER_AREA) if s < 1 else image
        ok, jpg = cv2.imencode(".jpg", small, [cv2.IMWRITE_JPEG_QUALITY, self.cfg.jpeg_quality])
        if not ok:
            return
        # The image is logged at the camera's resolution scale so matches line up with the pinhole model.
        self.rec.log("world/camera/image", rr.EncodedImage(contents=jpg.tobytes(), media_type="image/jpeg"))
        if kpts is not None and len(kpts):
            pts = np.asarray(kpts, np.float64)
            if s != 1.0:
                pts = (pts + 0.5) * s - 0.5
            self.rec.log("world/camera/image/matches", rr.Points2D(pts))
        else:
            self.rec.log("world/camera/image/matches", rr.Clear(recursive=False))

    def log_keyframe(self, kf_id: int, pose: np.ndarray) -> None:
        self.keyframes.add(pose[:3, 3])
        self.keyframes.flush()

    def _log_strips(self) -> None:
        self.trajectory.flush()
        self.ground_truth.flush()

    def log_final(self, positions: np.ndarray, kf_positions: np.ndarray, gt_aligned: np.ndarray | None = None) -> None:
        """The optimised trajectory and keyframes (static, shown over the whole timeline)."""
        self._log_strips()
        if len(positions) >= 2:
            self.rec.log("world/trajectory_final", rr.LineStrips3D([positions], colors=[[0, 200, 80]]), static=True)
        if len(kf_positions):
            self.rec.log("world/keyframes_final", rr.Points3D(kf_positions, radii=0.015, colors=[255, 80, 0]), static=True)
        if gt_aligned is not None and len(gt_aligned) >= 2:
            self.ground_truth.clear_all()  # from the last frame on, the aligned ground truth replaces the live one
            self.rec.log("world/ground_truth", rr.LineStrips3D([gt_aligned], colors=[[120, 120, 120]]), static=True)

    def close(self) -> None:
        self._log_strips()
        self.rec.flush()
        self.rec.disconnect()
