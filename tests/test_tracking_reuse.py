"""Keyframe reuse on a revisited path (dm_vo.tracking.reuse, ``reuse_keyframes``).

A synthetic RGB-D camera goes out along a path and comes back along it (1 cm to the side). With reuse the return
leg tracks the out leg's keyframes again (each switch joined by a loop factor) instead of making new ones, so the
map stops growing; without it every keyframe of the return leg is new. Accuracy must not suffer.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from dm_vo.eval.trajectory_metrics import evaluate_ape
from dm_vo.geometry.transforms import make_pose
from dm_vo.matchers import create_matcher
from dm_vo.synth.generate import make_sequence
from dm_vo.tracking.config import FrontendConfig
from dm_vo.tracking.frontend import Frontend, drive
from dm_vo.trajectory_io import Trajectory
from dm_vo.vo_runner import VO_MATCHER_DEFAULTS

SIZE = (192, 144)
N = 30  # frames of the out leg


@pytest.fixture(scope="module")
def out_and_back():
    opts = dict(fps=10.0, textures="procedural", motion_blur=0.0, turn_rate=30.0)
    P = make_sequence(N, size=SIZE, seed=0, **opts).poses
    side = make_pose(np.eye(3), np.array([0.01, 0.0, 0.0]))
    seq = make_sequence(2 * N - 1, size=SIZE, seed=0, **opts)
    seq.poses = np.concatenate([P, np.stack([P[k] @ side for k in range(N - 2, -1, -1)])])
    return [dataclasses.replace(f, index=i, timestamp=i / 10.0) for i, f in enumerate(seq)]


def _run(frames, reuse: bool):
    fe = Frontend(create_matcher("sift", **VO_MATCHER_DEFAULTS["sift"]), FrontendConfig(reuse_keyframes=reuse))
    results = []
    tr = drive(fe, frames, results.append)
    ref = Trajectory(tr.timestamps, np.stack(tr.gt_poses))
    ate = float(evaluate_ape(ref, Trajectory(tr.timestamps, tr.poses), align_mode="se3", sync=False).stats["rmse"])
    return fe, tr, results, ate


def test_return_leg_reuses_the_out_legs_keyframes(out_and_back):
    fe0, tr0, _, ate0 = _run(out_and_back, reuse=False)
    fe1, tr1, res1, ate1 = _run(out_and_back, reuse=True)
    assert len(tr0.poses) == len(tr1.poses) == len(out_and_back)
    out_kfs = sum(ts < N / 10.0 for ts in tr1.kf_timestamps)
    back_kfs0 = len(tr0.kf_ids) - sum(ts < N / 10.0 for ts in tr0.kf_timestamps)
    assert back_kfs0 >= 4  # without reuse the way back makes its own keyframes
    assert fe1.stats["keyframe_reuses"] >= 3
    assert len(tr1.kf_ids) <= out_kfs + 2  # with reuse it makes (almost) none
    assert len(fe1.graph) == len(tr1.kf_ids)  # going back over a chain: every switch was already an edge
    revisits = [r for r in res1 if r.reason.startswith("revisited keyframe")]
    assert revisits and all(r.kf_id in tr1.kf_ids and r.status == "tracked" for r in revisits)
    # Return frames tracked against an out-leg keyframe: their poses come from that keyframe after optimisation.
    assert ate1 < max(1.2 * ate0, ate0 + 0.002), (ate0, ate1)
    print(f'ATE without / with reuse: {ate0 * 1000:.1f} / {ate1 * 1000:.1f} mm')
    assert ate1 < 0.03


def test_reuse_needs_verified_overlap(out_and_back):
    # Candidates are chosen by pose but must be verified by matching: with an impossible inlier bar none is reused.
    fe = Frontend(create_matcher("sift", **VO_MATCHER_DEFAULTS["sift"]), FrontendConfig(reloc_min_inliers=10**6))
    drive(fe, out_and_back)
    assert fe.stats["keyframe_reuses"] == 0


def test_disagreement_is_measured_against_the_keyframe_policy_bounds():
    """The position difference as a fraction of kf_translation_ratio x the old keyframe's median depth; a rotation
    difference alone does not count (the loop factor corrects rotation drift)."""
    from types import SimpleNamespace

    import cv2

    from dm_vo.tracking.reuse import KeyframeReuse

    def rotation_about_axis(axis, angle):
        return cv2.Rodrigues(np.asarray(axis, float) * angle)[0]

    cfg = FrontendConfig(kf_translation_ratio=0.1, kf_rotation_deg=10.0)
    old_pose = make_pose(np.eye(3), np.array([1.0, 2.0, 3.0]))
    stub = SimpleNamespace(cfg=cfg, graph=SimpleNamespace(pose=lambda kid: old_pose),
                           memory=SimpleNamespace(info={7: SimpleNamespace(median_depth=4.0)}))
    stub._translation_fraction = lambda t, kid: KeyframeReuse._translation_fraction(stub, t, kid)
    old = SimpleNamespace(id=7, median_depth=1.0)
    T_kc = make_pose(rotation_about_axis([0, 1, 0], np.deg2rad(2.0)), np.array([0.0, 0.0, 0.5]))
    through_old = old_pose @ T_kc
    agree = KeyframeReuse.disagreement(stub, old, SimpleNamespace(T_kc=T_kc), through_old)
    assert agree == pytest.approx(0.0, abs=1e-9)
    shifted = through_old @ make_pose(np.eye(3), np.array([0.2, 0.0, 0.0]))  # 0.2 of a 0.4 bound
    assert KeyframeReuse.disagreement(stub, old, SimpleNamespace(T_kc=T_kc), shifted) == pytest.approx(0.5)
    turned = through_old @ make_pose(rotation_about_axis([0, 0, 1], np.deg2rad(8.0)), np.zeros(3))
    assert KeyframeReuse.disagreement(stub, old, SimpleNamespace(T_kc=T_kc), turned) == pytest.approx(0.0, abs=1e-9)


def test_monocular_reuse_only_where_the_two_poses_agree(out_and_back, monkeypatch):
    """Monocular, the same revisits: every reuse taken passes ``mono_reuse_agreement``; 0 turns reuse off."""
    import dm_vo.tracking.reuse as reuse_module

    seen: list[float] = []
    measure = reuse_module.KeyframeReuse.disagreement
    monkeypatch.setattr(reuse_module.KeyframeReuse, "disagreement",
                        lambda self, old, r, pose: seen.append(measure(self, old, r, pose)) or seen[-1])

    def run(agreement: float) -> Frontend:
        seen.clear()
        fe = Frontend(create_matcher("sift", **VO_MATCHER_DEFAULTS["sift"]),
                      FrontendConfig(use_depth=False, mono_reuse_agreement=agreement))
        tr = drive(fe, out_and_back)
        assert fe.mono and len(tr.poses) == len(out_and_back)
        return fe

    fe = run(1e9)  # no bound: measured 3 reuses, disagreements 0.09 / 0.41 / 0.47
    assert fe.stats["keyframe_reuses"] >= 2 and fe.stats["reuses_refused"] == 0
    fe = run(0.25)  # measured: 1 taken (0.09), 3 refused (0.41, 0.29, 0.28)
    assert fe.stats["reuses_refused"] >= 1 and fe.stats["keyframe_reuses"] >= 1
    assert sum(d <= 0.25 for d in seen) >= fe.stats["keyframe_reuses"]
    assert sum(d > 0.25 for d in seen) == fe.stats["reuses_refused"]
    fe = run(0.0)
    assert fe.stats["keyframe_reuses"] == 0 and not seen
