"""ATE / RPE with evo semantics: generated trajectories with known answers, and evo 1.38.1 reference values."""

from __future__ import annotations

import io
import json
import zipfile

import numpy as np
import pytest

from dm_vo.errors import DmVoError
from dm_vo.eval import trajectory_metrics as tm
from dm_vo.geometry.transforms import make_pose
from dm_vo.trajectory_io import Trajectory, read_trajectory


def _rot(axis, ang):
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(np.asarray(axis, float) / np.linalg.norm(axis) * ang).as_matrix()


def _spiral(n=200, seed=0) -> Trajectory:
    t = np.arange(n) / 30.0
    poses = []
    for k, s in enumerate(t):
        p = np.array([np.cos(s), np.sin(1.3 * s), 0.2 * s])
        poses.append(make_pose(_rot([0.1, 1.0, 0.3], 0.5 * s), p))
    return Trajectory(t + 1.5e9, np.stack(poses))


def _transform(tr: Trajectory, R, t, s=1.0) -> Trajectory:
    return tm.apply_sim3(tr, R, t, s)


def test_statistics_definitions():
    e = np.array([1.0, 2.0, 4.0, 3.0])
    st = tm.statistics(e)
    assert st["rmse"] == pytest.approx(np.sqrt(30 / 4))
    assert st["sse"] == pytest.approx(30.0)
    assert st["median"] == pytest.approx(2.5)
    assert st["std"] == pytest.approx(np.std(e))  # population std, as evo
    assert (st["min"], st["max"], st["mean"]) == (1.0, 4.0, 2.5)


def test_se3_alignment_recovers_known_transform():
    gt = _spiral()
    R, t = _rot([1, 2, 3], 0.7), np.array([3.0, -1.0, 2.0])
    est = _transform(gt, R, t)  # estimate lives in another frame, no noise
    res = tm.evaluate_ape(gt, est, "se3")
    assert res.stats["rmse"] < 1e-9
    # the alignment maps est back onto gt: its rotation is R^T
    np.testing.assert_allclose(res.alignment[:3, :3], R.T, atol=1e-9)
    unaligned = tm.evaluate_ape(gt, est, "none")
    assert unaligned.stats["rmse"] > 1.0


def test_sim3_alignment_recovers_scale_and_noise_level():
    rng = np.random.default_rng(1)
    gt = _spiral(400)
    noisy = Trajectory(gt.timestamps.copy(), gt.poses.copy())
    sigma = 0.01
    noisy.poses[:, :3, 3] += rng.normal(scale=sigma, size=(len(gt), 3))
    est = _transform(noisy, _rot([0, 0, 1], 1.0), np.array([1.0, 2.0, 3.0]), s=0.25)
    se3 = tm.evaluate_ape(gt, est, "se3")
    sim3 = tm.evaluate_ape(gt, est, "sim3")
    assert sim3.scale == pytest.approx(4.0, rel=0.01)
    # rmse of 3-D isotropic noise is sigma*sqrt(3)
    assert sim3.stats["rmse"] == pytest.approx(sigma * np.sqrt(3), rel=0.1)
    assert se3.stats["rmse"] > 10 * sim3.stats["rmse"]


def test_association_with_offset_jitter_and_unmatched():
    gt = _spiral(100)
    rng = np.random.default_rng(2)
    est = Trajectory(gt.timestamps[::2] + 0.517 + rng.uniform(-0.004, 0.004, 50), gt.poses[::2].copy())
    ref_a, est_a = tm.associate(gt, est, max_diff=0.01, offset=-0.517)
    assert len(ref_a) == len(est_a) == 50
    np.testing.assert_allclose(ref_a.poses, est_a.poses)
    with pytest.raises(DmVoError, match="no matching timestamps"):
        tm.associate(gt, est, max_diff=0.01)
    # a pose with no partner within max_diff is dropped
    est2 = Trajectory(np.r_[gt.timestamps[:10], gt.timestamps[-1] + 5.0], np.concatenate([gt.poses[:10], gt.poses[:1]]))
    r2, e2 = tm.associate(gt, est2)
    assert len(r2) == 10


def test_rpe_frames_and_metres_known_drift():
    gt = _spiral(120)
    # estimate = gt with a constant per-frame translation drift along world x (0.001 per frame)
    est = Trajectory(gt.timestamps.copy(), gt.poses.copy())
    est.poses[:, 0, 3] += 0.001 * np.arange(len(gt))
    res = tm.evaluate_rpe(gt, est, 1, "frames")
    assert len(res.errors) == len(gt) - 1
    np.testing.assert_allclose(res.errors, 0.001, rtol=1e-6)
    res5 = tm.evaluate_rpe(gt, est, 5, "frames")
    assert res5.pairs[:2] == [(0, 5), (5, 10)]
    np.testing.assert_allclose(res5.errors, 0.005, rtol=1e-6)
    allp = tm.evaluate_rpe(gt, est, 5, "frames", all_pairs=True)
    assert len(allp.errors) == len(gt) - 5
    rot = tm.evaluate_rpe(gt, gt, 1, "frames", relation="angle_deg")
    assert rot.stats["max"] < 1e-6


def test_rpe_metre_pairs_start_at_zero():
    # positions on a line, 0.1 m apart: a 0.5 m delta gives pairs (0,5), (5,10), ...
    poses = np.stack([make_pose(np.eye(3), [0.1 * i, 0, 0]) for i in range(21)])
    pairs = tm.rpe_pairs(poses, 0.45, "m")
    assert pairs == [(0, 5), (5, 10), (10, 15), (15, 20)]
    with pytest.raises(DmVoError, match="no pose pairs"):
        tm.rpe_pairs(poses, 100.0, "m")


def test_degenerate_alignment_is_a_user_error():
    poses = np.stack([make_pose(np.eye(3), [0, 0, 0]) for _ in range(5)])
    tr = Trajectory(np.arange(5.0), poses)
    with pytest.raises(DmVoError, match="degenerate"):
        tm.evaluate_ape(tr, tr, "se3")


# ---------------------------------------------------------------------------------------------------------------
# evo 1.38.1 reference (real data)

def _reference_cases(root):
    txt = (root / "reference_results_evo-1.38.1" / "summary.txt").read_text()
    cases = []
    for block in txt.split("### ")[1:]:
        lines = block.strip().splitlines()
        printed = {}
        for ln in lines[2:]:
            parts = ln.split()
            if len(parts) == 2 and parts[0] in ("max", "mean", "median", "min", "rmse", "sse", "std"):
                printed[parts[0]] = float(parts[1])
        cases.append((lines[0], lines[1].lstrip("$ ").split(), printed))
    return cases


def _run_evo_command(root, argv):
    """Map an evo_ape / evo_rpe command line onto our API (only the options summary.txt uses)."""
    tool, fmt, gt_name, est_name, *rest = argv
    align = "sim3" if "-as" in rest else ("se3" if "-a" in rest else "none")
    relation = rest[rest.index("-r") + 1] if "-r" in rest else "trans"
    gt = read_trajectory(root / gt_name, fmt)
    est = read_trajectory(root / est_name, "kitti" if fmt == "kitti" else "tum")
    sync = fmt != "kitti"
    if tool == "evo_ape":
        return tm.evaluate_ape(gt, est, align, relation, sync=sync)
    delta = float(rest[rest.index("--delta") + 1])
    unit = {"f": "frames", "m": "m"}[rest[rest.index("--delta_unit") + 1]]
    return tm.evaluate_rpe(gt, est, delta, unit, align, relation, sync=sync)


@pytest.mark.data
def test_reproduces_evo_reference(shared_data):
    root = shared_data / "evo_reference"
    ref_dir = root / "reference_results_evo-1.38.1"
    counts = {ln.split()[0]: int(ln.split()[1].split("=")[1])
              for ln in (ref_dir / "pair_counts.txt").read_text().splitlines() if ln.strip()}
    cases = _reference_cases(root)
    assert len(cases) == 12
    for name, argv, printed in cases:
        res = _run_evo_command(root, argv)
        assert len(res.errors) == counts[name], name
        with zipfile.ZipFile(ref_dir / f"{name}.zip") as z:
            stats = json.loads(z.read("stats.json"))
            err = np.load(io.BytesIO(z.read("error_array.npy")))
        for k, v in stats.items():
            assert res.stats[k] == pytest.approx(v, rel=1e-6), (name, k)
        for k, v in printed.items():  # summary.txt prints 6 decimals
            assert abs(res.stats[k] - v) <= 5.1e-7 + 1e-6 * abs(v), (name, k)
        np.testing.assert_allclose(res.errors, err, rtol=1e-9, atol=1e-12, err_msg=name)


@pytest.mark.parametrize("sync", [True, False])
def test_nan_poses_are_dropped_not_an_svd_failure(sync):
    ref = _spiral(60)
    R, t = _rot([0, 0, 1], 0.3), np.array([0.5, -0.2, 0.1])
    est = _transform(ref, R, t)
    clean = tm.evaluate_ape(ref, est, "se3", sync=sync)
    poses = est.poses.copy()
    poses[7, 0, 3] = np.nan  # one NaN coordinate (issue #16: LinAlgError "SVD did not converge")
    poses[20, 1, 1] = np.inf
    res = tm.evaluate_ape(ref, Trajectory(est.timestamps, poses), "se3", sync=sync)
    assert res.info["dropped_nonfinite"] == {"ref": 0, "est": 2} and len(res.errors) == len(clean.errors) - 2
    assert res.stats["rmse"] == pytest.approx(0.0, abs=1e-9)
    rpe = tm.evaluate_rpe(ref, Trajectory(est.timestamps, poses), 1, "frames", "se3", sync=sync)
    assert rpe.info["dropped_nonfinite"]["est"] == 2 and np.isfinite(rpe.errors).all()


def test_all_nan_trajectory_and_nan_positions_are_user_errors():
    ref = _spiral(10)
    bad = Trajectory(ref.timestamps, np.full_like(ref.poses, np.nan))
    with pytest.raises(DmVoError, match="every estimated pose holds NaN"):
        tm.evaluate_ape(ref, bad)
    with pytest.raises(DmVoError, match="NaN or inf"):
        tm.umeyama(np.array([[0, 0, 0], [1, 0, np.nan], [0, 1, 0.0]]), np.eye(3))
