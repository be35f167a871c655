"""Metric or map scale for two-view translations: depth lookup at keypoints and robust depth ratios.

With a depth camera the keyframe depth gives metric 3-D points (used for PnP or a median depth ratio);
monocular runs store sparse triangulated depth per keyframe and propagate the map scale by the same ratio
against the previous keyframe pair.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


_DV, _DU = (a.reshape(1, 9) for a in np.meshgrid((-1, 0, 1), (-1, 0, 1), indexing="ij"))


def depth_at(depth: np.ndarray, kpts: np.ndarray, image_size: tuple[int, int], max_rel_jump: float = 0.05) -> np.ndarray:
    """Depth (metres) at pixel keypoints of an image of ``image_size`` = (width, height); 0 where unknown.

    The depth map may have another resolution (pixel-centre convention). Points on depth discontinuities
    (3x3 neighbourhood spread above ``max_rel_jump`` of the depth) are rejected, since their depth is ambiguous.
    """
    kpts = np.asarray(kpts, np.float64).reshape(-1, 2)
    h, w = depth.shape[:2]
    sx, sy = w / image_size[0], h / image_size[1]
    u = np.rint((kpts[:, 0] + 0.5) * sx - 0.5).astype(int)
    v = np.rint((kpts[:, 1] + 0.5) * sy - 0.5).astype(int)
    inside = (u >= 1) & (v >= 1) & (u < w - 1) & (v < h - 1)
    z = np.zeros(len(kpts), np.float64)
    if not inside.any():
        return z
    ui, vi = u[inside], v[inside]
    patch = depth[vi[:, None] + _DV, ui[:, None] + _DU].astype(np.float64)  # [N,9] 3x3 neighbourhoods
    centre = patch[:, 4]
    ok = np.all(patch > 0, axis=1) & np.all(np.isfinite(patch), axis=1)
    spread = patch.max(axis=1) - patch.min(axis=1)
    ok &= spread <= max_rel_jump * np.maximum(centre, 1e-9)
    zi = np.where(ok, centre, 0.0)
    z[inside] = zi
    return z


class SparseDepth:
    """Sparse keyframe depth (u, v, z) with nearest-neighbour lookup: matcher-agnostic association.

    A detector-free matcher does not return the same keypoints twice, so a keypoint takes the depth of the
    stored point within ``radius_px`` (0 when none).
    """

    def __init__(self, uv: np.ndarray, z: np.ndarray):
        self.uv = np.asarray(uv, np.float64).reshape(-1, 2)
        self.z = np.asarray(z, np.float64).reshape(-1)
        self._tree = cKDTree(self.uv) if len(self.uv) else None

    def __len__(self) -> int:
        return len(self.z)

    def lookup(self, kpts: np.ndarray, radius_px: float = 1.5) -> np.ndarray:
        kpts = np.asarray(kpts, np.float64).reshape(-1, 2)
        out = np.zeros(len(kpts))
        if self._tree is None or len(kpts) == 0:
            return out
        d, idx = self._tree.query(kpts, k=1, distance_upper_bound=radius_px)
        hit = np.isfinite(d)
        out[hit] = self.z[idx[hit]]
        return out


def scale_from_known_depth(z_known: np.ndarray, z_unit: np.ndarray, min_points: int = 8) -> tuple[float, int, float]:
    """Robust scale s with z_known ~ s * z_unit: median of ratios after a MAD outlier cut.

    Returns (scale, points used, relative spread); scale is NaN with fewer than ``min_points`` valid pairs.
    """
    z_known = np.asarray(z_known, np.float64)
    z_unit = np.asarray(z_unit, np.float64)
    ok = (z_known > 0) & (z_unit > 0) & np.isfinite(z_known) & np.isfinite(z_unit)
    if ok.sum() < min_points:
        return float("nan"), int(ok.sum()), float("inf")
    r = z_known[ok] / z_unit[ok]
    med = np.median(r)
    mad = np.median(np.abs(r - med)) + 1e-12
    keep = np.abs(r - med) < 3.0 * 1.4826 * mad
    if keep.sum() < min_points:
        return float("nan"), int(keep.sum()), float("inf")
    s = float(np.median(r[keep]))
    spread = float(1.4826 * np.median(np.abs(r[keep] - s)) / s)
    return s, int(keep.sum()), spread


def backproject(x_norm: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Normalised image points and their depth along z to 3-D camera points [N,3]."""
    x_norm = np.asarray(x_norm, np.float64).reshape(-1, 2)
    z = np.asarray(z, np.float64).reshape(-1, 1)
    return np.column_stack((x_norm, np.ones(len(x_norm)))) * z
