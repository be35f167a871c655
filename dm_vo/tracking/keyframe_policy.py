"""The keyframe policy: when a tracked frame has moved far enough from its keyframe (or lost enough overlap with
it) to become a keyframe itself."""

from __future__ import annotations

import numpy as np

from dm_vo.geometry.transforms import rotation_angle_deg
from dm_vo.tracking.config import FrontendConfig
from dm_vo.tracking.keyframes import Keyframe
from dm_vo.tracking.relative_pose import Relative
from dm_vo.types import Frame


def overlap(rel: Relative) -> int:
    """Overlap is judged on the matches' geometric inliers (not only those with known 3-D), so a monocular
    keyframe with sparse structure does not trigger a cascade of keyframes."""
    return max(rel.two_view.num_inliers, rel.num_inliers)


def left_keyframe(kf: Keyframe, rel: Relative, c: FrontendConfig) -> bool:
    """The frame has moved far enough from ``kf`` (or lost enough overlap)."""
    rot = rotation_angle_deg(rel.T_kc[:3, :3])
    trans = float(np.linalg.norm(rel.T_kc[:3, 3]))
    n = overlap(rel)
    return (
        n < c.kf_min_inliers
        or n < c.kf_inlier_ratio * max(kf.first_inliers, 1)
        or rel.two_view.parallax_deg > c.kf_parallax_deg
        or rot > c.kf_rotation_deg
        or trans > c.kf_translation_ratio * kf.median_depth
    )


def needs_keyframe(kf: Keyframe, current: Keyframe | None, rel: Relative, frame: Frame, mono: bool | None,
                   c: FrontendConfig) -> bool:
    """Whether ``frame``, tracked against ``kf`` by ``rel``, becomes a keyframe."""
    if kf is not current:
        return True  # tracked only by an older keyframe: the current one has lost overlap
    if not mono and frame.depth is None:
        # A depth run prefers keyframes with depth: a frame without usable depth becomes one (with triangulated,
        # metric points: the monocular fallback) only when the keyframe's overlap is about to be lost.
        n = overlap(rel)
        return n < c.kf_min_inliers or n < c.kf_inlier_ratio * max(kf.first_inliers, 1)
    return left_keyframe(kf, rel, c)
