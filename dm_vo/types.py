"""Data types shared by every layer of dm-vo."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics for an image of ``width`` x ``height`` pixels, with optional OpenCV distortion.

    Pixel centres are at integer coordinates (OpenCV convention).
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    dist: tuple[float, ...] | None = None  # OpenCV (k1, k2, p1, p2[, k3, ...]); None means undistorted
    readout_s: float = 0.0  # rolling shutter: seconds from reading the first row to the last (0: global shutter)

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def problem(self) -> str | None:
        """Why these intrinsics cannot describe a pinhole camera for the image (None: they can): a non-positive or
        non-finite focal length, a principal point outside the image, an implausible field of view or aspect."""
        vals = [self.fx, self.fy, self.cx, self.cy]
        if not all(math.isfinite(v) for v in vals) or self.fx <= 0 or self.fy <= 0:
            return f"focal lengths must be positive and finite (fx={self.fx:g}, fy={self.fy:g})"
        if not (-0.5 <= self.cx <= self.width and -0.5 <= self.cy <= self.height):
            return (f"principal point ({self.cx:g}, {self.cy:g}) lies outside the {self.width}x{self.height} image; "
                    "are these intrinsics for another resolution?")
        fov = math.degrees(2 * math.atan(self.width / (2 * self.fx)))
        if not (5.0 <= fov <= 175.0) or not (0.2 <= self.fx / self.fy <= 5.0):
            return (f"fx={self.fx:g}, fy={self.fy:g} give an implausible {fov:.1f} deg field of view for a "
                    f"{self.width} px wide image; check the units (pixels) and the image size")
        return None

    def scaled(self, width: int, height: int) -> "Intrinsics":
        """Intrinsics of the same camera resized to ``width`` x ``height`` (pixel-centre convention)."""
        sx, sy = width / self.width, height / self.height
        return Intrinsics(
            self.fx * sx, self.fy * sy, (self.cx + 0.5) * sx - 0.5, (self.cy + 0.5) * sy - 0.5, width, height, self.dist,
            self.readout_s,
        )


@dataclass(frozen=True)
class CameraVelocity:
    """Body velocity of a camera in its own frame: ``v`` [3] map units/s, ``w`` [3] rad/s (rolling shutter)."""

    v: np.ndarray
    w: np.ndarray


@dataclass
class Frame:
    """One camera frame from any source.

    image: uint8, [H,W] grayscale or [H,W,3] BGR. depth: float32 metres [H',W'] (0 = invalid), registered to
    the colour camera (it may have another resolution; scale pixel coordinates accordingly).
    gt_pose: 4x4 camera-to-world ground truth when the source has it.
    """

    index: int
    timestamp: float  # seconds
    image: np.ndarray
    intrinsics: Intrinsics
    depth: np.ndarray | None = None
    gt_pose: np.ndarray | None = None
    name: str = ""  # file name or message id, for error messages and logs
    meta: dict = field(default_factory=dict)
    velocity: CameraVelocity | None = None  # set by the tracker: the camera's motion at capture (rolling shutter)


@dataclass
class LoopConstraint:
    """A verified relative pose between two keyframes, proposed by loop closure / relocalization.

    T_ij maps keyframe j's camera frame into keyframe i's (pose_j = pose_i @ T_ij, camera-to-world).
    sigma_rot (rad) and sigma_trans (map units) set the factor's noise before the robust kernel.
    """

    kf_i: int
    kf_j: int
    T_ij: np.ndarray
    sigma_rot: float = 0.02
    sigma_trans: float = 0.05
    inliers: int = 0
