"""Rolling-shutter rendering: each band of rows is rendered from the camera pose at the instant it is read, so the
synthetic frames carry the same per-row motion as a real rolling-shutter sensor (a Kinect v1 reads its 480 rows in
about 30 ms). The frame's timestamp is the middle row's, as ``dm_vo.geometry.rolling_shutter`` assumes."""

from __future__ import annotations

from typing import Callable

import numpy as np
from scipy.spatial.transform import Rotation

from dm_vo.synth.render import Renderer, RenderOutput
from dm_vo.synth.scene import Scene
from dm_vo.types import Intrinsics


def pose_at(poses: np.ndarray, index: float) -> np.ndarray:
    """Camera-to-world pose at a fractional frame ``index`` of ``poses`` [N,4,4]: a quadratic through the nearest
    frame and its two neighbours (translation, and rotation as a rotation vector relative to the nearest frame), so
    the velocity is continuous at every frame like a real camera's; two frames give a linear motion."""
    n = len(poses)
    if n == 1:
        return poses[0].copy()
    c = int(np.clip(np.rint(index), 1, n - 2)) if n >= 3 else 0
    ks = [k for k in (c - 1, c, c + 1) if 0 <= k < n]
    R_c = poses[c, :3, :3]
    rv = np.array([Rotation.from_matrix(R_c.T @ poses[k, :3, :3]).as_rotvec() for k in ks])  # [m,3]
    tr = poses[ks, :3, 3]
    deg = len(ks) - 1
    u = float(index - c)
    basis = np.array([[(k - c) ** p for p in range(deg + 1)] for k in ks], np.float64)  # Vandermonde
    coef_r = np.linalg.solve(basis, rv)
    coef_t = np.linalg.solve(basis, tr)
    powers = np.array([u ** p for p in range(deg + 1)])
    T = np.eye(4)
    T[:3, :3] = R_c @ Rotation.from_rotvec(powers @ coef_r).as_matrix()
    T[:3, 3] = powers @ coef_t
    return T


class RollingShutterRenderer:
    """Renders a frame band by band (``band_rows`` rows each) from ``pose_of(s)``, the camera pose ``s`` seconds
    after the frame's timestamp."""

    def __init__(self, scene: Scene, intrinsics: Intrinsics, band_rows: int = 8):
        self.K = intrinsics
        H = intrinsics.height
        self.bands = [(y0, min(y0 + band_rows, H)) for y0 in range(0, H, band_rows)]
        self.renderers = [Renderer(scene, Intrinsics(intrinsics.fx, intrinsics.fy, intrinsics.cx,
                                                     intrinsics.cy - y0, intrinsics.width, y1 - y0))
                          for y0, y1 in self.bands]

    def render(self, pose_of: Callable[[float], np.ndarray]) -> RenderOutput:
        K = self.K
        parts = []
        for (y0, y1), r in zip(self.bands, self.renderers):
            s = ((0.5 * (y0 + y1 - 1) + 0.5) / K.height - 0.5) * K.readout_s
            parts.append(r.render(pose_of(s)))
        return RenderOutput(np.concatenate([p.image for p in parts]), np.concatenate([p.depth for p in parts]),
                            np.concatenate([p.surface_id for p in parts]), np.concatenate([p.st for p in parts]))
