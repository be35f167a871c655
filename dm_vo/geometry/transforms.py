"""SE(3) and rotation helpers on numpy matrices (4x4 poses are camera-to-world unless a name says otherwise).

The one home of pose inversion, rotation angles and re-orthonormalisation: VO, relocalization and the trajectory
metrics all use these (``invert_pose`` and ``rotation_angle`` also take stacks ``[..., 4, 4]`` / ``[N, 3, 3]``).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def make_pose(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(t, dtype=float).reshape(3)
    return T


def invert_pose(T: np.ndarray) -> np.ndarray:
    """Inverse of an SE(3) matrix [4,4], or of each of a stack [..., 4, 4], by the rotation transpose."""
    if T.ndim == 2:
        R, t = T[:3, :3], T[:3, 3]
        return make_pose(R.T, -R.T @ t)
    out = np.zeros_like(T)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -(Rt @ T[..., :3, 3:4])[..., 0]
    out[..., 3, 3] = 1.0
    return out


def orthonormalize(T: np.ndarray) -> np.ndarray:
    """Nearest proper rotation (SVD) for the 3x3 block of a 4x4 pose: datasets store slightly non-orthonormal
    matrices."""
    T = np.array(T, dtype=np.float64)
    U, _, Vt = np.linalg.svd(T[:3, :3])
    R = U @ Vt
    if np.linalg.det(R) < 0:
        U[:, -1] *= -1
        R = U @ Vt
    T[:3, :3] = R
    T[3] = [0, 0, 0, 1]
    return T


def interpolate_pose(T0: np.ndarray, T1: np.ndarray, alpha: float) -> np.ndarray:
    """The pose a fraction ``alpha`` of the way from T0 to T1: translation linear, rotation along the geodesic
    (slerp), as ground truth sampled at 100 Hz is read at a camera's own timestamps."""
    R0, R1 = T0[:3, :3], T1[:3, :3]
    step = Rotation.from_matrix(R0.T @ R1).as_rotvec()
    R = R0 @ Rotation.from_rotvec(alpha * step).as_matrix()
    return make_pose(R, (1.0 - alpha) * T0[:3, 3] + alpha * T1[:3, 3])


def quat_to_rot(q_xyzw: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w) to a rotation matrix (normalises first)."""
    x, y, z, w = np.asarray(q_xyzw, dtype=float) / np.linalg.norm(q_xyzw)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def rot_to_quat(R: np.ndarray) -> np.ndarray:
    """Rotation matrix to a unit quaternion (x, y, z, w) with w >= 0 (Shepperd's method)."""
    R = np.asarray(R, dtype=float)
    tr = np.trace(R)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        w, x, y, z = 0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        w, x, y, z = (R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        w, x, y, z = (R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        w, x, y, z = (R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s
    q = np.array([x, y, z, w])
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def rotation_angle(R: np.ndarray) -> np.ndarray | float:
    """Rotation angle (rad) of one [3,3] or many [N,3,3] matrices: the norm of the rotation vector, accurate near
    0 and pi (the arccos of the trace is not)."""
    R = np.asarray(R, dtype=np.float64)
    flat = R.reshape(-1, 3, 3)
    ang = np.full(len(flat), np.nan)  # NaN for matrices with non-finite entries
    ok = np.isfinite(flat).all(axis=(1, 2))
    if ok.any():
        ang[ok] = np.linalg.norm(Rotation.from_matrix(flat[ok]).as_rotvec(), axis=-1)
    return float(ang[0]) if R.ndim == 2 else ang


def rotation_angle_deg(R: np.ndarray) -> float:
    """Angle of a rotation matrix [3,3] in degrees."""
    return float(np.degrees(rotation_angle(R)))


def angle_between_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Angle between two vectors in degrees (0 if either is zero)."""
    na, nb = np.linalg.norm(a), np.linalg.norm(b)
    if na == 0 or nb == 0:
        return 0.0
    return float(np.degrees(np.arccos(np.clip(np.dot(a, b) / (na * nb), -1.0, 1.0))))
