"""A video file (MP4, MOV, AVI, MKV, WebM: what OpenCV's FFmpeg backend decodes) as a frame sequence.

Frames are decoded one at a time; ``start`` / ``step`` / ``max_frames`` skip frames without converting them.
Timestamps are the frames' presentation times in seconds from the start of the video (variable frame rate
phone videos keep their real timing); a container without usable times gets index / frame rate.
Intrinsics: ``--intrinsics`` (numbers or a file), else ``<video stem>.intrinsics.txt`` or one of the usual
intrinsics files (``intrinsics.txt``, ...) beside the video. Ground truth (optional): ``<video stem>.groundtruth.tum``
or ``groundtruth.tum`` beside the video, times on the video's clock (0 = its first frame).
A video has no depth: runs are monocular. A file that ends early (frames missing at the end) follows
``on_truncated``: every decodable frame, then a warning ("warn") or an error ("error").
"""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Iterator

import numpy as np

from dm_vo.errors import DmVoError
from dm_vo.frame_checks import check_image_pixels
from dm_vo.sources.base import FrameSource
from dm_vo.sources.config import FrameSelector, SourceConfig
from dm_vo.sources.intrinsics import INTRINSICS_FILE_NAMES, CameraSpec, load_intrinsics_file, resolve_intrinsics_arg
from dm_vo.types import Frame

log = logging.getLogger("dm_vo.sources")

VIDEO_EXTENSIONS = (".mp4", ".m4v", ".mov", ".avi", ".mkv", ".webm")


def is_video_file(path: Path) -> bool:
    return path.suffix.lower() in VIDEO_EXTENSIONS


def _open_capture(path: Path):
    """An opened ``cv2.VideoCapture`` on the FFmpeg backend; DmVoError when the file cannot be decoded."""
    os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")  # FFmpeg's own stderr lines; our error says it instead
    import cv2

    level = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)  # OpenCV's warning for a file it cannot open
    try:
        cap = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG)
    finally:
        cv2.utils.logging.setLogLevel(level)
    if not cap.isOpened():
        raise DmVoError(f"{path}: not a video this build of OpenCV can decode (damaged, truncated or an unknown "
                        "codec); re-encode it (e.g. ffmpeg -i IN -c:v libx264 OUT.mp4) or extract its frames to a "
                        "folder")
    return cap


def _side_file(path: Path, names: tuple[str, ...]) -> Path | None:
    return next((path.parent / n for n in names if (path.parent / n).is_file()), None)


def video_intrinsics(path: Path, cfg: SourceConfig) -> CameraSpec:
    """``--intrinsics`` if given, else an intrinsics file beside the video; DmVoError if neither."""
    spec = resolve_intrinsics_arg(cfg.intrinsics)
    if spec is not None:
        return spec
    found = _side_file(path, (f"{path.stem}.intrinsics.txt", *INTRINSICS_FILE_NAMES))
    if found is not None:
        return load_intrinsics_file(found)
    raise DmVoError(f"{path}: no camera intrinsics for this video; pass --intrinsics fx,fy,cx,cy[,k1,k2,p1,p2,k3] "
                    f"or write 'fx fy cx cy' into {path.stem}.intrinsics.txt beside it")


class VideoSource(FrameSource):
    """Frames of one video file (see the module docstring)."""

    def __init__(self, path: str | Path, cfg: SourceConfig | None = None):
        import cv2

        self.cfg = cfg or SourceConfig()
        self.file = Path(path)
        self.path = str(self.file)
        cap = _open_capture(self.file)
        try:
            ok, image = cap.read()
            self.frame_count = max(int(cap.get(cv2.CAP_PROP_FRAME_COUNT)), 0)  # container's count; 0 = unknown
            rate = float(cap.get(cv2.CAP_PROP_FPS))
        finally:
            cap.release()
        if not ok or image is None:
            raise DmVoError(f"{self.file}: the video has no decodable frame; check the file or re-encode it")
        h, w = image.shape[:2]
        check_image_pixels(w, h, str(self.file))
        self.size = (w, h)
        self.rate = rate if np.isfinite(rate) and 0 < rate < 1000 else float(self.cfg.fps)
        self.camera = video_intrinsics(self.file, self.cfg)
        self.intrinsics = self.camera.for_image(w, h, str(self.file))  # a wrong calibration fails before decoding
        self.gt = self._ground_truth()
        self.stats = {"frames": 0, "truncated": 0}

    def _ground_truth(self):
        gt_file = _side_file(self.file, (f"{self.file.stem}.groundtruth.tum", "groundtruth.tum"))
        if gt_file is None:
            return None
        from dm_vo.trajectory_io import read_tum

        return read_tum(gt_file)

    def length_hint(self) -> int | None:
        return FrameSelector(self.cfg).count(self.frame_count) if self.frame_count else None

    @property
    def has_ground_truth(self) -> bool:
        return self.gt is not None

    def _gt_pose(self, t: float) -> np.ndarray | None:
        if self.gt is None:
            return None
        from dm_vo.sources.files import poses_at

        return poses_at(np.array([t]), self.gt.timestamps, self.gt.poses, self.cfg.gt_tolerance_s,
                        self.cfg.gt_interpolation)[0]

    def __iter__(self) -> Iterator[Frame]:
        import cv2

        self.stats = {"frames": 0, "truncated": 0}
        sel = FrameSelector(self.cfg)
        cap = _open_capture(self.file)
        last_t, raw = -np.inf, 0
        try:
            while not sel.done:
                if not cap.grab():
                    break
                i, raw = raw, raw + 1
                if not sel.keep(i):
                    continue
                ok, image = cap.retrieve()
                if not ok or image is None:
                    break
                t = self._time(cap.get(cv2.CAP_PROP_POS_MSEC), i, last_t)
                if image.shape[1::-1] != self.size:
                    raise DmVoError(f"{self.file}: frame {i} is {image.shape[1]}x{image.shape[0]} but the video "
                                    f"starts at {self.size[0]}x{self.size[1]}; split the video where the size changes")
                last_t = t
                sel.accept()
                frame = Frame(self.stats["frames"], t, image, self.intrinsics, None, self._gt_pose(t),
                              f"{self.file.name} frame {i}", {"source_index": i})
                self.stats["frames"] += 1
                yield frame
        finally:
            cap.release()
        if self.stats["frames"] == 0:
            raise DmVoError(f"{self.file}: no frame was kept (start={self.cfg.start} with {raw} frames in the "
                            "video); lower the start frame")
        if not sel.done and self.frame_count and raw < self.frame_count:
            self.stats["truncated"] = self.frame_count - raw
            msg = (f"{self.file}: the video ends after {raw} of its {self.frame_count} frames (truncated or "
                   "damaged)")
            if self.cfg.on_truncated == "error":
                raise DmVoError(msg + "; re-encode or re-copy it, or set on_truncated=warn to use the frames read")
            log.warning("%s; the %d frames before are used", msg, raw)

    def _time(self, pos_msec: float, index: int, last_t: float) -> float:
        """The frame's presentation time (s); index / rate where the container gives none or time goes back."""
        t = pos_msec / 1000.0 if np.isfinite(pos_msec) else -1.0
        if t < 0 or t <= last_t:
            t = index / self.rate
        return t if t > last_t else np.nextafter(last_t, np.inf)
