"""dm_vo.tracking.smoothing: the constant-velocity motion prior over the final frames."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dm_vo.tracking.smoothing import SmoothingConfig, chains, smooth_poses

RATE = 30.0


def _path(n: int, jolt_at: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Timestamps [n] and [n,4,4] poses of a hand-held-like path (1 m scene depth): smooth sinusoids, and with
    ``jolt_at`` a velocity that turns by 0.4 m/s within one frame there."""
    t = np.arange(n) / RATE
    P = np.stack([0.3 * np.sin(0.9 * t), 0.1 * np.sin(1.7 * t + 0.5), 0.2 * t], axis=1)
    if jolt_at is not None:
        P[jolt_at:, 0] += 0.4 * (t[jolt_at:] - t[jolt_at])
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, :3] = Rotation.from_rotvec(np.stack([0.2 * np.sin(t), 0.3 * t, 0 * t], 1)).as_matrix()
    poses[:, :3, 3] = P
    return t, poses


def _noisy(poses: np.ndarray, sigma: float, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    out = poses.copy()
    out[:, :3, 3] += rng.normal(0.0, sigma, (len(poses), 3))
    return out


def _rms(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((a[:, :3, 3] - b[:, :3, 3]) ** 2, axis=1))))


def test_white_position_noise_is_mostly_removed():
    t, truth = _path(240)
    meas = _noisy(truth, 0.003, seed=0)
    out = smooth_poses(t, meas, np.zeros(len(t)), 1.0, SmoothingConfig())
    assert _rms(out, truth) < 0.5 * _rms(meas, truth)
    # attitudes are measured, not invented: they stay where they were
    dR = np.einsum("nji,njk->nik", out[:, :3, :3], meas[:, :3, :3])
    assert Rotation.from_matrix(dR).magnitude().max() < np.deg2rad(0.5)


def test_a_jolt_survives_the_robust_motion_prior():
    """The Huber kernel on the motion factors lets a sudden velocity change through; a Gaussian prior smears it."""
    t, truth = _path(120, jolt_at=60)
    meas = _noisy(truth, 0.001, seed=1)
    robust = smooth_poses(t, meas, np.zeros(len(t)), 1.0, SmoothingConfig())
    gauss = smooth_poses(t, meas, np.zeros(len(t)), 1.0, SmoothingConfig(motion_kernel_k=0.0, accel_sigma=0.05))
    near = slice(50, 70)
    assert _rms(robust[near], truth[near]) < _rms(gauss[near], truth[near])
    assert _rms(robust, truth) < _rms(meas, truth)


def test_the_smoother_is_free_of_the_map_unit():
    """A monocular map in other units is smoothed the same way: positions and scene depth scaled together."""
    t, truth = _path(90)
    meas = _noisy(truth, 0.003, seed=2)
    a = smooth_poses(t, meas, np.zeros(len(t)), 1.0)
    scaled = meas.copy()
    scaled[:, :3, 3] *= 7.0
    b = smooth_poses(t, scaled, np.zeros(len(t)), 7.0, SmoothingConfig())
    np.testing.assert_allclose(b[:, :3, 3], 7.0 * a[:, :3, 3], atol=1e-6)


def test_segments_and_gaps_are_not_joined():
    t, truth = _path(60)
    meas = truth.copy()
    meas[30:, :3, 3] += [0.5, 0.0, 0.0]  # a second segment, placed anywhere
    seg = np.r_[np.zeros(30), np.ones(30)]
    out = smooth_poses(t, meas, seg, 1.0, SmoothingConfig())
    np.testing.assert_allclose(out[:, :3, 3], meas[:, :3, 3], atol=1e-3)  # each half is smooth already
    joined = smooth_poses(t, meas, np.zeros(60), 1.0, SmoothingConfig())
    assert np.abs(joined[:, :3, 3] - meas[:, :3, 3]).max() > 1e-2  # one chain would pull the halves together
    gap_t = np.r_[t[:30], t[30:] + 2.0]
    assert [len(c) for c in chains(gap_t, np.zeros(60), 0.5)] == [30, 30]
    assert [len(c) for c in chains(t, seg, 0.5)] == [30, 30]


def test_disabled_short_chains_and_no_depth_change_nothing():
    t, truth = _path(10)
    meas = _noisy(truth, 0.003, seed=3)
    np.testing.assert_array_equal(smooth_poses(t[:2], meas[:2], np.zeros(2), 1.0), meas[:2])
    np.testing.assert_array_equal(smooth_poses(t, meas, np.zeros(10), float("nan")), meas)
    from dm_vo.tracking.keyframes import KeyframeInfo
    from dm_vo.tracking.results import VOTrajectory
    from dm_vo.tracking.smoothing import smooth_trajectory

    traj = VOTrajectory(list(range(10)), t, meas, [0], t[:1], meas[:1], [None] * 10)
    kfs = {0: KeyframeInfo(0, 0, None, 1.0), 1: KeyframeInfo(0, 6, None, 1.0)}
    kf_of = np.r_[np.zeros(6), np.ones(4)].astype(np.int64)
    off = smooth_trajectory(traj, kfs, kf_of, replace(SmoothingConfig(), enabled=False))
    assert off is traj and off.unsmoothed_poses is None
    on = smooth_trajectory(traj, kfs, kf_of, SmoothingConfig())
    assert on.unsmoothed_poses is meas and not np.array_equal(on.poses, meas)
    # the keyframes' frames keep the pose graph's poses (trajectory.tum agrees with keyframes.tum there)
    np.testing.assert_array_equal(on.poses[[0, 6]], meas[[0, 6]])


def test_a_solver_failure_keeps_the_trajectory_and_says_so(monkeypatch):
    import dm_vo.tracking.smoothing as sm
    from dm_vo.tracking.keyframes import KeyframeInfo
    from dm_vo.tracking.results import VOTrajectory

    class Failing:
        def __init__(self, *args):
            pass

        def optimize(self):
            raise RuntimeError("Indeterminant linear system")

    monkeypatch.setattr(sm.gtsam, "LevenbergMarquardtOptimizer", Failing)
    t, truth = _path(10)
    meas = _noisy(truth, 0.003, seed=4)
    assert sm.smooth_poses(t, meas, np.zeros(10), 1.0) is None
    traj = VOTrajectory(list(range(10)), t, meas, [0], t[:1], meas[:1], [None] * 10)
    said: list[str] = []
    out = sm.smooth_trajectory(traj, {0: KeyframeInfo(0, 0, None, 1.0)}, np.zeros(10, np.int64), SmoothingConfig(),
                               said.append)
    assert out is traj and out.unsmoothed_poses is None  # summary.json: smoothing.enabled false
    assert len(said) == 1 and "not smoothed" in said[0]


def test_smoothing_settings_are_checked():
    from dm_vo.errors import DmVoError
    from dm_vo.vo_runner import load_vo_config

    cfg = load_vo_config(overrides={"smoothing": {"enabled": False, "accel_sigma": 0.5}})
    assert cfg.smoothing.enabled is False and cfg.smoothing.accel_sigma == 0.5
    with pytest.raises(DmVoError, match="accel_sigma"):
        load_vo_config(overrides={"smoothing": {"accel_sigma": -1.0}})
    with pytest.raises(DmVoError, match="min_chain"):
        load_vo_config(overrides={"smoothing": {"min_chain": 1}})


def test_a_run_reports_both_and_keeps_its_keyframes(tmp_path):
    """End to end: the prior lowers the ATE; the summary has the ATE before it; the keyframes (graph, map) are the
    same either way; trajectory.tum agrees with keyframes.tum at keyframes."""
    import json

    from dm_vo.synth.generate import generate_sequence
    from dm_vo.trajectory_io import read_tum
    from dm_vo.vo_runner import run_sequence

    frames = generate_sequence(40, size=(256, 192), seed=2)
    out = {}
    for on in (True, False):
        d = tmp_path / str(on)
        cfg = {"smoothing": {"enabled": on}, "rerun": {"enabled": False}, "local_ba": {"rgbd": False}}
        run_sequence(frames, d, matcher="sift", config=cfg, progress=False)
        out[on] = (json.loads((d / "summary.json").read_text()), read_tum(d / "trajectory.tum"),
                   read_tum(d / "keyframes.tum"))
    (s_on, t_on, k_on), (s_off, t_off, k_off) = out[True], out[False]
    assert s_on["smoothing"] == {"enabled": True} and s_off["smoothing"] == {"enabled": False}
    assert s_on["ate"]["rmse_unsmoothed"] == pytest.approx(s_off["ate"]["rmse"], rel=1e-9)
    assert "rmse_unsmoothed" not in s_off["ate"]
    np.testing.assert_allclose(k_on.poses, k_off.poses, atol=1e-12)
    at_kf = np.isin(t_on.timestamps, k_on.timestamps)
    np.testing.assert_allclose(t_on.poses[at_kf], k_on.poses, atol=1e-6)
    moved = np.linalg.norm(t_on.positions - t_off.positions, axis=1)
    assert moved[~at_kf].max() > 1e-6 and moved.max() < 0.03  # smoothed, by millimetres
    assert s_on["ate"]["rmse"] < 0.8 * s_off["ate"]["rmse"]  # and better (6.3 -> 4.0 mm; 3.3 -> 2.6 with the BA)
