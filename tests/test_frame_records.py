"""dm_vo.frame_records: the frontend's per-frame trajectory buffer."""

from __future__ import annotations

import numpy as np

from dm_vo.frame_records import RECORD_DTYPE, FrameRecords, to_pose
from dm_vo.geometry.transforms import make_pose


def test_rows_round_trip_across_chunks():
    rng = np.random.default_rng(0)
    rec = FrameRecords(chunk_rows=4)
    poses = []
    for i in range(10):
        R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
        R *= np.sign(np.linalg.det(R))
        T = make_pose(R, rng.normal(size=3))
        gt = None if i % 3 == 0 else make_pose(np.eye(3), np.array([i, 0.0, 0.0]))
        rec.append(i, 0.1 * i, i // 2, T, gt)
        poses.append((T, gt))
    assert len(rec) == 10 and rec.nbytes == 3 * 4 * RECORD_DTYPE.itemsize
    rows = rec.rows()
    assert rows["index"].tolist() == list(range(10)) and rows["kf_id"].tolist() == [i // 2 for i in range(10)]
    np.testing.assert_allclose(rows["timestamp"], 0.1 * np.arange(10))
    np.testing.assert_allclose(to_pose(rows["T_kc"]), np.stack([p for p, _ in poses]))
    assert rows["has_gt"].tolist() == [i % 3 != 0 for i in range(10)]
    np.testing.assert_allclose(to_pose(rows["gt"][1]), poses[1][1])


def test_empty_and_row_size():
    rec = FrameRecords()
    assert len(rec) == 0 and rec.rows().shape == (0,) and rec.nbytes == 0
    assert RECORD_DTYPE.itemsize == 217  # vs ~650 B for a tuple holding two 4x4 arrays
