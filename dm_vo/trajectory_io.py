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
from dm_vo.transforms import make_pose, quat_to_rot, rot_to_quat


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


def read_tum(path: str | os.PathLike) -> Trajectory:
    path = Path(path)
    if not path.is_file():
        raise DmVoError(f"{path}: no such trajectory file; check the path")
    ts, poses = [], []
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.replace(",", " ").split()
        if len(parts) != 8:
            raise DmVoError(f"{path}:{lineno}: expected 8 columns 't tx ty tz qx qy qz qw', got {len(parts)}; is this a TUM file?")
        try:
            v = [float(x) for x in parts]
        except ValueError:
            raise DmVoError(f"{path}:{lineno}: non-numeric value; is this a TUM file?") from None
        ts.append(v[0])
        poses.append(make_pose(quat_to_rot(np.array(v[4:8])), np.array(v[1:4])))
    if not ts:
        raise DmVoError(f"{path}: no poses found; the file is empty")
    return Trajectory(np.array(ts), np.stack(poses))
