"""Rolling-shutter rendering: bands rendered at their row times, smooth pose interpolation."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from dm_vo.synth.generate import make_sequence
from dm_vo.synth.rolling_shutter import pose_at


def _poses(n: int) -> np.ndarray:
    P = np.stack([np.eye(4)] * n)
    for k in range(n):
        P[k, :3, :3] = Rotation.from_rotvec([0.0, 0.1 * k, 0.02 * k]).as_matrix()
        P[k, :3, 3] = [0.01 * k * k, 0.1 * k, -0.05 * k]
    return P


def test_pose_at_hits_the_frames_and_follows_a_quadratic_between_them():
    P = _poses(5)
    for k in range(5):
        np.testing.assert_allclose(pose_at(P, float(k)), P[k], atol=1e-12)
    T = pose_at(P, 2.3)
    np.testing.assert_allclose(T[:3, 3], [0.01 * 2.3 ** 2, 0.23, -0.115], atol=1e-12)
    # the velocity is continuous at a frame: the same slope just before and just after it
    e = 1e-4
    before = (pose_at(P, 2.0)[:3, 3] - pose_at(P, 2.0 - e)[:3, 3]) / e
    after = (pose_at(P, 2.0 + e)[:3, 3] - pose_at(P, 2.0)[:3, 3]) / e
    np.testing.assert_allclose(before, after, atol=1e-3)
    np.testing.assert_allclose(pose_at(P[:2], 0.5)[:3, 3], 0.5 * (P[0, :3, 3] + P[1, :3, 3]), atol=1e-12)


def test_rolling_shutter_frames_match_the_global_shutter_render_at_zero_motion_spread():
    """A readout too short to move the camera renders the global-shutter image; a 30 ms one moves the rows."""
    opts = dict(size=(96, 72), seed=2, textures="procedural", clean=True)
    gs = make_sequence(3, **opts).frame(1)
    tiny = make_sequence(3, readout_s=1e-9, **opts).frame(1)
    rs = make_sequence(3, readout_s=0.03, **opts).frame(1)
    assert tiny.intrinsics.readout_s == 1e-9 and gs.intrinsics.readout_s == 0.0
    np.testing.assert_allclose(tiny.depth, gs.depth, atol=1e-5)
    assert np.abs(tiny.image.astype(int) - gs.image).max() <= 1
    assert np.abs(rs.depth - gs.depth).mean() > 1e-3  # rows seen from other poses
    np.testing.assert_array_equal(rs.gt_pose, gs.gt_pose)  # the timestamp's pose (the middle row's)
