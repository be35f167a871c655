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


def test_scale_translations_touches_one_keyframes_rows_across_chunks():
    rng = np.random.default_rng(1)
    rec = FrameRecords(chunk_rows=3)
    for i in range(8):
        R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
        R *= np.sign(np.linalg.det(R))
        rec.append(i, 0.1 * i, 1 if 2 <= i <= 6 else 0, make_pose(R, rng.normal(size=3)), None)
    before = rec.rows()
    assert rec.scale_translations(1, 1.5) == 5
    after = rec.rows()
    mine = before["kf_id"] == 1
    np.testing.assert_allclose(after["T_kc"][mine][:, :, 3], 1.5 * before["T_kc"][mine][:, :, 3])
    np.testing.assert_array_equal(after["T_kc"][~mine], before["T_kc"][~mine])
    np.testing.assert_array_equal(after["T_kc"][:, :, :3], before["T_kc"][:, :, :3])  # rotations untouched
    assert rec.scale_translations(7, 2.0) == 0


def test_drop_last_across_a_chunk_boundary():
    rec = FrameRecords(chunk_rows=2)
    assert rec.last_index() is None
    for i in range(5):
        rec.append(i, 0.1 * i, 0, np.eye(4), None)
    rec.drop_last()  # row 4, alone in the third chunk
    rec.drop_last()
    assert len(rec) == 3 and rec.last_index() == 2 and rec.rows()["index"].tolist() == [0, 1, 2]
    rec.append(7, 0.7, 1, np.eye(4), None)
    assert rec.rows()["index"].tolist() == [0, 1, 2, 7] and not rec.rows()["has_gt"].any()
    for _ in range(4):
        rec.drop_last()
    assert len(rec) == 0 and rec.last_index() is None
