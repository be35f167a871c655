"""Rerun recording of a VO run: camera frustum, trajectory, current image with matches, keyframes, ground truth.

Entity layout (world is right-handed, camera poses are OpenCV camera-to-world)::

    world/camera                 Transform3D of the current camera + Pinhole (its frustum)
    world/camera/image           the current frame (JPEG) with world/camera/image/matches (2-D points)
    world/trajectory             line strip of the tracked positions
    world/keyframes              3-D points at keyframe positions; world/keyframes/final after optimisation
    world/ground_truth           line strip of the ground truth (when the source has it)
    status                       text log of tracking events (lost, new segment, ...)

Recordings go to a file (``rr.FileSink``) and, with ``stream``, to a running viewer (``rr.GrpcSink``) or a
spawned one. Trajectory strips are re-logged every few frames, with a bounded length, to keep cost flat.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import cv2
import numpy as np
import rerun as rr

from dm_vo.transforms import rot_to_quat


@dataclass
class RerunConfig:
    enabled: bool = True  # write recording.rrd
    image_every: int = 1  # log the current image every N frames
    image_max_width: int = 640
    jpeg_quality: int = 75
    strip_every: int = 10  # re-log the trajectory strip every N frames
    max_strip_points: int = 5000


class RerunLogger:
    """Logs one VO run into a recording; ``close()`` flushes the file."""

    def __init__(self, path: str | os.PathLike | None, stream: str | bool | None = None, config: RerunConfig | None = None,
                 application_id: str = "dm-vo"):
        self.cfg = config or RerunConfig()
        self.rec = rr.RecordingStream(application_id)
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
        self._positions: list[np.ndarray] = []
        self._kf_positions: list[np.ndarray] = []
        self._gt: list[np.ndarray] = []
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
            self._positions.append(pose[:3, 3].copy())
        key = (intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy, intrinsics.width, intrinsics.height)
        if key != self._intr_logged:
            self.rec.log("world/camera", rr.Pinhole(image_from_camera=intrinsics.K, resolution=[intrinsics.width, intrinsics.height],
                                                   camera_xyz=rr.ViewCoordinates.RDF, image_plane_distance=0.1))
            self._intr_logged = key
        if gt_pose is not None:
            self._gt.append(gt_pose[:3, 3].copy())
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
            pts = (np.asarray(kpts, np.float64) + 0.5) * s - 0.5
            self.rec.log("world/camera/image/matches", rr.Points2D(pts, radii=1.5, colors=[0, 255, 0]))
        else:
            self.rec.log("world/camera/image/matches", rr.Clear(recursive=False))

    def log_keyframe(self, kf_id: int, pose: np.ndarray) -> None:
        self._kf_positions.append(pose[:3, 3].copy())
        self.rec.log("world/keyframes", rr.Points3D(np.array(self._kf_positions), radii=0.01, colors=[255, 160, 0]))

    def _log_strips(self) -> None:
        m = self.cfg.max_strip_points
        if len(self._positions) >= 2:
            self.rec.log("world/trajectory", rr.LineStrips3D([np.array(self._positions[-m:])], colors=[[40, 120, 255]]))
        if len(self._gt) >= 2:
            self.rec.log("world/ground_truth", rr.LineStrips3D([np.array(self._gt[-m:])], colors=[[120, 120, 120]]))

    def log_final(self, positions: np.ndarray, kf_positions: np.ndarray, gt_aligned: np.ndarray | None = None) -> None:
        """The optimised trajectory and keyframes (static, shown over the whole timeline)."""
        if len(positions) >= 2:
            self.rec.log("world/trajectory_final", rr.LineStrips3D([positions], colors=[[0, 200, 80]]), static=True)
        if len(kf_positions):
            self.rec.log("world/keyframes_final", rr.Points3D(kf_positions, radii=0.015, colors=[255, 80, 0]), static=True)
        if gt_aligned is not None and len(gt_aligned) >= 2:
            self.rec.log("world/ground_truth", rr.LineStrips3D([gt_aligned], colors=[[120, 120, 120]]), static=True)

    def close(self) -> None:
        self._log_strips()
        self.rec.flush()
        self.rec.disconnect()
