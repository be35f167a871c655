"""Rerun recording: entity layout read back from the .rrd, bounded segment messages, and flat memory."""

from __future__ import annotations

import numpy as np
import pytest

from dm_vo.geometry.transforms import make_pose
from dm_vo.types import Intrinsics
from dm_vo.viz.rerun_log import RerunConfig, RerunLogger

RrdReader = pytest.importorskip("rerun.chunk").RrdReader


def _rows(path) -> dict[str, list]:
    """entity path -> list of (static, record batch) for every chunk in the recording."""
    out: dict[str, list] = {}
    for c in RrdReader(path).stream():
        out.setdefault(c.entity_path, []).append((c.is_static, c.to_record_batch()))
    return out


def _column(batches, suffix: str) -> list:
    vals = []
    for _, rb in batches:
        for name in rb.schema.names:
            if name.endswith(suffix):
                vals += rb.column(name).to_pylist()
    return vals


def _run(path, n: int, cfg: RerunConfig, with_gt: bool = True) -> None:
    intr = Intrinsics(100.0, 100.0, 31.5, 23.5, 64, 48)
    img = np.random.default_rng(0).integers(0, 256, (48, 64), dtype=np.uint8)
    log = RerunLogger(path, config=cfg)
    poses = []
    for i in range(n):
        T = make_pose(np.eye(3), np.array([0.01 * i, np.sin(0.1 * i), 0.0]))
        poses.append(T[:3, 3])
        kp = np.array([[10.0, 10.0], [20.0, 30.0]])
        log.log_frame(i, i / 30.0, img, intr, T, "tracked", kp, gt_pose=T if with_gt else None)
        if i % 7 == 0:
            log.log_keyframe(i // 7, T)
    log.log_final(np.array(poses), np.array(poses[::7]), np.array(poses) if with_gt else None)
    log.close()


def test_trajectory_segments_cover_the_run_with_bounded_messages(tmp_path):
    cfg = RerunConfig(strip_every=5, strip_segment_points=20, max_strip_points=0)
    path = tmp_path / "r.rrd"
    _run(path, 95, cfg)
    ents = _rows(path)
    segs = sorted(e for e in ents if e.startswith("/world/trajectory/"))
    assert segs == [f"/world/trajectory/{k:05d}" for k in range(5)]  # 95 points, 20 per segment, ends shared
    largest = 0
    last_points = []
    for e in segs:
        strips = _column(ents[e], "LineStrips3D:strips")
        largest = max(largest, max(len(s[0]) for s in strips))
        last_points.append(strips[-1][0])  # the segment as last logged
    assert largest <= cfg.strip_segment_points
    # The closed segments, joined at their shared end points, are the whole tracked path.
    joined = np.concatenate([np.array(last_points[0])] + [np.array(p)[1:] for p in last_points[1:]])
    expect = np.array([[0.01 * i, np.sin(0.1 * i), 0.0] for i in range(95)])
    assert joined.shape == expect.shape and np.allclose(joined, expect, atol=1e-5)
    # Keyframes: 14 points in one segment entity; final static trajectory and keyframes; aligned ground truth.
    kf = _column(ents["/world/keyframes/00000"], "Points3D:positions")
    assert len(kf) == 14
    assert all(static for static, _ in ents["/world/trajectory_final"])
    assert len(_column(ents["/world/trajectory_final"], "LineStrips3D:strips")[0][0]) == 95
    assert any(static for static, _ in ents["/world/ground_truth"])
    assert any(e.startswith("/world/ground_truth/live/") for e in ents)
    # Match points: positions per frame, colour and radius once (static).
    matches = ents["/world/camera/image/matches"]
    assert [s for s, rb in matches if "Points2D:colors" in rb.schema.names] == [True]
    assert len(_column(matches, "Points2D:positions")) == 95


def test_old_segments_are_cleared_beyond_max_strip_points(tmp_path):
    cfg = RerunConfig(strip_every=5, strip_segment_points=10, max_strip_points=30)
    path = tmp_path / "r.rrd"
    _run(path, 100, cfg, with_gt=False)
    ents = _rows(path)
    seg = sorted(e for e in ents if e.startswith("/world/trajectory/"))
    cleared = [e for e in seg if any("Clear:is_recursive" in rb.schema.names for _, rb in ents[e])]
    # 100 points in segments of 10 sharing their ends: 11 segments logged; at most 30 points stay live (the last
    # two closed segments and the open one), every older segment is cleared.
    assert len(seg) == 11 and cleared == seg[:9]


def test_logger_keeps_only_the_open_segment(tmp_path):
    cfg = RerunConfig(strip_every=10, strip_segment_points=50)
    log = RerunLogger(tmp_path / "r.rrd", config=cfg)
    intr = Intrinsics(100.0, 100.0, 31.5, 23.5, 64, 48)
    img = np.zeros((48, 64), np.uint8)
    for i in range(1000):
        log.log_frame(i, i / 30.0, img, intr, make_pose(np.eye(3), np.array([i * 0.01, 0, 0])), "tracked",
                      gt_pose=np.eye(4))
    assert log.trajectory.total == 1000 and len(log.trajectory._open) <= 50
    assert len(log.ground_truth._open) <= 50
    log.close()


def test_an_interrupt_while_the_recording_is_made_waits_for_it(tmp_path, monkeypatch):
    """SIGINT / SIGTERM landing inside the SDK's RecordingStream constructor used to leave a half-built stream whose
    finaliser failed at exit ('Exception ignored ... no attribute inner'); the interrupt now comes after it."""
    import signal
    import sys

    import rerun as rr

    real_init = rr.RecordingStream.__init__

    def interrupted_init(self, *a, **k):
        signal.raise_signal(signal.SIGINT)  # Python runs the handler at its next check: before the real init
        real_init(self, *a, **k)

    unraisable = []
    monkeypatch.setattr(sys, "unraisablehook", lambda u: unraisable.append(u))
    monkeypatch.setattr(rr.RecordingStream, "__init__", interrupted_init)
    old = signal.signal(signal.SIGINT, signal.default_int_handler)  # a background job starts with SIGINT ignored
    try:
        with pytest.raises(KeyboardInterrupt):
            RerunLogger(tmp_path / "r.rrd")
    finally:
        signal.signal(signal.SIGINT, old)
    import gc

    gc.collect()
    assert not unraisable, [str(u.exc_value) for u in unraisable]
