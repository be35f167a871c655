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
from dm_vo.geometry.transforms import make_pose, quat_to_rot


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


# ---------------------------------------------------------------- found by fuzzing (tests/test_fuzz_trajectory_io.py)
@pytest.mark.parametrize("reader", [read_trajectory, read_tum, read_kitti, read_euroc_csv, detect_format])
def test_binary_file_is_one_line_error(tmp_path, reader):
    p = tmp_path / "t.txt"
    p.write_bytes(b"\x80\x00\xff binary")  # before: UnicodeDecodeError
    with pytest.raises(DmVoError, match="not a text file"):
        reader(p)


@pytest.mark.parametrize("line, reader, match", [
    ("0 0 0 0 0 0 0 0", read_tum, "quaternion is zero"),  # before: NaN rotation, silently
    ("0 1 2 3 nan 0 0 1", read_tum, "non-finite"),
    ("inf 1 2 3 0 0 0 1", read_tum, "non-finite"),
    ("1 0 0 0 0 1 0 0 0 0 1 1e309", read_kitti, "non-finite"),
    ("2 0 0 0 0 2 0 0 0 0 2 0", read_kitti, "not a rotation"),  # before: a scaled matrix taken as a pose
    ("1 0 0 0 0 1 0 0 0 0 -1 0", read_kitti, "not a rotation"),  # a mirror
    ("0,1,2,3,0,0,0,0", read_euroc_csv, "quaternion is zero"),
])
def test_invalid_pose_lines(tmp_path, line, reader, match):
    p = tmp_path / "t.txt"
    p.write_text(line + "\n")
    with pytest.raises(DmVoError, match=match) as e:
        reader(p)
    assert ":1:" in str(e.value) and "\n" not in str(e.value)


def test_unnormalised_quaternion_and_rounded_kitti_rotation_are_accepted(tmp_path):
    p = tmp_path / "t.txt"
    p.write_text("0 1 2 3 0 0 1e300 1e300\n")  # huge but valid: normalised without overflow
    np.testing.assert_allclose(read_tum(p).poses[0, :3, :3], quat_to_rot(np.array([0, 0, 1, 1.0])), atol=1e-12)
    p.write_text("1.0000001 0 0 0 0 0.9999999 0 0 0 0 1 0\n")  # rounding of a written file
    R = read_kitti(p).poses[0, :3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(R, np.eye(3), atol=1e-6)
