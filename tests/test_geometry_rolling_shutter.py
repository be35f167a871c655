"""Rolling-shutter rectification on a synthetic rolling-shutter camera with known motion."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from dm_vo.geometry.pnp import PnPConfig, solve_pnp
from dm_vo.geometry.rolling_shutter import (
    is_rolling,
    pinhole,
    refine_pnp,
    rectify_keypoints,
    row_offsets,
    to_frame_time,
    velocity_between,
)
from dm_vo.geometry.transforms import make_pose
from dm_vo.types import CameraVelocity, Intrinsics

K = Intrinsics(520.0, 520.0, 319.5, 239.5, 640, 480, readout_s=0.03)
VEL = CameraVelocity(np.array([0.35, -0.1, 0.2]), np.radians([12.0, -20.0, 5.0]))


def _points(n: int = 400, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x = rng.uniform(-0.55, 0.55, n)
    y = rng.uniform(-0.42, 0.42, n)
    z = rng.uniform(1.0, 3.0, n)
    return np.column_stack((x * z, y * z, z))


def _observe(X_ref: np.ndarray, intr: Intrinsics, vel: CameraVelocity) -> tuple[np.ndarray, np.ndarray]:
    """Pixels and row-camera depths of points (in the camera at the timestamp) seen by a rolling shutter: each
    point is imaged by the camera of the row it lands in (fixed point over the row)."""
    uv = X_ref[:, :2] / X_ref[:, 2:] * [intr.fx, intr.fy] + [intr.cx, intr.cy]
    for _ in range(20):
        s = row_offsets(uv, intr)
        R = Rotation.from_rotvec(np.outer(s, vel.w)).as_matrix()
        X_row = np.einsum("nji,nj->ni", R, X_ref - np.outer(s, vel.v))  # inverse of to_frame_time
        uv = X_row[:, :2] / X_row[:, 2:] * [intr.fx, intr.fy] + [intr.cx, intr.cy]
    return uv, X_row[:, 2]


def test_row_offsets_centre_row_is_the_timestamp():
    s = row_offsets(np.array([[10.0, -0.5], [10.0, 239.5], [10.0, 479.5]]), K)
    np.testing.assert_allclose(s, [-0.015, 0.0, 0.015], atol=1e-12)


def test_is_rolling_needs_readout_and_velocity():
    assert is_rolling(K, VEL)
    assert not is_rolling(K, None)
    assert not is_rolling(pinhole(K), VEL)


def test_velocity_between_recovers_constant_motion():
    dt = 1 / 30
    T_prev = make_pose(Rotation.from_rotvec([0.1, 0.2, -0.3]).as_matrix(), np.array([1.0, 2.0, 0.5]))
    step = make_pose(Rotation.from_rotvec(VEL.w * dt).as_matrix(), VEL.v * dt)  # the current camera in the previous
    vel = velocity_between(T_prev, T_prev @ step, dt)
    np.testing.assert_allclose(vel.w, VEL.w, rtol=1e-9)
    # the translation is expressed in the current camera's frame: R_step^T v
    np.testing.assert_allclose(vel.v, step[:3, :3].T @ VEL.v, rtol=1e-9)
    assert velocity_between(T_prev, T_prev, 0.0) is None


def test_rectified_keypoints_are_the_global_shutter_projection():
    X = _points()
    uv_rs, z_row = _observe(X, K, VEL)
    uv_gs = X[:, :2] / X[:, 2:] * [K.fx, K.fy] + [K.cx, K.cy]
    assert np.median(np.linalg.norm(uv_rs - uv_gs, axis=1)) > 0.8  # the shutter moves points by about a pixel
    rect = rectify_keypoints(uv_rs, z_row, K, VEL)
    np.testing.assert_allclose(rect, uv_gs, atol=1e-6)


def test_keyframe_points_back_to_the_timestamp_camera():
    X = _points(seed=1)
    uv_rs, z_row = _observe(X, K, VEL)
    x = (uv_rs - [K.cx, K.cy]) / [K.fx, K.fy]
    X_row = np.column_stack((x, np.ones(len(x)))) * z_row[:, None]
    np.testing.assert_allclose(to_frame_time(X_row, row_offsets(uv_rs, K), VEL), X, atol=1e-9)


def test_pnp_on_a_moving_rolling_shutter_camera():
    """Global-shutter PnP is millimetres off; re-solving on rectified keypoints recovers the pose."""
    rng = np.random.default_rng(2)
    X_world = _points(500, seed=2)
    R_true = Rotation.from_rotvec([0.02, -0.05, 0.01]).as_matrix()
    t_true = np.array([0.03, -0.01, 0.02])
    X_cam = X_world @ R_true.T + t_true
    uv, _ = _observe(X_cam, K, VEL)
    uv += rng.normal(0, 0.2, uv.shape)
    cfg = PnPConfig()
    gs = solve_pnp(X_world, uv, K, cfg)
    assert gs.ok
    err_gs = np.linalg.norm(gs.t - t_true)
    rs = refine_pnp(gs, X_world, uv, K, VEL, cfg)
    err_rs = np.linalg.norm(rs.t - t_true)
    assert err_gs > 3e-3
    assert err_rs < 3e-4
    angle = np.linalg.norm(Rotation.from_matrix(rs.R @ R_true.T).as_rotvec())
    assert np.degrees(angle) < 0.01
    assert rs.num_inliers >= 0.95 * len(X_world)


def test_a_wrong_velocity_leaves_the_pnp_pose_alone():
    """A velocity far from the truth makes the rectified keypoints disagree: the global-shutter pose is kept."""
    X_world = _points(400, seed=3)
    uv, _ = _observe(X_world, K, VEL)
    gs = solve_pnp(X_world, uv, K, PnPConfig())
    wrong = CameraVelocity(-2.0 * VEL.v, -2.0 * VEL.w)  # backwards and twice as fast
    assert refine_pnp(gs, X_world, uv, K, wrong, PnPConfig(), min_kept=0.0).num_inliers < 0.5 * gs.num_inliers
    assert refine_pnp(gs, X_world, uv, K, wrong, PnPConfig()) is gs
