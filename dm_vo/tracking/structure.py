"""Sparse structure of a keyframe without dense depth (monocular runs, and frames without usable depth in a
depth run): its matches with the reference keyframe triangulated at the scale of the relative pose."""

from __future__ import annotations

import numpy as np

from dm_vo.geometry.scale import backproject
from dm_vo.geometry.transforms import invert_pose
from dm_vo.geometry.triangulate import triangulate
from dm_vo.geometry.two_view import TwoViewConfig, normalize_points
from dm_vo.tracking.config import FrontendConfig
from dm_vo.tracking.keyframes import Keyframe, structure_depth
from dm_vo.tracking.relative_pose import Relative
from dm_vo.types import Frame


def sparse_structure(ref: Keyframe, frame: Frame, rel: Relative, cfg: FrontendConfig, two_view: TwoViewConfig,
                     focal: float) -> tuple[np.ndarray, np.ndarray]:
    """Points ``(uv [P,2], z [P])`` of ``frame`` for a new keyframe: triangulated against ``ref`` (scale from
    ``rel``), plus ``ref``'s known points carried over where the rays are too parallel to triangulate."""
    m, tv = rel.matches, rel.two_view
    sel = tv.inliers
    k0, k1 = m.kpts0[sel], m.kpts1[sel]
    x0 = normalize_points(k0, ref.frame.intrinsics)
    x1 = normalize_points(k1, frame.intrinsics)
    T_ck = invert_pose(rel.T_kc)
    R, t = T_ck[:3, :3], T_ck[:3, 3]
    thr = 2.0 * two_view.threshold_px / focal
    X, ok = triangulate(R, t, x0, x1, cfg.mono_min_tri_angle_deg, max_reproj=thr)
    z_known = structure_depth(ref, k0, cfg)
    carry = ~ok & (z_known > 0)
    X[carry] = backproject(x0[carry], z_known[carry])
    use = ok | carry
    Xc = X[use] @ R.T + t
    front = Xc[:, 2] > 0
    return k1[use][front].astype(np.float64), Xc[front, 2]
