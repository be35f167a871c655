"""The tracker's motion model (camera velocity for rolling-shutter rectification) and rolling-shutter VO end to end."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from dm_vo.geometry.transforms import make_pose
from dm_vo.tracking.motion import MotionModel
from dm_vo.types import Frame, Intrinsics

K = Intrinsics(200.0, 200.0, 79.5, 59.5, 160, 120, readout_s=0.03)
V = np.array([0.3, 0.0, -0.1])
W = np.radians([0.0, 15.0, 0.0])


def _pose(t: float) -> np.ndarray:
    """Constant body velocity (V, W) from the identity."""
    R = Rotation.from_rotvec(W * t).as_matrix()
    # p(t) = integral of R(s) V ds for a rotation about y at rate |W|
    a = W[1]
    p = np.array([np.sin(a * t) * V[0] + (1 - np.cos(a * t)) * V[2],
                  0.0,
                  -(1 - np.cos(a * t)) * V[0] + np.sin(a * t) * V[2]]) / a
    return make_pose(R, p)


def _frame(i: int, t: float) -> Frame:
    return Frame(i, t, np.zeros((120, 160), np.uint8), K)


def test_prepare_copies_the_frame_and_applies_the_configured_readout():
    f = _frame(0, 0.0)
    g = MotionModel(readout_ms=12.0).prepare(f)
    assert g is not f and f.intrinsics.readout_s == 0.03 and f.velocity is None
    assert g.intrinsics.readout_s == 0.012 and g.velocity is None  # no history yet
    assert MotionModel().prepare(f).intrinsics.readout_s == 0.03  # None keeps the source's camera


def test_velocity_from_remembered_poses_and_gaps():
    m = MotionModel(max_gap_s=0.1)
    dt = 1 / 30
    frames = [m.prepare(_frame(i, i * dt)) for i in range(3)]
    for i, f in enumerate(frames):
        m.remember(f, _pose(i * dt))
    nxt = m.prepare(_frame(3, 3 * dt))
    np.testing.assert_allclose(nxt.velocity.w, W, atol=1e-9)
    np.testing.assert_allclose(nxt.velocity.v, V, atol=3e-3)  # a chord of the arc, in the last camera: first order
    # the first frame got the forward difference, the middle one the central difference
    assert frames[0].velocity is not None
    np.testing.assert_allclose(frames[1].velocity.v, V, atol=1e-4)
    assert m.prepare(_frame(4, 3 * dt + 0.5)).velocity is None  # after a gap the camera may have moved anywhere


def test_rolling_shutter_correction_lowers_the_ate_of_a_rolling_shutter_sequence():
    """End to end: a synthetic RGB-D sequence rendered row by row with a 30 ms readout; the same frames tracked
    with the correction off (``rolling_shutter_ms: 0``) and on (the camera's readout)."""
    from dm_vo.eval.trajectory_metrics import evaluate_ape
    from dm_vo.matchers import create_matcher
    from dm_vo.synth.generate import generate_sequence
    from dm_vo.tracking.config import FrontendConfig
    from dm_vo.tracking.frontend import Frontend, drive
    from dm_vo.trajectory_io import Trajectory

    frames = generate_sequence(30, size=(192, 144), seed=3, speed=1.0, textures="procedural", readout_s=0.03)
    assert frames[0].intrinsics.readout_s == 0.03
    ate = {}
    for ms in (0.0, None):
        fe = Frontend(create_matcher("sift", contrast_threshold=0.01), FrontendConfig(rolling_shutter_ms=ms))
        tr = drive(fe, frames)
        assert len(tr.poses) == len(frames)
        ref = Trajectory(tr.timestamps, np.stack(tr.gt_poses))
        ate[ms] = evaluate_ape(ref, Trajectory(tr.timestamps, tr.poses), align_mode="se3", sync=False).stats["rmse"]
    assert all(f.velocity is None for f in frames)  # the caller's frames are not written to
    assert ate[None] < 0.6 * ate[0.0], ate
