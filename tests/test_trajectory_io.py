"""TUM / KITTI / EuRoC readers, format detection and round trips."""

from __future__ import annotations

import numpy as np
import pytest

from dm_vo.errors import DmVoError
from dm_vo.trajectory_io import (
    Trajectory,
    detect_format,
    read_euroc_csv,
    read_kitti,
    read_trajectory,
    read_tum,
    write_kitti,
    write_tum,
)
from dm_vo.transforms import make_pose, quat_to_rot


def _random_traj(n=20, seed=0) -> Trajectory:
    rng = np.random.default_rng(seed)
    poses = []
    for _ in range(n):
        q = rng.normal(size=4)
        poses.append(make_pose(quat_to_rot(q), rng.normal(size=3)))
    return Trajectory(np.arange(n) * 0.1 + 1000.0, np.stack(poses))


def test_tum_roundtrip_and_detect(tmp_path):
    tr = _random_traj()
    p = tmp_path / "a.txt"
    write_tum(p, tr)
    assert detect_format(p) == "tum"
    back = read_trajectory(p)
    np.testing.assert_allclose(back.timestamps, tr.timestamps, atol=1e-6)
    np.testing.assert_allclose(back.poses, tr.poses, atol=1e-8)


def test_kitti_roundtrip_index_timestamps(tmp_path):
    tr = _random_traj(7)
    p = tmp_path / "k.txt"
    write_kitti(p, tr)
    assert detect_format(p) == "kitti"
    back = read_kitti(p)
    np.testing.assert_array_equal(back.timestamps, np.arange(7.0))
    np.testing.assert_allclose(back.poses, tr.poses, atol=1e-8)
    back2 = read_kitti(p, timestamps=np.linspace(0, 1, 7))
    np.testing.assert_allclose(back2.timestamps, np.linspace(0, 1, 7))
    with pytest.raises(DmVoError, match="timestamps"):
        read_kitti(p, timestamps=np.zeros(3))


def test_euroc_csv_reader(tmp_path):
    # EuRoC: t_ns, p, q as w x y z, then velocities/biases that are ignored
    q_wxyz = np.array([0.161996, 0.789985, -0.205376, 0.554528])
    lines = ["#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], q_RS_z []"]
    for k in range(3):
        lines.append(f"{1403715524907143168 + k * 5_000_000},{0.5 + k},2.0,0.97," + ",".join(map(str, q_wxyz))
                     + ",0,0,0,0,0,0,0,0,0")
    p = tmp_path / "data.csv"
    p.write_text("\n".join(lines) + "\n")
    assert detect_format(p) == "euroc"
    tr = read_euroc_csv(p)
    assert len(tr) == 3
    np.testing.assert_allclose(tr.timestamps - tr.timestamps[0], [0, 0.005, 0.01], atol=1e-6)
    np.testing.assert_allclose(tr.positions[2], [2.5, 2.0, 0.97])
    R = quat_to_rot(np.r_[q_wxyz[1:], q_wxyz[0]])
    np.testing.assert_allclose(tr.poses[0, :3, :3], R, atol=1e-12)


def test_bad_files_raise_one_line_errors(tmp_path):
    p = tmp_path / "bad.txt"
    p.write_text("1 2 3 4 5\n")
    with pytest.raises(DmVoError, match="5 columns"):
        read_trajectory(p)
    with pytest.raises(DmVoError, match="expected 12 values"):
        read_kitti(p)
    with pytest.raises(DmVoError, match="no such"):
        read_trajectory(tmp_path / "missing.txt")
    e = tmp_path / "empty.txt"
    e.write_text("# only a comment\n")
    with pytest.raises(DmVoError, match="empty"):
        read_trajectory(e)
    n = tmp_path / "nan.txt"
    n.write_text("0 a b c d e f g\n")
    with pytest.raises(DmVoError, match="non-numeric"):
        read_tum(n)
    with pytest.raises(DmVoError, match="unknown trajectory format"):
        read_trajectory(n, fmt="bag")
