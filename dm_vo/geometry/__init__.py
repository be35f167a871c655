"""Two-view and multi-view geometry for VO: pure maths on numpy arrays, no I/O.

``two_view``: confidence-weighted essential matrix, pose recovery and degeneracy detection.
``triangulate``: rays to 3-D points with cheirality and angle checks (relative or two posed cameras). ``scale``:
metric scale from depth and monocular scale propagation. ``pnp``: PnP RANSAC + LM refinement (VO and
relocalization). ``transforms``: SE(3) inverse, rotation angles, quaternions.
"""

from dm_vo.geometry.pnp import PnPConfig, PnPResult, solve_pnp
from dm_vo.geometry.scale import SparseDepth, backproject, depth_at, scale_from_known_depth
from dm_vo.geometry.triangulate import triangulate, triangulate_pair
from dm_vo.geometry.two_view import TwoViewConfig, TwoViewResult, estimate_relative_pose, normalize_points

__all__ = [
    "TwoViewConfig",
    "TwoViewResult",
    "estimate_relative_pose",
    "normalize_points",
    "triangulate",
    "triangulate_pair",
    "depth_at",
    "SparseDepth",
    "backproject",
    "scale_from_known_depth",
    "PnPConfig",
    "PnPResult",
    "solve_pnp",
]
