"""Spread each keyframe's correction over the frames tracked before it.

A tracking frame is stored relative to the keyframe it was tracked against, so it moves rigidly with that keyframe.
The next keyframe, though, was placed by the same tracking and then corrected (local BA, the pose graph): the frames
between the two carry the tracking's drift that the correction removed at their end. Each of them takes the fraction
of the correction its time gives it (0 at the first keyframe, 1 at the next), so the trajectory has no step at the
keyframe."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from dm_vo.frame_records import to_pose
from dm_vo.geometry.transforms import invert_pose


def fractional(C: np.ndarray, s: np.ndarray) -> np.ndarray:
    """[N,4,4] poses: fraction ``s`` [N] of the rigid correction ``C`` (rotation angle and translation scaled)."""
    s = np.asarray(s, np.float64)
    out = np.tile(np.eye(4), (len(s), 1, 1))
    out[:, :3, :3] = Rotation.from_rotvec(s[:, None] * Rotation.from_matrix(C[:3, :3]).as_rotvec()).as_matrix()
    out[:, :3, 3] = s[:, None] * C[:3, 3]
    return out


def spread_corrections(recs: np.ndarray, kf_poses: dict[int, np.ndarray], kf_times: dict[int, float],
                       links: dict[int, tuple[int, np.ndarray]]) -> np.ndarray:
    """``recs`` (``FrameRecords`` rows) with each frame's ``T_kc`` corrected. ``links``: new keyframe id -> (the
    keyframe it was tracked against, its pose in that keyframe as tracked); ``kf_poses`` the final poses."""
    out = recs.copy()
    T = to_pose(out["T_kc"])
    for new_id, (ref_id, tracked) in links.items():
        if new_id not in kf_poses or ref_id not in kf_poses:
            continue
        t0, t1 = kf_times[ref_id], kf_times[new_id]
        sel = np.flatnonzero((out["kf_id"] == ref_id) & (out["timestamp"] > t0) & (out["timestamp"] < t1))
        if not len(sel):
            continue
        C = invert_pose(kf_poses[ref_id]) @ kf_poses[new_id] @ invert_pose(tracked)
        T[sel] = fractional(C, (out["timestamp"][sel] - t0) / (t1 - t0)) @ T[sel]
    out["T_kc"] = T[:, :3, :]
    return out
