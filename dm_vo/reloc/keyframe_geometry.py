"""Lifting a keyframe's matched pixels to 3-D, for 2D-3D verification (relocalization and loop closure).

Detector-free matchers give different keypoints for every image pair, so there are no persistent 2D-3D tracks:
each pair's matched keyframe pixels are lifted on the spot, from the keyframe's depth image (RGB-D) or from its
sparse triangulated points near the pixel (monocular).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from scipy.spatial import cKDTree

from dm_vo.geometry.scale import backproject
from dm_vo.geometry.two_view import normalize_points
from dm_vo.types import Intrinsics


class LiftSettings(Protocol):
    """What lifting reads from a config (``LiftConfig``; ``LocalizerConfig`` has the same fields)."""

    point_radius_px: float
    depth_min: float
    depth_max: float
    depth_edge_rel: float
    normal_radius_px: float


@dataclass
class LiftConfig:
    point_radius_px: float = 4.0  # monocular: a matched pixel takes the depth of stored points this close
    depth_min: float = 0.05
    depth_max: float = 100.0
    depth_edge_rel: float = 0.05  # reject depth samples whose 3x3 neighbourhood spreads more than this (edges)
    normal_radius_px: float = 6.0  # surface normals from neighbours this far apart (at 640 px width)


@dataclass
class KeyframeGeometry:
    """What is needed to lift a keyframe's pixels to 3-D: its pose, camera, and dense depth or sparse points."""

    id: int
    pose: np.ndarray  # 4x4 camera-to-world
    intrinsics: Intrinsics
    depth: np.ndarray | None = None  # float32 metres, registered to the image (any resolution)
    point_uv: np.ndarray | None = None  # [P,2] sparse points (monocular maps)
    point_depth: np.ndarray | None = None  # [P]
    _tree: cKDTree | None = field(default=None, repr=False)

    @property
    def has_3d(self) -> bool:
        return self.depth is not None or (self.point_uv is not None and len(self.point_uv) > 0)

    def lift(self, uv: np.ndarray, cfg: LiftSettings) -> tuple[np.ndarray, np.ndarray]:
        """3-D points in the keyframe CAMERA frame for pixels ``uv`` [N,2], and a validity mask [N]."""
        uv = np.asarray(uv, np.float64).reshape(-1, 2)
        if self.depth is not None:
            z, valid = _sample_depth(self.depth, uv, self.intrinsics, cfg)
        elif self.point_uv is not None and len(self.point_uv):
            z, valid = self._sparse_depth(uv, cfg)
        else:
            return np.zeros((len(uv), 3)), np.zeros(len(uv), bool)
        return backproject(normalize_points(uv, self.intrinsics), z), valid

    def lift_world(self, uv: np.ndarray, cfg: LiftSettings) -> tuple[np.ndarray, np.ndarray]:
        """The valid ones of ``lift``, in the WORLD frame (by ``pose``) [M,3], and the validity mask [N]."""
        Xc, valid = self.lift(uv, cfg)
        return Xc[valid] @ self.pose[:3, :3].T + self.pose[:3, 3], valid

    def _sparse_depth(self, uv: np.ndarray, cfg: LiftSettings) -> tuple[np.ndarray, np.ndarray]:
        if self._tree is None:
            self._tree = cKDTree(np.asarray(self.point_uv, np.float64))
        k = min(3, len(self.point_uv))
        dist, idx = self._tree.query(uv, k=k, distance_upper_bound=cfg.point_radius_px)
        dist, idx = dist.reshape(len(uv), k), idx.reshape(len(uv), k)
        found = np.isfinite(dist)
        safe_idx = np.where(found, idx, 0)
        d = np.where(found, np.asarray(self.point_depth, np.float64)[safe_idx], np.nan)
        any_found = found.any(axis=1)
        d_fill = np.where(found, d, np.where(any_found[:, None], d[np.arange(len(d)), found.argmax(1)][:, None], 1.0))
        z = np.median(d_fill, axis=1)  # neighbours missing take the nearest one's depth: median of what was found
        spread = d_fill.max(axis=1) - d_fill.min(axis=1)
        valid = any_found & (spread <= cfg.depth_edge_rel * 2 * z) & (z > 0)
        z = np.where(any_found, z, 0.0)
        return z, valid

    def normals(self, uv: np.ndarray, cfg: LiftSettings) -> np.ndarray:
        """Unit surface normals [N,3] (keyframe camera frame, facing the keyframe) at pixels ``uv``; NaN where the
        local surface is unknown. Dense depth: cross product of lifted neighbours ``normal_radius_px`` away (at 640
        px width); sparse points: the least-spread direction of the stored points around the pixel."""
        uv = np.asarray(uv, np.float64).reshape(-1, 2)
        out = np.full((len(uv), 3), np.nan)
        if self.depth is not None:
            r = max(1.0, cfg.normal_radius_px * self.intrinsics.width / 640.0)
            lifted = [self.lift(uv + np.array(o), cfg) for o in ((r, 0), (-r, 0), (0, r), (0, -r))]
            ok = np.logical_and.reduce([v for _, v in lifted])
            n = np.cross(lifted[0][0] - lifted[1][0], lifted[2][0] - lifted[3][0])
            out[ok] = n[ok]
        elif self.point_uv is not None and len(self.point_uv) >= 4:
            if self._tree is None:
                self._tree = cKDTree(np.asarray(self.point_uv, np.float64))
            P = backproject(normalize_points(self.point_uv, self.intrinsics), np.asarray(self.point_depth))
            k = min(8, len(self.point_uv))
            radius = 4 * cfg.normal_radius_px * self.intrinsics.width / 640.0
            dist, idx = self._tree.query(uv, k=k, distance_upper_bound=radius)
            for i in range(len(uv)):
                sel = idx[i][np.isfinite(dist[i])]
                if len(sel) < 4:
                    continue
                Q = P[sel] - P[sel].mean(0)
                _, sv, vt = np.linalg.svd(Q, full_matrices=False)
                if sv[1] > 0 and sv[2] < 0.3 * sv[1]:  # the neighbours span a plane, not a line or a blob
                    out[i] = vt[2]
        norm = np.linalg.norm(out, axis=1, keepdims=True)
        with np.errstate(invalid="ignore", divide="ignore"):
            out = out / norm
        X = self.lift(uv, cfg)[0]
        flip = np.einsum("ij,ij->i", np.nan_to_num(out), X) > 0  # the keyframe (at its origin) sees the front side
        out[flip] *= -1
        return out


def _sample_depth(depth: np.ndarray, uv: np.ndarray, K: Intrinsics, cfg: LiftSettings) -> tuple[np.ndarray, np.ndarray]:
    """Nearest depth at image pixels ``uv``; invalid at holes, out of range, or at depth discontinuities."""
    h, w = depth.shape[:2]
    sx, sy = w / K.width, h / K.height
    du = np.rint((uv[:, 0] + 0.5) * sx - 0.5).astype(int)
    dv = np.rint((uv[:, 1] + 0.5) * sy - 0.5).astype(int)
    inside = (du >= 1) & (du < w - 1) & (dv >= 1) & (dv < h - 1)
    du, dv = np.clip(du, 1, w - 2), np.clip(dv, 1, h - 2)
    patch = np.stack([depth[dv + j, du + i] for j in (-1, 0, 1) for i in (-1, 0, 1)], 1).astype(np.float64)
    z = patch[:, 4]
    valid = inside & (z >= cfg.depth_min) & (z <= cfg.depth_max)
    # Only measured neighbours count (sensor holes are common beside edges); a spread means an occlusion edge.
    nb = np.where(patch > 0, patch, z[:, None])
    valid &= (nb.max(1) - nb.min(1)) <= cfg.depth_edge_rel * np.maximum(z, 1e-9)
    valid &= (patch > 0).sum(1) >= 5
    return z, valid
