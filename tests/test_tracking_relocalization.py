"""Relocalization after tracking loss (dm_vo.tracking.relocalization): synthetic RGB-D sequences with a stretch of blank frames.

The camera scans part of a room (192x144, 10 fps), the images go black for a few frames, and then the camera is
- back near an earlier place (a small offset from earlier poses): the first real frame relocalizes against an
  old keyframe (not the last one) and the run stays ONE segment with the no-gap accuracy;
- in another scene it has never seen: no relocalization, a new segment, the first segment untouched;
- looking at the unseen side of the same room, then turning back to where the scan began: a new segment starts,
  and one of its keyframes reconnects by retrieval to an early keyframe (the old segment's last keyframe never
  sees it), which puts the new segment back in place.
Poses are edited on a SynthSequence (its renderer takes any pose), so ground truth is exact.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from dm_vo.eval.trajectory_metrics import evaluate_ape
from dm_vo.geometry.transforms import invert_pose, make_pose, rotation_angle_deg
from dm_vo.matchers import create_matcher
from dm_vo.reloc.descriptor import global_descriptor
from dm_vo.synth.generate import make_sequence
from dm_vo.tracking import relocalization
from dm_vo.tracking.config import FrontendConfig
from dm_vo.tracking.frontend import Frontend, drive
from dm_vo.tracking.keyframe_store import MemoryKeyframeStore
from dm_vo.trajectory_io import Trajectory
from dm_vo.vo_runner import VO_MATCHER_DEFAULTS, run_sequence

SIZE = (192, 144)
FPS = 10.0
N1 = 24  # frames of the first scan
NB = 4  # blank frames
OPTS = dict(fps=FPS, textures="procedural", motion_blur=0.0, turn_rate=30.0)


def _rz(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])


def _heading(T: np.ndarray) -> float:
    return float(np.degrees(np.arctan2(T[1, 2], T[0, 2])))  # optical axis in the z-up world


def _sift():
    return create_matcher("sift", **VO_MATCHER_DEFAULTS["sift"])  # as dm-vo run uses it


def _renumber(frames):
    return [dataclasses.replace(f, index=i, timestamp=i / FPS) for i, f in enumerate(frames)]


def _blank(f):
    return dataclasses.replace(f, image=np.zeros_like(f.image), gt_pose=None)


@pytest.fixture(scope="module")
def parts():
    """Rendered once: the first scan, the return near it, the unseen-then-back turn, and another scene."""
    P = make_sequence(N1, size=SIZE, seed=0, **OPTS).poses
    back = [P[k] @ make_pose(_rz(3.0), np.array([0.03, 0.0, 0.0])) for k in range(1, 11)]
    # Turn about the vertical from the side AWAY from the scan's sweep back to (almost) the first view: the last
    # scan keyframe (the old segment's last) never overlaps it, early keyframes do at the end.
    sweep = np.sign(_heading(P[-1]) - _heading(P[0]))
    turn = []
    for th in np.linspace(150.0, 12.0, 28):
        T = P[0].copy()
        T[:3, :3] = _rz(-sweep * th) @ P[0][:3, :3]
        turn.append(T)
    poses = np.concatenate([P, np.stack(back), np.stack(turn)])
    seq = make_sequence(len(poses), size=SIZE, seed=0, **OPTS)
    seq.poses = poses
    frames = list(seq)
    other = list(make_sequence(12, size=SIZE, seed=8, **OPTS))
    gap = [_blank(frames[N1 - 1])] * NB
    return {"scan": frames[:N1], "gap": gap, "back": frames[N1:N1 + 10], "turn": frames[N1 + 10:], "other": other}


def _ate(tr, first_n: int | None = None) -> float:
    keep = [i for i, g in enumerate(tr.gt_poses) if g is not None and (first_n is None or tr.frame_indices[i] < first_n)]
    ref = Trajectory(tr.timestamps[keep], np.stack([tr.gt_poses[i] for i in keep]))
    est = Trajectory(tr.timestamps[keep], tr.poses[keep])
    return float(evaluate_ape(ref, est, align_mode="se3", sync=False).stats["rmse"])


def test_return_to_a_seen_place_relocalizes_in_run_sequence(parts, tmp_path):
    # Through run_sequence: old keyframes come back from the map.db being written; relocalizations in summary.json.
    frames = _renumber(parts["scan"] + parts["gap"] + parts["back"])
    s = run_sequence(frames, tmp_path / "r", matcher="sift", config={"rerun": {"enabled": False}}, progress=False)
    assert s["relocalizations"] >= 1
    assert s["segments"] == 1 and s["tracking_losses"] == 0 and s["reconnections"] == 0
    assert s["tracked_frames"] == len(frames) - NB
    assert s["ate"]["rmse"] < 0.02  # the no-gap run's bound (it measures ~4 mm here)


def test_relocalization_uses_old_keyframes_from_the_store_and_bounded_memory(parts, monkeypatch):
    frames = _renumber(parts["scan"] + parts["gap"] + parts["back"])
    fe = Frontend(_sift())
    described = []  # one global descriptor per image: a relocalized frame that becomes a keyframe keeps its own
    monkeypatch.setattr(relocalization, "global_descriptor",
                        lambda image: described.append(id(image)) or global_descriptor(image))
    results = []
    tr = drive(fe, frames, results.append)
    assert len(described) == len(set(described)) == len(tr.kf_ids)  # the relocalized frame is one of them
    reloc = [r for r in results if "relocalized" in r.reason]
    assert fe.stats["relocalizations"] == len(reloc) >= 1 and fe.stats["segments"] == 1
    first = reloc[0]
    assert first.index == N1 + NB and first.status == "keyframe"  # the first real frame after the gap
    # It relocalized against an early keyframe of the scan (the last ones do not see that place).
    ref_kf = int(first.reason.split("keyframe ")[1].split()[0])
    assert ref_kf < tr.kf_ids[len(tr.kf_ids) // 3]
    assert _ate(tr) < 0.02
    # Memory: per keyframe a descriptor, loaded keyframes bounded by the LRU, tracking cache bounded.
    index = fe.reloc.index
    assert len(index) == len(tr.kf_ids) and index.scores(np.zeros(index._descs[0].size)).shape == (len(tr.kf_ids),)
    assert len(fe.keyframes.loaded) <= fe.cfg.reloc_cache_keyframes
    assert len(fe.keyframes.cache) <= fe.cfg.recent_keyframes + 2
    assert isinstance(fe.keyframe_store, MemoryKeyframeStore) and len(fe.keyframe_store) == len(tr.kf_ids)


def test_monocular_relocalizes_against_triangulated_points(parts):
    # PnP against an old keyframe's sparse (map-scale) points: the resumed track keeps the map scale.
    frames = _renumber(parts["scan"] + parts["gap"] + parts["back"])
    fe = Frontend(_sift(), FrontendConfig(use_depth=False))
    results = []
    tr = drive(fe, frames, results.append)
    assert fe.mono and fe.stats["relocalizations"] >= 1 and fe.stats["segments"] == 1
    assert results[N1 + NB].status == "keyframe" and "relocalized" in results[N1 + NB].reason
    keep = [i for i, g in enumerate(tr.gt_poses) if g is not None]
    ref = Trajectory(tr.timestamps[keep], np.stack([tr.gt_poses[i] for i in keep]))
    res = evaluate_ape(ref, Trajectory(tr.timestamps[keep], tr.poses[keep]), align_mode="sim3", sync=False)
    path = float(np.sum(np.linalg.norm(np.diff(ref.positions, axis=0), axis=1)))
    assert res.stats["rmse"] < 0.04 * path  # ~1.7 %; a wrong extra edge after the gap gave ~12 %


class _ForgetfulStore:
    """A store that keeps nothing: relocalization must then fail (old keyframes are not kept in RAM)."""

    def put(self, event):
        pass

    def get(self, kf_id):
        return None


def test_without_the_store_old_keyframes_cannot_relocalize(parts):
    frames = _renumber(parts["scan"] + parts["gap"] + parts["back"][:5])
    fe = Frontend(_sift(), keyframe_store=_ForgetfulStore())
    drive(fe, frames)
    assert fe.stats["relocalizations"] == 0 and fe.stats["tracking_losses"] == 1 and fe.stats["segments"] == 2


def test_never_seen_place_starts_a_new_segment_without_wrong_relocalization(parts):
    frames = _renumber(parts["scan"] + parts["gap"] + parts["other"])
    fe = Frontend(_sift())
    results = []
    tr = drive(fe, frames, results.append)
    assert fe.stats["relocalizations"] == 0 and fe.stats["reconnections"] == 0
    assert fe.stats["tracking_losses"] == 1 and fe.stats["segments"] == 2
    assert not any("relocalized" in r.reason for r in results)
    assert _ate(tr, first_n=N1) < 0.02  # the first scan is not bent by anything from the other scene
    # The new segment tracks the other scene.
    assert sum(r.status in ("tracked", "keyframe") for r in results[N1 + NB:]) >= len(parts["other"]) - fe.cfg.max_lost_frames


def test_new_segment_reconnects_to_any_old_keyframe_by_retrieval(parts):
    frames = _renumber(parts["scan"] + parts["gap"] + parts["turn"])
    fe = Frontend(_sift())
    tr = drive(fe, frames)
    assert fe.stats["relocalizations"] == 0  # the unseen side: nothing to relocalize against
    assert fe.stats["segments"] == 2 and fe.stats["reconnections"] >= 1
    # The turn ends 12 degrees from the first view: the estimated relative pose must match the ground truth
    # (without a reconnection the new segment floats at the last scan pose, >1 m and ~180 degrees off).
    i0, il = tr.frame_indices.index(0), len(tr.poses) - 1
    est = invert_pose(tr.poses[i0]) @ tr.poses[il]
    gt = invert_pose(tr.gt_poses[i0]) @ tr.gt_poses[il]
    err = invert_pose(est) @ gt
    assert np.linalg.norm(err[:3, 3]) < 0.02 and rotation_angle_deg(err[:3, :3]) < 1.0


def test_relocalization_can_be_turned_off(parts):
    frames = _renumber(parts["scan"][:8] + parts["gap"] + parts["back"][:3])
    fe = Frontend(_sift(), FrontendConfig(relocalize=False))
    drive(fe, frames)
    assert fe.stats["relocalizations"] == 0 and len(fe.reloc) == 0
