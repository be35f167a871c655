"""Frontend on short synthetic sequences with ground truth: RGB-D and monocular tracking, keyframes,
blank / garbage frames (skip, lose, re-initialise), and the loop-closure hook."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from dm_vo.eval.trajectory_metrics import evaluate_ape
from dm_vo.frontend import Frontend, FrontendConfig, drive
from dm_vo.matchers import create_matcher
from dm_vo.synth.generate import generate_sequence
from dm_vo.trajectory_io import Trajectory
from dm_vo.transforms import invert_pose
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
    import dm_vo.frontend as frontend_mod

    calls = []
    real = frontend_mod.estimate_relative_pose

    def spy(*a, **kw):
        calls.append(kw.get("refine"))
        return real(*a, **kw)

    monkeypatch.setattr(frontend_mod, "estimate_relative_pose", spy)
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


def test_blank_and_garbage_frames_are_survived(frames):
    rng = np.random.default_rng(0)
    blank = dataclasses.replace(frames[5], image=np.zeros_like(frames[5].image), gt_pose=None)
    junk = [dataclasses.replace(frames[6], image=rng.integers(0, 256, frames[6].image.shape, dtype=np.uint8),
                                depth=np.zeros_like(frames[6].depth)) for _ in range(5)]
    seq = _renumber(list(frames[:6]) + [blank] + junk + list(frames[6:24]))
    fe = Frontend(create_matcher("sift"), FrontendConfig(max_lost_frames=2))
    results = []
    drive(fe, seq, results.append)
    st = [r.status for r in results]
    assert st[6] == "skipped" and "blank" in results[6].reason
    assert fe.stats["lost_frames"] >= 2 and fe.stats["tracking_losses"] >= 1 and fe.stats["segments"] >= 2
    # Real frames after the garbage are tracked again.
    assert all(s in ("tracked", "keyframe") for s in st[-10:])


class FakeLoops:
    """Proposes one constraint (from ground truth) between the first and the latest keyframe, once."""

    def __init__(self):
        self.calls = []
        self.first = None

    def propose(self, kf_id, frame, feats):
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

    def propose(self, kf_id, frame, feats):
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
