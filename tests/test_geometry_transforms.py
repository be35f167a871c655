"""SE(3) helpers: inversion of one pose and of stacks, rotation angles (accurate near 0 and pi, NaN-safe),
re-orthonormalisation, quaternion round trip."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from dm_vo.geometry.transforms import (interpolate_pose, invert_pose, make_pose, orthonormalize, quat_to_rot,
                                       rot_to_quat, rotation_angle, rotation_angle_deg)


def _poses(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    R = Rotation.from_rotvec(rng.normal(0, 1, (n, 3))).as_matrix()
    return np.stack([make_pose(R[i], rng.normal(0, 2, 3)) for i in range(n)])


def test_invert_pose_single_and_stacked():
    T = _poses(5)
    inv = invert_pose(T)
    assert inv.shape == (5, 4, 4)
    for i in range(5):
        np.testing.assert_allclose(inv[i], invert_pose(T[i]), atol=1e-15)
        np.testing.assert_allclose(T[i] @ inv[i], np.eye(4), atol=1e-12)
    assert invert_pose(T[None]).shape == (1, 5, 4, 4)
    assert invert_pose(np.zeros((0, 4, 4))).shape == (0, 4, 4)


def test_rotation_angle_is_accurate_batched_and_nan_safe():
    angles = np.array([1e-9, 1e-4, 0.5, np.pi - 1e-6])
    R = Rotation.from_rotvec(np.outer(angles, [0.0, 0.6, 0.8])).as_matrix()
    np.testing.assert_allclose(rotation_angle(R), angles, rtol=1e-6)
    assert isinstance(rotation_angle(R[2]), float) and rotation_angle_deg(R[2]) == np.degrees(0.5)
    bad = R.copy()
    bad[1, 0, 0] = np.nan
    got = rotation_angle(bad)
    assert np.isnan(got[1]) and np.allclose(got[[0, 2, 3]], angles[[0, 2, 3]], rtol=1e-6)


def test_orthonormalize_and_quaternions():
    T = _poses(1)[0]
    T_noisy = T.copy()
    T_noisy[:3, :3] += 1e-4 * np.random.default_rng(1).normal(size=(3, 3))
    T_noisy[3] = [1e-9, 0, 0, 1]
    O = orthonormalize(T_noisy)
    np.testing.assert_allclose(O[:3, :3] @ O[:3, :3].T, np.eye(3), atol=1e-12)
    assert np.linalg.det(O[:3, :3]) > 0 and np.abs(O[:3, :3] - T[:3, :3]).max() < 1e-3
    np.testing.assert_array_equal(O[3], [0, 0, 0, 1])
    np.testing.assert_array_equal(O[:3, 3], T[:3, 3])
    q = rot_to_quat(T[:3, :3])
    assert q[3] >= 0 and np.allclose(quat_to_rot(q), T[:3, :3], atol=1e-12)


def test_interpolate_pose_follows_the_geodesic():
    T0, T1 = _poses(2, seed=4)
    np.testing.assert_allclose(interpolate_pose(T0, T1, 0.0), T0, atol=1e-12)
    np.testing.assert_allclose(interpolate_pose(T0, T1, 1.0), T1, atol=1e-12)
    mid = interpolate_pose(T0, T1, 0.25)
    full = rotation_angle(T0[:3, :3].T @ T1[:3, :3])
    assert np.isclose(rotation_angle(T0[:3, :3].T @ mid[:3, :3]), 0.25 * full)
    assert np.isclose(rotation_angle(mid[:3, :3].T @ T1[:3, :3]), 0.75 * full)  # on the arc, not off it
    np.testing.assert_allclose(mid[:3, 3], 0.75 * T0[:3, 3] + 0.25 * T1[:3, 3])
