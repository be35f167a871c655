"""dm_vo.tracking.local_ba_hook: sparse keyframe structure handed to the window and replaced by the refined landmarks,
and the frames tracked against it rescaled with it (monocular); RGB-D tracking frames fused with their depth ICP;
monocular runs solve the wider mono_window."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from dm_vo.geometry.scale import SparseDepth
from dm_vo.local_ba import LocalBAConfig
from dm_vo.tracking.gate import sharpness
from dm_vo.tracking.local_ba_hook import BlurSigma, LocalBAHook, merge_sparse


def test_merge_sparse_takes_refined_points_and_rescales_the_rest():
    rng = np.random.default_rng(0)
    uv = rng.uniform(0, 300, (40, 2))
    z = rng.uniform(1.0, 3.0, 40)
    old = SparseDepth(uv, z)
    refined_uv = uv[:20] + 0.3  # observations a fraction of a pixel away
    merged, ratio = merge_sparse(old, refined_uv, 1.25 * z[:20], radius=1.5)
    assert abs(ratio - 1.25) < 1e-12
    assert len(merged) == 40  # 20 refined + the 20 not refined
    np.testing.assert_allclose(merged.lookup(uv[20:], 0.01), 1.25 * z[20:])  # the others follow the same scale
    np.testing.assert_allclose(merged.lookup(refined_uv, 0.01), 1.25 * z[:20])
    _, r_none = merge_sparse(old, rng.uniform(1000, 1100, (10, 2)), np.ones(10), radius=1.5)
    assert r_none == 1.0  # nothing in common: no rescale


def test_blur_sigma_widens_blurred_keyframes_against_the_recent_median():
    import cv2

    rng = np.random.default_rng(0)
    sharp = cv2.GaussianBlur(rng.uniform(0, 255, (120, 160)).astype(np.float32), (0, 0), 1.0).astype(np.uint8)
    blurred = cv2.blur(sharp, (9, 1))  # horizontal motion blur
    assert sharpness(blurred) < 0.5 * sharpness(sharp)
    assert sharpness(np.dstack([sharp] * 3)) == pytest.approx(sharpness(sharp), rel=1e-3)  # BGR: its grey image
    b = BlurSigma(power=1.0, max_scale=4.0)
    assert [b.sigma_scale(sharp) for _ in range(3)] == [1.0, 1.0, 1.0]
    s = b.sigma_scale(blurred)
    assert 1.5 < s <= 4.0
    assert s == pytest.approx(min(4.0, sharpness(sharp) / sharpness(blurred)))  # median of 3 sharp + 1 blurred
    assert BlurSigma(power=1.0, max_scale=1.2).sigma_scale(sharp) == 1.0
    tight = BlurSigma(power=1.0, max_scale=1.2)
    tight.sigma_scale(sharp), tight.sigma_scale(sharp)
    assert tight.sigma_scale(blurred) == 1.2  # clipped
    off = BlurSigma(power=0.0, max_scale=4.0)
    assert off.sigma_scale(sharp) == off.sigma_scale(blurred) == 1.0


def _mono_run(rescale: bool) -> tuple[np.ndarray, list[tuple[int, dict[int, float]]], dict]:
    """A monocular SIFT run's frame records, per BA solve (rows stored before it, the ratios it reported), and the
    keyframe links (keyframe -> its reference, its pose there as tracked)."""
    from dm_vo.matchers import create_matcher
    from dm_vo.synth.generate import generate_sequence
    from dm_vo.tracking.frontend import Frontend, drive

    frames = [replace(f, depth=None) for f in generate_sequence(30, size=(192, 144), seed=1, speed=1.0,
                                                                 textures="procedural")]
    fe = Frontend(create_matcher("sift", contrast_threshold=0.01), local_ba=LocalBAConfig(rescale_frames=rescale))
    reported: list[tuple[int, dict[int, float]]] = []
    original = LocalBAHook.refine

    def spy(self, cached):
        out = original(self, cached)
        reported.append((len(fe._records), dict(out)))
        return out

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(LocalBAHook, "refine", spy)
        drive(fe, frames)
    assert fe.mono and fe.stats["local_ba_runs"] > 0
    return fe._records.rows(), reported, fe.adder.links


def test_frames_tracked_against_a_refined_keyframe_take_its_depth_ratio():
    """``rescale_frames``: a monocular frame's translation is in units of its keyframe's structure, so when the
    BA rescales that structure the frames already tracked against it are rescaled by the same ratio; nothing else
    changes (the same run otherwise)."""
    off, rep_off, links_off = _mono_run(False)
    on, rep_on, links_on = _mono_run(True)
    assert all(not r for _, r in rep_off) and any(r for _, r in rep_on)
    np.testing.assert_array_equal(on["kf_id"], off["kf_id"])
    np.testing.assert_allclose(on["T_kc"][:, :, :3], off["T_kc"][:, :, :3])
    expect = np.ones(len(on))
    for n_rows, ratios in rep_on:  # a solve rescales the rows stored before it
        for kf_id, ratio in ratios.items():
            expect[:n_rows][on["kf_id"][:n_rows] == kf_id] *= ratio
    assert np.abs(expect - 1.0).max() > 1e-3  # some keyframe's scale did move
    t_on, t_off = on["T_kc"][:, :, 3], off["T_kc"][:, :, 3]
    moved = np.linalg.norm(t_off, axis=1) > 1e-9
    np.testing.assert_allclose(t_on[moved], expect[moved, None] * t_off[moved], rtol=1e-9, atol=1e-12)
    # a keyframe's pose as tracked in its reference is in the reference's units too: rescaled with its frames
    for new_id, (ref_id, T_on) in links_on.items():
        created = int(np.flatnonzero(on["kf_id"] == new_id)[0])  # the keyframe's own row
        factor = np.prod([r[ref_id] for n, r in rep_on if n > created and ref_id in r])
        np.testing.assert_allclose(T_on[:3, 3], factor * links_off[new_id][1][:3, 3], rtol=1e-9, atol=1e-12)


def test_rgbd_tracking_frames_fuse_their_depth_icp_and_the_ate_drops():
    """The same 40 synthetic RGB-D frames with ``track_icp`` off and on: the local-map poses of the tracking frames
    take their ICP against the keyframe where the two agree (rendered depth: almost always)."""
    from dm_vo.eval.trajectory_metrics import evaluate_ape
    from dm_vo.matchers import create_matcher
    from dm_vo.synth.generate import generate_sequence
    from dm_vo.tracking.frontend import Frontend, drive
    from dm_vo.trajectory_io import Trajectory

    frames = generate_sequence(40, size=(192, 144), seed=3, speed=1.0, textures="procedural")
    ate = {}
    for on in (False, True):
        fe = Frontend(create_matcher("sift", contrast_threshold=0.01), local_ba=LocalBAConfig(track_icp=on))
        tr = drive(fe, frames)
        assert len(tr.poses) == len(frames)
        ref = Trajectory(tr.timestamps, np.stack(tr.gt_poses))
        ate[on] = evaluate_ape(ref, Trajectory(tr.timestamps, tr.poses), align_mode="se3", sync=False).stats["rmse"]
        tracked = fe.stats["local_map_tracked"]
        assert tracked > 20
        if on:
            assert fe.stats["icp_track_fused"] > 0.6 * tracked and "tracking_icp" in fe.timings
        else:
            assert fe.stats["icp_track_tried"] == 0
    assert ate[True] < 0.9 * ate[False]  # measured 2.83 -> 2.32 mm


def test_exact_depth_of_a_single_plane_fuses_too():
    """Rendered, unquantised depth of one plane (the bench's scene): the ICP constrains three directions with an
    information its variance floor keeps invertible, so the fused solves succeed (before the floor every one
    failed) and the ATE drops."""
    from dm_vo.eval.trajectory_metrics import evaluate_ape
    from dm_vo.matchers import create_matcher
    from dm_vo.synth.plane_source import PlaneSource
    from dm_vo.tracking.frontend import Frontend, drive
    from dm_vo.trajectory_io import Trajectory

    frames = list(PlaneSource(50, size=(192, 144)))
    ate = {}
    for on in (False, True):
        fe = Frontend(create_matcher("sift", contrast_threshold=0.01), local_ba=LocalBAConfig(track_icp=on))
        tr = drive(fe, frames)
        ref = Trajectory(tr.timestamps, np.stack(tr.gt_poses))
        ate[on] = evaluate_ape(ref, Trajectory(tr.timestamps, tr.poses), align_mode="se3", sync=False).stats["rmse"]
        if on:
            assert fe.stats["icp_track_fused"] > 0.8 * fe.stats["local_map_tracked"] > 10
    assert ate[True] < 0.8 * ate[False]  # measured 0.47 -> 0.32 mm


def test_monocular_keyframes_hand_their_current_structure_to_the_ba():
    """With ``structure_init`` the window reads each monocular keyframe's sparse structure at every solve: most of
    a solve's observations find their keyframe's depth there."""
    from dm_vo.local_ba import LocalBA
    from dm_vo.matchers import create_matcher
    from dm_vo.synth.generate import generate_sequence
    from dm_vo.tracking.frontend import Frontend, drive

    frames = [replace(f, depth=None) for f in generate_sequence(30, size=(192, 144), seed=1, speed=1.0,
                                                                 textures="procedural")]
    fe = Frontend(create_matcher("sift", contrast_threshold=0.01), local_ba=LocalBAConfig(structure_init=True))
    found: list[float] = []
    original = LocalBA._structure_depth

    def spy(self, img, uv):
        zs = original(self, img, uv)
        found.append(float(np.mean(zs > 0)))
        return zs

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(LocalBA, "_structure_depth", spy)
        drive(fe, frames)
    assert fe.stats["local_ba_runs"] > 0 and len(found) >= fe.stats["local_ba_runs"]
    assert np.median(found) > 0.5


@pytest.mark.parametrize("mono, mono_window, expected", [(True, 40, 40), (False, 40, 8), (True, 0, 8), (None, 40, 8)])
def test_monocular_runs_solve_the_wider_mono_window(mono, mono_window, expected):
    from dm_vo.graph import PoseGraph
    from dm_vo.tracking.config import FrontendConfig
    from dm_vo.tracking.timing import Timings

    hook = LocalBAHook(LocalBAConfig(window=8, mono_window=mono_window), FrontendConfig(), PoseGraph(), lambda: 500.0,
                       {}, Timings())
    hook.set_mode(mono)
    assert hook.ba.cfg.window == expected
