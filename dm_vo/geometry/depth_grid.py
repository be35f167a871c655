"""Depth maps moved onto another camera's pixel grid (same optical centre and orientation: a registered depth map
with its own intrinsics or resolution, as ScanNet's depth beside its colour)."""

from __future__ import annotations

import cv2
import numpy as np

from dm_vo.types import Intrinsics


def depth_on_grid(depth: np.ndarray, K_depth: Intrinsics, K_target: Intrinsics, atol: float = 1e-6) -> np.ndarray:
    """``depth`` (taken with ``K_depth``, scaled to the map's size if it is for another) sampled, nearest neighbour,
    at every pixel centre of ``K_target``'s grid (``K_target.width`` x ``height``); 0 outside the depth map.

    Each target pixel centre is carried to the depth map through the two K (pixel-centre convention, as
    ``Intrinsics.scaled``), so an upsampled depth stays registered to the sub-pixel. ``depth`` itself when the two
    grids coincide (K within ``atol``)."""
    h, w = depth.shape[:2]
    Kd = K_depth if (K_depth.width, K_depth.height) == (w, h) else K_depth.scaled(w, h)
    Kt = K_target
    if (w, h) == (Kt.width, Kt.height) and np.allclose([Kd.fx, Kd.fy, Kd.cx, Kd.cy], [Kt.fx, Kt.fy, Kt.cx, Kt.cy],
                                                       atol=atol):
        return depth
    u = np.rint((np.arange(Kt.width, dtype=np.float64) - Kt.cx) / Kt.fx * Kd.fx + Kd.cx).astype(np.float32)
    v = np.rint((np.arange(Kt.height, dtype=np.float64) - Kt.cy) / Kt.fy * Kd.fy + Kd.cy).astype(np.float32)
    map_x = np.ascontiguousarray(np.broadcast_to(u, (Kt.height, Kt.width)))
    map_y = np.ascontiguousarray(np.broadcast_to(v[:, None], (Kt.height, Kt.width)))
    return cv2.remap(depth, map_x, map_y, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
