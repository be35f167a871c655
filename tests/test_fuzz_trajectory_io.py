"""Property-based fuzzing of the trajectory readers (dm_vo/trajectory_io.py: TUM, KITTI, EuRoC CSV and format
detection), marked slow. Files are built from plausible lines (right or wrong column counts, NaN / inf / huge /
zero-quaternion values, junk tokens, comments, CRLF, BOM) and from raw random bytes. The property: a
trajectory with finite timestamps and finite poses whose rotations are orthonormal, or a one-line DmVoError.
"""

from __future__ import annotations

import numpy as np
import pytest
pytest.importorskip("hypothesis")  # the test extra; without it the default suite still collects
from hypothesis import given, strategies as st  # noqa: E402

from dm_vo.trajectory_io import detect_format, read_euroc_csv, read_kitti, read_trajectory, read_tum
from tests.fuzz_support import fuzz_settings, outcome

pytestmark = pytest.mark.slow

number = st.one_of(
    st.floats(-1e3, 1e3, allow_nan=False).map(repr),
    st.integers(-10**20, 10**20).map(str),
    st.sampled_from(["0", "0.0", "-0", "1", "nan", "NaN", "inf", "-inf", "1e309", "-1e309", "1e-320", "+1", ".5"]),
)
token = st.one_of(number, number, number, st.sampled_from(["", "x", "#", "1,2", "0x10", "1_0", "١"]),
                  st.text(max_size=6))
line = st.one_of(
    st.lists(number, min_size=8, max_size=8).map(" ".join),  # TUM shaped
    st.lists(number, min_size=12, max_size=12).map(" ".join),  # KITTI shaped
    st.lists(number, min_size=8, max_size=17).map(",".join),  # EuRoC shaped
    st.lists(token, min_size=0, max_size=14).map(" ".join),
    st.just("0 0 0 0 0 0 0 0"),  # zero quaternion
    st.just("# comment"),
)
text_file = st.tuples(st.lists(line, min_size=0, max_size=8), st.sampled_from(["\n", "\r\n", "\r"]),
                      st.sampled_from(["", "\ufeff", "#timestamp tx ty tz qx qy qz qw\n"]))


def check_trajectory(tr) -> None:
    assert len(tr) >= 1 and tr.poses.shape == (len(tr), 4, 4) and tr.timestamps.shape == (len(tr),)
    assert np.all(np.isfinite(tr.timestamps)) and np.all(np.isfinite(tr.poses))
    R = tr.poses[:, :3, :3]
    np.testing.assert_allclose(R @ np.swapaxes(R, 1, 2), np.broadcast_to(np.eye(3), R.shape), atol=1e-6)
    np.testing.assert_allclose(tr.poses[:, 3], np.broadcast_to([0, 0, 0, 1], (len(tr), 4)))


READERS = {"auto": read_trajectory, "tum": read_tum, "kitti": read_kitti, "euroc": read_euroc_csv}


@fuzz_settings(600)
@given(content=text_file, reader=st.sampled_from(sorted(READERS)))
def test_text_trajectories(tmp_path, content, reader):
    lines, eol, head = content
    p = tmp_path / "traj.txt"
    p.write_text(head + eol.join(lines) + eol, newline="")
    tr, _ = outcome(READERS[reader], p)
    if tr is not None:
        check_trajectory(tr)
    outcome(detect_format, p)


@fuzz_settings(300)
@given(raw=st.binary(max_size=400), reader=st.sampled_from(sorted(READERS)))
def test_random_bytes(tmp_path, raw, reader):
    p = tmp_path / "traj.bin"
    p.write_bytes(raw)
    tr, _ = outcome(READERS[reader], p)
    if tr is not None:
        check_trajectory(tr)
    outcome(detect_format, p)
