"""Convert a recorded sequence from one layout into another (``dm-vo convert``).

Any input ``dm-vo run`` reads (MCAP, ROS 1 bag, TUM, ScanNet, 7-Scenes, an image folder) is written in one of the
synthetic generator's formats (``dm_vo.synth.writers``: ScanNet export, TUM, image folder, Foxglove / ROS 2 MCAP).
The main use is training data: a real RGB-D recording with poses becomes ScanNet-layout scenes that
``dm-vo train`` samples with labels from depth and pose (``data.rgbd_roots``), as LoFTR is trained on ScanNet.

None of the output layouts stores lens distortion, so distorted frames are undistorted onto the same pinhole K
(colour bilinear, depth nearest so it stays registered); depth taken at another resolution or with its own
camera (``Frame.meta["depth_intrinsics"]``, e.g. ScanNet's depth K) is resampled (nearest, at pixel centres) onto
the colour camera's pixel grid, because the writers give depth the colour camera.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable, Iterator

import cv2
import numpy as np

from dm_vo.errors import DmVoError
from dm_vo.geometry.depth_grid import depth_on_grid
from dm_vo.types import Frame, Intrinsics


@dataclass
class ConvertReport:
    """What a conversion wrote and dropped."""

    written: int = 0
    without_depth: int = 0  # frames dropped because depth was to be written and the frame had none
    without_pose: int = 0  # frames written without a ground-truth pose
    undistorted: bool = False
    depth_resized: bool = False
    size: tuple[int, int] | None = None  # W, H written


class Undistorter:
    """Remaps frames of one distorted camera onto the pinhole camera with the same K (maps built once)."""

    def __init__(self, camera: Intrinsics):
        self.camera = camera
        self.pinhole = dataclasses.replace(camera, dist=None)
        size = (camera.width, camera.height)
        self._maps = cv2.initUndistortRectifyMap(camera.K, np.asarray(camera.dist, dtype=np.float64), None,
                                                 camera.K, size, cv2.CV_32FC1)

    def image(self, image: np.ndarray) -> np.ndarray:
        return cv2.remap(image, *self._maps, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)

    def depth(self, depth: np.ndarray) -> np.ndarray:
        """Depth registered to the colour image (same size), 0 where the remap leaves the image."""
        return cv2.remap(depth, *self._maps, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def depth_at_colour_size(depth: np.ndarray, camera: Intrinsics, depth_camera: Intrinsics | None = None) -> np.ndarray:
    """Registered depth resampled (nearest, at pixel centres) onto ``camera``'s pixel grid at the colour size
    (``dm_vo.geometry.depth_grid``). ``depth_camera`` is the depth map's own pinhole K (same optical centre and
    orientation as the colour camera, as ScanNet's); without it the depth is taken to be the colour camera scaled
    to the depth size. Unchanged when both grids are the same."""
    return depth_on_grid(depth, camera if depth_camera is None else depth_camera, camera)


def writable_frames(frames: Iterable[Frame], report: ConvertReport, *, depth: bool = True) -> Iterator[Frame]:
    """``frames`` as the writers expect them: pinhole (undistorted), depth at the colour size; frames without
    depth are dropped (and counted) when depth is written, and depth is removed when it is not."""
    undistorters: dict[Intrinsics, Undistorter] = {}
    for f in frames:
        if depth and f.depth is None:
            report.without_depth += 1
            continue
        cam = f.intrinsics
        depth_cam = f.meta.get("depth_intrinsics")
        depth_cam = depth_cam if isinstance(depth_cam, Intrinsics) else None
        image, d = f.image, (depth_at_colour_size(f.depth, cam, depth_cam) if depth else None)
        report.depth_resized |= depth and d is not f.depth
        if cam.dist is not None and any(abs(float(k)) > 0 for k in cam.dist):
            if cam not in undistorters:
                undistorters[cam] = Undistorter(cam)
            u = undistorters[cam]
            image, d, cam = u.image(image), (u.depth(d) if d is not None else None), u.pinhole
            report.undistorted = True
        elif cam.dist is not None:
            cam = dataclasses.replace(cam, dist=None)
        if cam.readout_s:
            cam = dataclasses.replace(cam, readout_s=0.0)  # the layouts cannot carry it; the images are unchanged
        report.without_pose += f.gt_pose is None
        report.size = (cam.width, cam.height)
        yield dataclasses.replace(f, image=image, depth=d, intrinsics=cam)


def convert_sequence(source: Iterable[Frame], out: str | os.PathLike, fmt: str, *, depth: bool = True,
                     jpeg_quality: int = 95, on_frame: Callable[[Frame], None] | None = None) -> ConvertReport:
    """Write ``source``'s frames to ``out`` in ``fmt`` (atomically; the caller has checked that ``out`` may be
    written, ``dm_vo.output_guard.check_output``). Raises DmVoError when no frame is left to write."""
    from dm_vo.synth.writers import write_sequence

    report = ConvertReport()

    def counted(f: Frame) -> None:
        report.written += 1
        if on_frame is not None:
            on_frame(f)

    try:
        write_sequence(writable_frames(source, report, depth=depth), out, fmt, depth=depth,
                       jpeg_quality=jpeg_quality, overwrite=True, on_frame=counted, command="convert")
    except DmVoError as e:
        if report.written == 0 and report.without_depth:
            raise DmVoError(f"{Path(out)}: none of the {report.without_depth} frames has depth; "
                            "convert with --no-depth, or name the depth topic (--depth-topic)") from e
        raise
    return report
