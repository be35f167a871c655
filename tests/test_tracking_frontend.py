"""Frontend (dm_vo.tracking.frontend) on short synthetic sequences with ground truth: RGB-D and monocular tracking,
keyframes, blank / garbage frames (skip, lose, re-initialise), the loop-closure hook, the store, observers and
report."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from dm_vo.eval.trajectory_metrics import evaluate_ape
from dm_vo.geometry.transforms import invert_pose
from dm_vo.matchers import create_matcher
from dm_vo.synth.generate import generate_sequence
from dm_vo.tracking.config import FrontendConfig
from dm_vo.tracking.frontend import Frontend, drive
from dm_vo.trajectory_io import Trajectory
from dm_vo.types import LoopConstraint


@pytest.fixture(scope="module")
def frames():
    return generate_sequence(36, size=(256, 192), seed=1)


def ate(tr, mode):
    ref = Trajectory(tr.timestamps, np.stack(tr.gt_poses))
    res = evaluate_ape(ref, Trajectory(tr.timestamps, tr.poses), align_mode=mode, sync=False)
    path = float(np.sum(np.linalg.norm(np.diff(ref.positions, axis=0), axis=1)))
    return res.stats["rmse"], path


def test_rgbd_tracks_every_frame_accurately(frames):
    fe = Frontend(create_matcher("sift"))
    statuses = []
    tr = drive(fe, frames, lambda r: statuses.append(r.status))
    assert fe.mono is False
    assert len(tr.poses) == len(frames) and fe.stats["tracking_losses"] == 0
    assert statuses[0] == "keyframe" and 2 <= len(tr.kf_ids) < len(frames) // 2
    rmse, path = ate(tr, "se3")
    assert path > 0.1 and rmse < 0.01
    assert np.allclose(tr.poses[0], np.eye(4), atol=1e-6)  # the first keyframe anchors the map
    assert set(fe.timings) == {"matcher", "geometry", "graph"} and fe.timings["matcher"] > 0


@pytest.mark.parametrize("direct", [True, False])
def test_rgbd_tracking_frames_pose_by_direct_pnp_or_essential(frames, direct, monkeypatch):
    """Direct PnP (default) and the essential-matrix path both track accurately; only the second estimates E
    for plain tracking frames (refine=False), keyframe edges get E on both."""
    import dm_vo.tracking.relative_pose as relative_pose_mod

    calls = []
    real = relative_pose_mod.estimate_relative_pose

    def spy(*a, **kw):
        calls.append(kw.get("refine"))
        return real(*a, **kw)

    monkeypatch.setattr(relative_pose_mod, "estimate_relative_pose", spy)
    fe = Frontend(create_matcher("sift"), FrontendConfig(direct_pnp=direct))
    statuses = []
    tr = drive(fe, frames, lambda r: statuses.append(r.status))
    rmse, _ = ate(tr, "se3")
    assert rmse < 0.01 and fe.stats["tracking_losses"] == 0
    n_tracked = statuses.count("tracked")
    assert n_tracked > 10 and None in calls  # keyframe edges: the refined two-view pose
    assert calls.count(False) == (0 if direct else n_tracked + statuses.count("keyframe") - 1)


def test_monocular_tracks_with_scale_propagation(frames):
    fe = Frontend(create_matcher("sift"), FrontendConfig(use_depth=False))
    events = []
    tr = drive(fe, frames, lambda r: events.extend(r.keyframes))
    assert fe.mono is True
    assert len(tr.poses) >= len(frames) - 4
    rmse, path = ate(tr, "sim3")
    assert rmse < 0.05 * path
    # Monocular keyframes carry triangulated points for the map (positive depth).
    assert events and all(e.points_depth is not None and len(e.points_depth) >= 20 for e in events)
    assert all(np.all(e.points_depth > 0) for e in events)


def _renumber(seq):
    return [dataclasses.replace(f, index=i, timestamp=i / 30.0) for i, f in enumerate(seq)]


@pytest.mark.parametrize("junk_depth", ["valid", "zero"])
def test_blank_and_garbage_frames_are_survived(frames, junk_depth):
    rng = np.random.default_rng(0)
    blank = dataclasses.replace(frames[5], image=np.zeros_like(frames[5].image), gt_pose=None)
    depth = frames[6].depth if junk_depth == "valid" else np.zeros_like(frames[6].depth)
    junk = [dataclasses.replace(frames[6], image=rng.integers(0, 256, frames[6].image.shape, dtype=np.uint8),
                                depth=depth) for _ in range(5)]
    seq = _renumber(list(frames[:6]) + [blank] + junk + list(frames[6:24]))
    fe = Frontend(create_matcher("sift"), FrontendConfig(max_lost_frames=2))
    results = []
    drive(fe, seq, results.append)
    st = [r.status for r in results]
    assert st[6] == "skipped" and "blank" in results[6].reason
    assert fe.stats["lost_frames"] >= 2 and fe.stats["tracking_losses"] >= 1
    if junk_depth == "valid":
        assert fe.stats["segments"] >= 2  # a new segment starts on a garbage frame with depth
    else:
        # Garbage without usable depth cannot anchor a segment: it is lost (never a keyframe at an invented pose).
        assert st[7:12] == ["lost"] * 5 and "no usable depth" in results[11].reason
        assert fe.stats["segments"] == 1 and fe.stats["invalid_depth_frames"] == 5 and len(fe.warnings) == 1
    # Real frames after the garbage are tracked again.
    assert all(s in ("tracked", "keyframe") for s in st[-10:])


class FakeLoops:
    """Proposes one constraint (from ground truth) between the first and the latest keyframe, once."""

    def __init__(self):
        self.calls = []
        self.first = None

    def propose(self, kf_id, frame, feats, points=None, descriptor=None):
        self.calls.append(kf_id)
        if self.first is None:
            self.first = (kf_id, frame.gt_pose)
            return []
        if len(self.calls) == 3:
            i, gi = self.first
            return [LoopConstraint(i, kf_id, invert_pose(gi) @ frame.gt_pose, 0.01, 0.01, inliers=100)]
        return []


def test_loop_detector_hook(frames):
    loops = FakeLoops()
    fe = Frontend(create_matcher("sift"), loop_detector=loops)
    tr = drive(fe, frames[:30])
    assert loops.calls == tr.kf_ids  # every keyframe is offered, in order
    assert fe.stats["loop_closures"] == (1 if len(tr.kf_ids) >= 3 else 0) and fe.graph.num_loops == fe.stats["loop_closures"]


class RepeatingLoops:
    """Proposes, at every keyframe, a constraint to the keyframe before it (already joined by odometry) and, twice,
    one to the first keyframe: only the first of those may become a factor."""

    def __init__(self):
        self.kfs: list[tuple[int, np.ndarray]] = []

    def propose(self, kf_id, frame, feats, points=None, descriptor=None):
        self.kfs.append((kf_id, frame.gt_pose))
        out = []
        if len(self.kfs) >= 2:
            (i, gi) = self.kfs[-2]
            out.append(LoopConstraint(i, kf_id, invert_pose(gi) @ frame.gt_pose, 0.01, 0.01, inliers=100))
        if len(self.kfs) >= 3:
            (i, gi) = self.kfs[0]
            out += [LoopConstraint(i, kf_id, invert_pose(gi) @ frame.gt_pose, 0.01, 0.01, inliers=100)] * 2
        return out


def test_loop_detector_pairs_already_joined_are_not_added_twice(frames):
    loops = RepeatingLoops()
    # Keyframes every few frames, so there are enough of them, and no reuse (its factors would be edges too).
    cfg = FrontendConfig(kf_translation_ratio=0.01, reuse_keyframes=False)
    fe = Frontend(create_matcher("sift"), cfg, loop_detector=loops)
    tr = drive(fe, frames[:30])
    assert len(tr.kf_ids) >= 3
    graph = fe.graph._all  # every factor added to the pose graph
    pairs = [tuple(sorted(graph.at(i).keys())) for i in range(graph.size()) if graph.at(i).size() == 2]
    assert len(pairs) == len(set(pairs))  # no keyframe pair carries two factors
    assert 1 <= fe.stats["loop_closures"] == fe.graph.num_loops <= len(tr.kf_ids) - 2


# ----- invalid depth (issue #16, class 4) ------------------------------------------------------------------------
def _depth(seq, fn, which=lambda i: True):
    """``seq`` with ``fn(depth)`` as the depth of the frames ``which(i)`` selects."""
    return [dataclasses.replace(f, depth=fn(f.depth.copy())) if which(i) else f for i, f in enumerate(seq)]


@pytest.mark.parametrize("kind, expect", [("nan", "NaN/inf everywhere"), ("mm", "beyond depth_max")])
def test_unusable_depth_falls_back_to_monocular(frames, kind, expect):
    fn = (lambda d: np.full_like(d, np.nan)) if kind == "nan" else (lambda d: d * 1000.0)  # mm read as metres
    fe = Frontend(create_matcher("sift"))
    tr = drive(fe, _depth(frames[:20], fn))
    assert fe.mono is True and fe.stats["invalid_depth_frames"] == 20
    assert len(fe.warnings) == 2 and expect in fe.warnings[0] and "monocular" in fe.warnings[1]
    # Tracked for real, never parked at the identity: the positions follow the ground truth (Sim(3)).
    assert len(tr.poses) >= 15 and np.ptp(tr.poses[:, :3, 3], axis=0).max() > 1e-3
    rmse, path = ate(tr, "sim3")
    assert rmse < 0.1 * path


def test_depth_run_frames_without_depth_become_metric_sparse_keyframes():
    # Faster motion than the fixture, so keyframes are needed after the depth is gone (from frame 4 on).
    seq = generate_sequence(30, size=(256, 192), seed=1, speed=1.0, turn_rate=40)
    fe = Frontend(create_matcher("sift"))
    results = []
    tr = drive(fe, _depth(seq, np.zeros_like, lambda i: i >= 4), results.append)
    assert fe.mono is False and fe.stats["invalid_depth_frames"] == 26
    assert len(tr.poses) == 30 and fe.stats["keyframes_without_depth"] >= 1
    events = [e for r in results for e in r.keyframes]
    assert all(e.frame.depth is None and len(e.points_depth) >= 20 for e in events[1:])  # triangulated points
    rmse, path = ate(tr, "se3")  # metric: no scale in the alignment
    assert path > 0.5 and rmse < 0.03


def test_rgbd_starts_at_the_first_frame_with_usable_depth(frames):
    fe = Frontend(create_matcher("sift"))
    results = []
    tr = drive(fe, _depth(frames[:16], lambda d: np.full_like(d, np.inf), lambda i: i < 5), results.append)
    assert fe.mono is False and tr.frame_indices[0] == 5 and len(tr.poses) == 11
    assert results[5].status == "keyframe" and any("first frame with usable depth" in w for w in fe.warnings)
    rmse, _ = ate(tr, "se3")
    assert rmse < 0.01


def test_partly_invalid_depth_is_cleaned_before_use(frames):
    def spoil(d):
        d[:, : d.shape[1] // 2] = np.nan
        d[:10] = np.inf
        d[-10:] = -1.0
        return d

    fe = Frontend(create_matcher("sift"))
    results = []
    tr = drive(fe, _depth(frames[:12], spoil), results.append)
    assert fe.mono is False and fe.stats["invalid_depth_frames"] == 0 and not fe.warnings
    d = results[0].keyframes[0].frame.depth
    assert np.all(np.isfinite(d)) and np.all(d[:, : d.shape[1] // 2] == 0) and np.all(d[-10:] == 0)
    assert len(tr.poses) == 12 and ate(tr, "se3")[0] < 0.01


class _Log:
    """An observer: every frame with its result, and the report."""

    def __init__(self):
        self.frames, self.report = [], None

    def on_frame(self, frame, result):
        self.frames.append((frame.index, result.status, [e.kf_id for e in result.keyframes]))

    def on_finish(self, report):
        self.report = report


class _Store:
    """A keyframe store that records what it is given."""

    def __init__(self):
        self.events = []

    def put(self, event):
        self.events.append(event)

    def get(self, kf_id):
        return None


def test_observers_store_and_report(frames):
    log, store = _Log(), _Store()
    fe = Frontend(create_matcher("sift"), keyframe_store=store, observers=[log, None])
    results = [fe.process(f) for f in frames[:16]]
    report = fe.finish()
    assert [i for i, _, _ in log.frames] == list(range(16))
    assert [s for _, s, _ in log.frames] == [r.status for r in results]
    # Every keyframe event reaches the store once, in order, with the depth the keyframe keeps (RGB-D: the frame's).
    assert [e.kf_id for e in store.events] == [k for _, _, ks in log.frames for k in ks] == report.trajectory.kf_ids
    assert all(e.depth is not None and e.depth is e.frame.depth for e in store.events)
    assert log.report is report and report.mono is False and report.graph is fe.graph and not report.local_ba
    assert report.stats == fe.stats and report.stats["tracked"] == len(report.trajectory.poses) == 16
    assert set(report.timings) == {"matcher", "geometry", "graph"} and report.record_bytes >= 16 * 100


class _PointLoops:
    def __init__(self):
        self.points = {}
        self.descriptors = {}

    def propose(self, kf_id, frame, feats, points=None, descriptor=None):
        self.points[kf_id] = points
        self.descriptors[kf_id] = descriptor
        return []


def test_the_loop_detector_gets_the_relocalization_descriptor_not_its_own(frames):
    loops = _PointLoops()
    fe = Frontend(create_matcher("sift"), loop_detector=loops)  # relocalization on (the default)
    events = []
    drive(fe, frames[:12], lambda r: events.extend(r.keyframes))
    assert events and sorted(loops.descriptors) == [e.kf_id for e in events]
    for e in events:  # one descriptor per keyframe: the index's, the map's and the loop detector's are one array
        assert e.descriptor is not None and loops.descriptors[e.kf_id] is e.descriptor


def test_monocular_keyframes_reach_the_loop_detector_with_their_points(frames):
    loops = _PointLoops()
    fe = Frontend(create_matcher("sift"), FrontendConfig(use_depth=False), loop_detector=loops)
    events = []
    drive(fe, frames[:24], lambda r: events.extend(r.keyframes))
    assert events and sorted(loops.points) == [e.kf_id for e in events]
    for e in events:  # the same triangulated points as the map gets (local BA is off)
        uv, z = loops.points[e.kf_id]
        assert np.array_equal(uv, e.points_uv) and np.array_equal(z, e.points_depth) and e.depth is None


def test_a_monocular_run_stores_every_keyframes_structure_as_refined(frames):
    """With the local BA refining monocular structure, the store ends with each keyframe's points as they left the
    tracking cache, including the keyframes still cached when the run ends."""
    from dm_vo.local_ba import LocalBAConfig
    from dm_vo.tracking.keyframe_store import MemoryKeyframeStore

    store = MemoryKeyframeStore()
    fe = Frontend(create_matcher("sift"), FrontendConfig(use_depth=False, kf_translation_ratio=0.05),
                  keyframe_store=store, local_ba=LocalBAConfig())  # keyframes close enough for a BA to refine
    events = []
    for f in frames:
        events.extend(fe.process(f).keyframes)
    cached = dict(fe.keyframes.cache)
    refined = [k for k, kf in cached.items()
               if not np.array_equal(kf.sparse.z, next(e.points_depth for e in events if e.kf_id == k))]
    assert fe.local_ba is not None and refined  # the BA changed a cached keyframe's structure after it was stored
    fe.finish()
    for k, kf in cached.items():
        got = store.get(k)
        assert np.array_equal(got.points_uv, kf.sparse.uv) and np.array_equal(got.points_depth, kf.sparse.z)


@pytest.mark.parametrize("use_depth", [False, True])
def test_a_frame_no_keyframe_tracks_is_tracked_against_the_frame_before(frames, use_depth, monkeypatch):
    """The keyframe out of reach (forced here for one frame): the tracked frame before becomes a keyframe and the
    frame is tracked against it, with one trajectory row per frame; with the rescue off it is not tracked."""
    from dm_vo.tracking.recent import RecentTracker

    statuses = []
    base = drive(Frontend(create_matcher("sift"), FrontendConfig(use_depth=use_depth)), frames,
                 lambda r: statuses.append(r.status))
    k = next(i for i in range(12, len(frames)) if statuses[i - 1] == statuses[i] == "tracked")
    real = RecentTracker.track

    def out_of_reach(self, frame, feats, refine, strict):
        kf, rel, tried = real(self, frame, feats, refine, strict)
        return (kf, None, tried) if frame.index == k else (kf, rel, tried)

    monkeypatch.setattr(RecentTracker, "track", out_of_reach)
    for rescue in (True, False):
        fe = Frontend(create_matcher("sift"), FrontendConfig(use_depth=use_depth, rescue_from_previous=rescue,
                                                             relocalize=False))
        results = []
        tr = drive(fe, frames, results.append)
        r = results[k]
        if rescue:
            assert r.status == "tracked" and "the frame before became keyframe" in r.reason
            assert [e.frame.index for e in r.keyframes] == [k - 1] and fe.stats["rescued"] == 1
            assert len(tr.timestamps) == len(set(tr.timestamps.tolist())) == len(base.timestamps)
            rmse, path = ate(tr, "sim3" if not use_depth else "se3")
            assert rmse < (0.05 * path if not use_depth else 0.01)
        else:
            assert r.status == "lost" and fe.stats["rescued"] == 0
