"""Trajectory files: TUM (``t tx ty tz qx qy qz qw``), read and written atomically.

Poses are 4x4 camera-to-world matrices. KITTI and EuRoC readers live beside TUM here too.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dm_vo.atomic import write_text_atomic
from dm_vo.errors import DmVoError
from dm_vo.geometry.transforms import make_pose, quat_to_rot, rot_to_quat
from dm_vo.text_files import read_text_lines


@dataclass
class Trajectory:
    timestamps: np.ndarray  # [N] seconds
    poses: np.ndarray  # [N,4,4] camera-to-world

    def __len__(self) -> int:
        return int(self.timestamps.shape[0])

    @property
    def positions(self) -> np.ndarray:
        return self.poses[:, :3, 3]


def format_tum_line(t: float, T: np.ndarray) -> str:
    q = rot_to_quat(T[:3, :3])
    p = T[:3, 3]
    return f"{t:.6f} {p[0]:.9f} {p[1]:.9f} {p[2]:.9f} {q[0]:.9f} {q[1]:.9f} {q[2]:.9f} {q[3]:.9f}"


def write_tum(path: str | os.PathLike, traj: Trajectory) -> None:
    lines = [format_tum_line(float(t), T) for t, T in zip(traj.timestamps, traj.poses)]
    write_text_atomic(path, "\n".join(lines) + ("\n" if lines else ""))


def _finite(values: list[float], where: str) -> list[float]:
    if not np.all(np.isfinite(values)):
        raise DmVoError(f"{where}: non-finite value (nan or inf); fix or remove the line")
    return values


def _rotation_from_quat(q_xyzw: list[float], where: str) -> np.ndarray:
    """Rotation of a quaternion of any non-zero length; DmVoError for a zero one (no rotation at all)."""
    q = np.asarray(q_xyzw, dtype=float)
    scale = np.max(np.abs(q))
    if not scale > 0 or not np.linalg.norm(q / scale) > 1e-12:
        raise DmVoError(f"{where}: the quaternion is zero, not a rotation; fix or remove the line")
    return quat_to_rot(q / scale)


def read_tum(path: str | os.PathLike) -> Trajectory:
    path = Path(path)
    if not path.is_file():
        raise DmVoError(f"{path}: no such trajectory file; check the path")
    ts, poses = [], []
    for lineno, line in enumerate(read_text_lines(path, "TUM file"), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.replace(",", " ").split()
        if len(parts) != 8:
            raise DmVoError(f"{path}:{lineno}: expected 8 columns 't tx ty tz qx qy qz qw', got {len(parts)}; is this a TUM file?")
        try:
            v = _finite([float(x) for x in parts], f"{path}:{lineno}")
        except ValueError:
            raise DmVoError(f"{path}:{lineno}: non-numeric value; is this a TUM file?") from None
        ts.append(v[0])
        poses.append(make_pose(_rotation_from_quat(v[4:8], f"{path}:{lineno}"), np.array(v[1:4])))
    if not ts:
        raise DmVoError(f"{path}: no poses found; the file is empty")
    return Trajectory(np.array(ts), np.stack(poses))


# --- KITTI / EuRoC readers and format detection (evaluation) -------------------------------------------------

TRAJECTORY_FORMATS = ("tum", "kitti", "euroc")


def _numeric_rows(path: Path, delim: str | None, what: str) -> list[tuple[int, list[float]]]:
    rows = []
    for lineno, line in enumerate(read_text_lines(path, f"{what} file"), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = [p for p in (line.split(delim) if delim else line.split())]
        parts = [p.strip() for p in parts if p.strip()]
        try:
            rows.append((lineno, _finite([float(x) for x in parts], f"{path}:{lineno}")))
        except ValueError:
            raise DmVoError(f"{path}:{lineno}: non-numeric value; is this a {what} file?") from None
    return rows


def _nearest_rotation(M: np.ndarray, where: str, tol: float = 1e-3) -> np.ndarray:
    """The rotation closest to ``M`` (removes the rounding of a written file); DmVoError when ``M`` is not a
    rotation within ``tol`` (a scaled, skewed or mirrored matrix)."""
    err = float(np.max(np.abs(M @ M.T - np.eye(3))))
    if not (err <= tol and np.linalg.det(M) > 0):
        raise DmVoError(f"{where}: the 3x3 part is not a rotation matrix (max |R R^T - I| = {err:.3g}); "
                        "is this a KITTI poses file?")
    U, _, Vt = np.linalg.svd(M)
    return U @ Vt


def read_kitti(path: str | os.PathLike, timestamps: np.ndarray | None = None) -> Trajectory:
    """KITTI odometry poses: 12 values a line (row-major 3x4 [R|t]), no timestamps.

    Timestamps are the line index (0, 1, 2, ...) unless ``timestamps`` (e.g. KITTI ``times.txt``) is given.
    """
    path = Path(path)
    if not path.is_file():
        raise DmVoError(f"{path}: no such trajectory file; check the path")
    poses = []
    for lineno, v in _numeric_rows(path, None, "KITTI"):
        if len(v) != 12:
            raise DmVoError(f"{path}:{lineno}: expected 12 values (3x4 pose, row-major), got {len(v)}; is this a KITTI file?")
        T = np.eye(4)
        T[:3, :4] = np.array(v).reshape(3, 4)
        T[:3, :3] = _nearest_rotation(T[:3, :3], f"{path}:{lineno}")
        poses.append(T)
    if not poses:
        raise DmVoError(f"{path}: no poses found; the file is empty")
    if timestamps is None:
        ts = np.arange(len(poses), dtype=float)
    else:
        ts = np.asarray(timestamps, dtype=float).reshape(-1)
        if ts.shape[0] != len(poses):
            raise DmVoError(f"{path}: {len(poses)} poses but {ts.shape[0]} timestamps; pass the matching times file")
    return Trajectory(ts, np.stack(poses))


def read_euroc_csv(path: str | os.PathLike) -> Trajectory:
    """EuRoC ground truth CSV: ``t_ns, px, py, pz, qw, qx, qy, qz, ...`` (comma separated, nanoseconds)."""
    path = Path(path)
    if not path.is_file():
        raise DmVoError(f"{path}: no such trajectory file; check the path")
    ts, poses = [], []
    for lineno, v in _numeric_rows(path, ",", "EuRoC CSV"):
        if len(v) < 8:
            raise DmVoError(f"{path}:{lineno}: expected at least 8 comma-separated values 't_ns,px,py,pz,qw,qx,qy,qz'; "
                            "is this a EuRoC CSV file?")
        ts.append(v[0] / 1e9)
        q_xyzw = [v[5], v[6], v[7], v[4]]
        poses.append(make_pose(_rotation_from_quat(q_xyzw, f"{path}:{lineno}"), np.array(v[1:4])))
    if not ts:
        raise DmVoError(f"{path}: no poses found; the file is empty")
    return Trajectory(np.array(ts), np.stack(poses))


def detect_format(path: str | os.PathLike) -> str:
    """Guess 'tum', 'kitti' or 'euroc' from the first data line (comma-separated and >= 8 columns: EuRoC)."""
    path = Path(path)
    if not path.is_file():
        raise DmVoError(f"{path}: no such trajectory file; check the path")
    for line in read_text_lines(path, "trajectory file"):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        if "," in s and len([p for p in s.split(",") if p.strip()]) >= 8:
            return "euroc"
        n = len(s.split())
        if n == 8:
            return "tum"
        if n == 12:
            return "kitti"
        raise DmVoError(f"{path}: cannot tell the trajectory format from a line with {n} columns; "
                        "pass the format explicitly (tum, kitti or euroc)")
    raise DmVoError(f"{path}: no poses found; the file is empty")


def read_trajectory(path: str | os.PathLike, fmt: str = "auto") -> Trajectory:
    """Read a TUM, KITTI or EuRoC CSV trajectory; ``fmt='auto'`` detects the format from the content."""
    fmt = detect_format(path) if fmt == "auto" else fmt
    if fmt == "tum":
        return read_tum(path)
    if fmt == "kitti":
        return read_kitti(path)
    if fmt == "euroc":
        return read_euroc_csv(path)
    raise DmVoError(f"{path}: unknown trajectory format '{fmt}'; use tum, kitti, euroc or auto")


def write_kitti(path: str | os.PathLike, traj: Trajectory) -> None:
    """KITTI poses file (12 values a line), written atomically; timestamps are dropped."""
    lines = [" ".join(f"{x:.9e}" for x in T[:3, :4].reshape(-1)) for T in traj.poses]
    write_text_atomic(path, "\n".join(lines) + ("\n" if lines else ""))
