"""Local BA on a synthetic window: perturbed poses converge to ground truth, outliers do not move it, the monocular
gauge and scale stay fixed."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest

from dm_vo.geometry.rolling_shutter import row_offsets
from dm_vo.geometry.scale import SparseDepth
from dm_vo.geometry.transforms import invert_pose, make_pose
from dm_vo.local_ba import LocalBA, LocalBAConfig
from dm_vo.types import CameraVelocity, Intrinsics

W, H = 320, 240
INTR = Intrinsics(250.0, 250.0, 159.5, 119.5, W, H)
N_KF = 10


def gt_poses() -> list[np.ndarray]:
    """Cameras looking down +z, moving sideways and forward, rolling about the optical axis (so the depth of the
    two-plane scene below stays exact per pixel)."""
    return [make_pose(cv2.Rodrigues(np.array([0.0, 0.0, 0.03 * k]))[0], [0.1 * k - 0.45, 0.03 * np.sin(k), 0.03 * k])
            for k in range(N_KF)]


def plane_z(x: np.ndarray) -> np.ndarray:
    return np.where(x < 0.0, 1.5, 2.0)  # two planes: a step at x = 0


def scene(seed: int = 0, n: int = 1000) -> np.ndarray:
    """Points on the two planes, at least 3 cm apart (several pixels in every view, as a detector keeps them)."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1.2, 1.6, n)
    x = x[np.abs(x) > 0.05]
    y = rng.uniform(-0.8, 0.8, len(x))
    X = np.column_stack((x, y, plane_z(x)))
    keep = [0]
    for i in range(1, len(X)):
        if np.min(np.linalg.norm(X[keep, :2] - X[i, :2], axis=1)) > 0.03:
            keep.append(i)
    return X[keep]


def depth_map(T_wc: np.ndarray) -> np.ndarray:
    u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    ray_c = np.stack(((u - INTR.cx) / INTR.fx, (v - INTR.cy) / INTR.fy, np.ones_like(u)), -1)
    ray_w = ray_c @ T_wc[:3, :3].T  # rotation about z: ray_w[..., 2] == 1
    c = T_wc[:3, 3]
    x_near = c[0] + ray_w[..., 0] * (1.5 - c[2])
    return np.where(x_near < 0.0, 1.5 - c[2], 2.0 - c[2]).astype(np.float32)


def project(T_wc: np.ndarray, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    T = invert_pose(T_wc)
    Xc = X @ T[:3, :3].T + T[:3, 3]
    uv = np.column_stack((INTR.fx * Xc[:, 0] / Xc[:, 2] + INTR.cx, INTR.fy * Xc[:, 1] / Xc[:, 2] + INTR.cy))
    vis = (Xc[:, 2] > 0) & (uv[:, 0] > 2) & (uv[:, 0] < W - 3) & (uv[:, 1] > 2) & (uv[:, 1] < H - 3)
    # Occlusion: far-plane points behind the near plane's edge are not seen.
    D = depth_map(T_wc)
    ui, vi = np.clip(np.rint(uv[:, 0]), 0, W - 1).astype(int), np.clip(np.rint(uv[:, 1]), 0, H - 1).astype(int)
    vis &= np.abs(D[vi, ui] - Xc[:, 2]) < 0.1
    return uv, vis


def make_ba(gt, X, depth: bool, noise_px=0.05, outliers=0.0, seed=0, config=None) -> LocalBA:
    rng = np.random.default_rng(seed)
    ba = LocalBA(config or LocalBAConfig(window=8))
    proj = [project(T, X) for T in gt]
    for k in range(N_KF):
        ba.add_keyframe(k, INTR, depth_map(gt[k]) if depth else None)
        for d in (1, 2, 3):
            a = k - d
            if a < 0:
                continue
            vis = proj[a][1] & proj[k][1]
            ka = proj[a][0][vis] + rng.normal(0, noise_px, (vis.sum(), 2))
            kb = proj[k][0][vis] + rng.normal(0, noise_px, (vis.sum(), 2))
            bad = rng.random(len(kb)) < outliers
            kb[bad] = rng.uniform([5, 5], [W - 6, H - 6], (bad.sum(), 2))  # wrong matches anywhere in the image
            ba.add_pair(a, k, ka, kb)
    return ba


def perturbed(gt, seed=1, rot=0.01, trans=0.02, first=2) -> dict[int, np.ndarray]:
    rng = np.random.default_rng(seed)
    out = {k: gt[k].copy() for k in range(N_KF)}
    for k in range(first, N_KF):
        out[k] = gt[k] @ make_pose(cv2.Rodrigues(rng.normal(0, rot, 3))[0], rng.normal(0, trans, 3))
    return out


def max_err(res, gt) -> float:
    return max(float(np.linalg.norm(P[:3, 3] - gt[k][:3, 3])) for k, P in res.poses.items())


def max_rot_deg(res, gt) -> float:
    return max(float(np.degrees(np.linalg.norm(cv2.Rodrigues((invert_pose(gt[k]) @ P)[:3, :3])[0])))
               for k, P in res.poses.items())


@pytest.mark.parametrize("depth", [True, False], ids=["rgbd", "mono"])
def test_perturbed_window_converges_to_ground_truth(depth):
    gt, X = gt_poses(), scene()
    start = perturbed(gt)
    before = max(float(np.linalg.norm(start[k][:3, 3] - gt[k][:3, 3])) for k in range(2, N_KF))
    res = make_ba(gt, X, depth).optimize(start)
    assert res is not None
    assert sorted(res.poses) == list(range(2, N_KF))  # the window; keyframes 0, 1 see its landmarks: fixed
    assert res.fixed == [0, 1]
    assert before > 0.02
    assert max_err(res, gt) < 1e-3  # sub-millimetre
    assert max_rot_deg(res, gt) < 0.05  # from 0.6 deg
    assert res.rms_after_px < 0.2 < res.rms_before_px
    assert (res.stats["depth_observations"] > 0) == depth
    # Pose-graph edges: consecutive keyframes from the newest fixed one, relative poses of the solution.
    assert [e[:2] for e in res.edges] == [(1, 2)] + [(k, k + 1) for k in range(2, N_KF - 1)]
    for i, j, T, shared, md in res.edges:
        assert shared > 50 and 1.0 < md < 2.5
        np.testing.assert_allclose(T, invert_pose(gt[i]) @ gt[j], atol=2e-3)


@pytest.mark.parametrize("depth", [True, False], ids=["rgbd", "mono"])
def test_twenty_percent_outliers_move_it_less_than_a_millimetre(depth):
    gt, X = gt_poses(), scene()
    clean = make_ba(gt, X, depth, seed=3).optimize(perturbed(gt))
    dirty = make_ba(gt, X, depth, seed=3, outliers=0.2).optimize(perturbed(gt))
    assert dirty is not None and dirty.outliers > 0 and dirty.stats["refused_matches"] > 0
    moved = max(float(np.linalg.norm(dirty.poses[k][:3, 3] - clean.poses[k][:3, 3])) for k in clean.poses)
    assert moved < 1e-3
    assert max_err(dirty, gt) < 1e-3


def test_a_new_keyframe_with_only_short_tracks_keeps_its_share_of_the_landmarks():
    """Longest tracks first (the landmark bound) leaves a keyframe that sees only new points (two-view tracks) too
    few observations: it is left out of the solve (it used to be held fixed, 2.7 cm off, as the window's only fixed
    pose, and the window followed it). keyframe_landmarks tops it up, so it is refined."""
    gt, X, X_new = gt_poses(), scene(), scene(seed=5)
    new = gt[-1] @ make_pose(np.eye(3), [0.08, 0.0, 0.02])
    off = make_pose(cv2.Rodrigues(np.array([0.01, -0.01, 0.005]))[0], [0.02, -0.01, 0.015])
    out = {}
    for quota in (0, 100):
        ba = make_ba(gt, X, True, config=LocalBAConfig(window=N_KF + 1, max_landmarks=100, keyframe_landmarks=quota))
        ba.add_keyframe(N_KF, INTR, depth_map(new))
        (ua, va), (ub, vb) = project(gt[-1], X_new), project(new, X_new)
        ba.add_pair(N_KF - 1, N_KF, ua[va & vb], ub[va & vb])
        start = perturbed(gt)
        start[N_KF] = new @ off
        out[quota] = ba.optimize(start)
    starved = out[0]
    assert N_KF not in starved.poses and N_KF not in starved.fixed and not np.any(starved.obs_image == N_KF)
    assert max_err(starved, gt) < 1e-3
    res = out[100]
    assert np.count_nonzero(res.obs_image == N_KF) >= 60
    assert np.linalg.norm(res.poses[N_KF][:3, 3] - new[:3, 3]) < 1e-3  # from 2.7 cm
    assert max_err(res, gt + [new]) < 1e-3


def _window_with_one_noisy_keyframe(sigma_scale: float, seed: int, noisy: int = 5) -> tuple[float, float]:
    """Keyframe ``noisy``'s keypoints are placed with 1 px noise (a blurred image), the others with 0.05 px; returns
    the largest position error of the other optimised keyframes and that keyframe's own error."""
    gt, X = gt_poses(), scene()
    rng = np.random.default_rng(seed)
    ba = LocalBA(LocalBAConfig(window=8))
    proj = [project(T, X) for T in gt]
    for k in range(N_KF):
        ba.add_keyframe(k, INTR, None, sigma_scale if k == noisy else 1.0)
        for a in (k - 1, k - 2, k - 3):
            if a < 0:
                continue
            vis = proj[a][1] & proj[k][1]
            ka = proj[a][0][vis] + rng.normal(0, 1.0 if a == noisy else 0.05, (vis.sum(), 2))
            kb = proj[k][0][vis] + rng.normal(0, 1.0 if k == noisy else 0.05, (vis.sum(), 2))
            ba.add_pair(a, k, ka, kb)
    res = ba.optimize(perturbed(gt))
    others = max(float(np.linalg.norm(P[:3, 3] - gt[k][:3, 3])) for k, P in res.poses.items() if k != noisy)
    return others, float(np.linalg.norm(res.poses[noisy][:3, 3] - gt[noisy][:3, 3]))


def test_a_keyframes_sigma_scale_lowers_the_pull_of_its_observations():
    """A wider projection sigma on the noisy keyframe (what the blur sigma gives a blurred keyframe) leaves the
    other keyframes closer to the truth, and the noisy one no worse."""
    plain = [_window_with_one_noisy_keyframe(1.0, seed) for seed in range(3)]
    wide = [_window_with_one_noisy_keyframe(4.0, seed) for seed in range(3)]
    assert np.mean([w[0] for w in wide]) < 0.8 * np.mean([p[0] for p in plain])
    assert np.mean([w[1] for w in wide]) <= 1.05 * np.mean([p[1] for p in plain])


def test_monocular_gauge_and_scale_stay_fixed_without_context():
    """Only the window (no older keyframe): the first pose is fixed and its distance to the second held, so the
    scale of the map cannot change while the second keyframe's rotation and direction are refined."""
    gt, X = gt_poses(), scene()
    start = perturbed(gt, first=1)
    d01 = np.linalg.norm(start[1][:3, 3] - start[0][:3, 3])
    res = make_ba(gt, X, depth=False, config=LocalBAConfig(window=N_KF)).optimize(start)
    assert res.fixed == [0] and sorted(res.poses) == list(range(1, N_KF))
    assert abs(np.linalg.norm(res.poses[1][:3, 3] - gt[0][:3, 3]) / d01 - 1) < 1e-3  # the scale gauge (scale_sigma)
    # The solution is ground truth scaled about camera 0 by the start's d01 / true d01.
    s = d01 / np.linalg.norm(gt[1][:3, 3] - gt[0][:3, 3])
    c0 = gt[0][:3, 3]
    for k, P in res.poses.items():
        assert np.linalg.norm(P[:3, 3] - (c0 + s * (gt[k][:3, 3] - c0))) < 1e-3
    # A start scaled by 5 % (keyframes 2.., translations from camera 0) is pulled back to keyframe 1's scale.
    start = perturbed(gt, first=2)
    scaled = {k: P if k < 2 else make_pose(P[:3, :3], c0 + 1.05 * (P[:3, 3] - c0)) for k, P in start.items()}
    res2 = make_ba(gt, X, depth=False, config=LocalBAConfig(window=N_KF)).optimize(scaled)
    assert max_err(res2, gt) < 1e-3


def _window_with_structure(structure_init: bool, turn_only: bool = False, seed: int = 0):
    """Monocular keyframes that each know their sparse structure (the true depth of their keypoints): the
    two-plane window above, or (``turn_only``) six keyframes turning 1.7 deg apart about y with 1 mm between them,
    whose rays are too parallel to triangulate any landmark at 1.5-3 m."""
    rng = np.random.default_rng(seed)
    if turn_only:
        X = np.column_stack((rng.uniform(-2, 2, 600), rng.uniform(-1.5, 1.5, 600), rng.uniform(1.5, 3.0, 600)))
        poses = [make_pose(cv2.Rodrigues(np.array([0.0, 0.03 * k, 0.0]))[0], [0.001 * k, 0.0, 0.0]) for k in range(6)]
    else:
        X, poses = scene(), gt_poses()
    ba = LocalBA(LocalBAConfig(window=6 if turn_only else 8, structure_init=structure_init))
    kps = []
    for k, T_wc in enumerate(poses):
        T = invert_pose(T_wc)
        Xc = X @ T[:3, :3].T + T[:3, 3]
        uv = np.column_stack((INTR.fx * Xc[:, 0] / Xc[:, 2] + INTR.cx, INTR.fy * Xc[:, 1] / Xc[:, 2] + INTR.cy))
        vis = (uv[:, 0] > 2) & (uv[:, 0] < W - 3) & (uv[:, 1] > 2) & (uv[:, 1] < H - 3)
        if not turn_only:
            vis &= project(T_wc, X)[1]
        kp = uv + rng.normal(0, 0.05, uv.shape)
        ba.add_keyframe(k, INTR, None, structure=lambda sp=SparseDepth(kp[vis], Xc[vis, 2]): sp)
        kps.append((kp, vis))
        for a in (k - 1, k - 2, k - 3):
            if a >= 0:
                both = kps[a][1] & vis
                ba.add_pair(a, k, kps[a][0][both], kp[both])
    return ba, poses


def test_monocular_landmarks_start_from_the_keyframe_structure_and_keep_their_tracks(monkeypatch):
    """``structure_init``: the landmarks the window can triangulate start from the keyframes' own depth (the start
    candidates see it), the same landmarks are solved to the same sub-millimetre poses, and a window turning on the
    spot, whose tracks cannot be triangulated, still solves nothing (their depth would be free)."""
    import dm_vo.local_ba as lba

    seen: list[tuple[np.ndarray, np.ndarray | None]] = []
    original = lba.init_landmarks

    def spy(poses, img, xn, uvu, z, *args):
        seen.append((z.copy(), None if args[-1] is None else args[-1].copy()))
        return original(poses, img, xn, uvu, z, *args)

    monkeypatch.setattr(lba, "init_landmarks", spy)
    results = {}
    for on in (False, True):
        ba, gt = _window_with_structure(on)
        seen.clear()
        results[on] = ba.optimize(perturbed(gt))
        assert len(seen) == 1 and not np.any(seen[0][0] > 0)  # monocular: no metric depth
        z_start = seen[0][1]
        assert (z_start is not None and np.mean(z_start > 0) > 0.9) if on else z_start is None
    assert results[True].stats["landmarks"] == results[False].stats["landmarks"]
    assert max_err(results[True], gt_poses()) < 1e-3
    for on in (False, True):
        ba, poses = _window_with_structure(on, turn_only=True)
        assert ba.optimize({k: P for k, P in enumerate(poses)}) is None


def _rolling_projection(T_wc: np.ndarray, X: np.ndarray, intr: Intrinsics, vel: CameraVelocity) -> np.ndarray:
    """Pixels [N,2] of world points in a rolling-shutter image: row y is read s(y) after the timestamp by the camera
    at T_wc @ Exp(s (v, w)) (first order, as ``dm_vo.geometry.rolling_shutter`` models it); solved for the row by
    fixed-point iteration."""
    uv, _ = project(T_wc, X)
    for _ in range(8):
        s = row_offsets(uv, intr)
        out = np.zeros_like(uv)
        for n in range(len(X)):
            T = T_wc @ make_pose(cv2.Rodrigues(vel.w * s[n])[0], vel.v * s[n])
            out[n] = project(T, X[n : n + 1])[0][0]
        uv = out
    return uv


def test_rolling_shutter_observations_are_rectified_with_the_keyframes_velocity():
    """Monocular window seen through a 30 ms rolling shutter at 0.6 m/s and 30 deg/s: with each keyframe's velocity
    (``rolling_shutter: all``) the solve converges to ground truth; without it (``none``, the default, and ``rgbd``
    for keyframes without depth) the poses stay centimetres off."""
    gt, X = gt_poses(), scene(n=400)
    intr = replace(INTR, readout_s=0.03)
    vel = CameraVelocity(np.array([0.6, 0.0, 0.1]), np.radians([0.0, 30.0, 0.0]))
    uv = [_rolling_projection(T, X, intr, vel) for T in gt]
    vis = [project(T, X)[1] for T in gt]
    errs = {}
    for mode in ("all", "rgbd", "none"):
        ba = LocalBA(LocalBAConfig(window=8, rolling_shutter=mode))
        for k in range(N_KF):
            ba.add_keyframe(k, intr, None, velocity=lambda: vel)
            for a in range(max(0, k - 3), k):
                both = vis[a] & vis[k]
                ba.add_pair(a, k, uv[a][both], uv[k][both])
        res = ba.optimize(perturbed(gt))
        assert res is not None
        errs[mode] = max_err(res, gt)
    assert errs["all"] < 1e-3 and errs["none"] > 10 * errs["all"], errs  # measured 0.3 mm against 23 mm
    assert errs["rgbd"] == errs["none"]  # rgbd leaves keyframes without depth alone


@pytest.mark.parametrize("shrink, solves", [(2.5, 3), (5.0, 2)])
def test_gate_shrink_sets_the_number_of_solves_and_both_converge(shrink, solves, monkeypatch):
    gt, X = gt_poses(), scene()
    ba = make_ba(gt, X, depth=True, outliers=0.1, config=LocalBAConfig(window=8, gate_shrink=shrink))
    calls = []
    solve = ba._solve
    monkeypatch.setattr(ba, "_solve", lambda *a, **k: calls.append(1) or solve(*a, **k))
    res = ba.optimize(perturbed(gt))
    assert len(calls) == solves  # 15 -> 6 -> 3 px, or 15 -> 3 px
    assert max_err(res, gt) < 1e-3


def test_depth_icp_factors_place_keyframes_whose_matches_are_poor():
    """1 px keypoint noise (blurred frames) on the two-plane scene: the depth ICP of every matched pair pins the
    directions the planes constrain, the solve agrees with it and the pose-graph edges carry its information."""
    gt, X = gt_poses(), scene()
    errs = {}
    for icp in (False, True):
        ba = make_ba(gt, X, True, noise_px=1.0, seed=5, config=LocalBAConfig(window=8, icp=icp))
        res = ba.optimize(perturbed(gt))
        errs[icp] = max_err(res, gt), max_rot_deg(res, gt)
        assert (res.stats["icp_factors"] > 0) == icp
        assert (len(res.icp_information) > 0) == icp and res.stats["icp_consistent"] == len(res.icp_information)
    assert errs[True][0] < 0.7 * errs[False][0] and errs[True][1] <= errs[False][1]  # measured 1.11 -> 0.59 mm
    # A monocular window has no depth: no ICP, the same solve as without it.
    res = make_ba(gt, X, False, config=LocalBAConfig(window=8, icp=True)).optimize(perturbed(gt))
    assert res.stats["icp_factors"] == 0 and max_err(res, gt) < 1e-3


def test_an_icp_that_moves_far_from_the_start_is_not_used():
    gt, X = gt_poses(), scene()
    ba = make_ba(gt, X, True, config=LocalBAConfig(window=8, icp=True, icp_max_correction_m=0.001))
    res = ba.optimize(perturbed(gt, trans=0.02))  # starts 2 cm off: every correction is larger than 1 mm
    assert res.stats["icp_factors"] < 3 and ba.icp_used < 3


def test_window_state_is_bounded_and_old_pairs_forgotten():
    gt, X = gt_poses(), scene()
    ba = make_ba(gt, X, depth=True, config=LocalBAConfig(window=3))
    res = ba.optimize(perturbed(gt))
    assert res is not None and sorted(res.poses) == [7, 8, 9]
    assert all(p[0] >= 6 or p[1] >= 7 for p in ba._pairs)  # only pairs that touch the window remain
    assert set(ba._depth) <= set(range(4, N_KF)) and ba._order == [7, 8, 9]
    assert set(ba._sigma_scale) == set(ba._intr)  # the keyframes' sigma factors are forgotten with them


def test_bad_kernel_is_rejected():
    with pytest.raises(ValueError, match="kernel"):
        LocalBA(LocalBAConfig(kernel="tukey"))


def test_frontend_with_local_ba_lowers_the_ate_of_a_synthetic_sequence():
    """End to end: the same frames with BA off and on (RGB-D, 5 keyframes); BA edges enter the pose graph."""
    from dm_vo.eval.trajectory_metrics import evaluate_ape
    from dm_vo.tracking.frontend import Frontend, drive
    from dm_vo.matchers import create_matcher
    from dm_vo.synth.generate import generate_sequence
    from dm_vo.trajectory_io import Trajectory

    frames = generate_sequence(40, size=(192, 144), seed=3, speed=1.0, textures="procedural")
    out = {}
    for on in (False, True):
        fe = Frontend(create_matcher("sift", contrast_threshold=0.01), local_ba=LocalBAConfig(enabled=on, rgbd=False))
        tr = drive(fe, frames)
        assert len(tr.poses) == len(frames)
        ref = Trajectory(tr.timestamps, np.stack(tr.gt_poses))
        out[on] = evaluate_ape(ref, Trajectory(tr.timestamps, tr.poses), align_mode="se3", sync=False).stats["rmse"]
        assert (fe.stats["local_ba_runs"] > 0) == on and ("local_ba" in fe.timings) == on
        assert bool(fe.graph._ba) == on
        assert (fe.stats.get("local_map_tracked", 0) > 0) == on  # tracking frames against the window's landmarks
        assert (fe.stats.get("blurred_keyframes", 0) > 0) == on  # the bursts' blurred keyframes weigh less
    assert out[True] < 0.8 * out[False]  # measured: 7.0 mm -> 5.0 mm
    # The same frames without depth: a monocular run keeps sigma_px for every keyframe (blur sigma is RGB-D only).
    from dataclasses import replace

    fe = Frontend(create_matcher("sift", contrast_threshold=0.01), local_ba=LocalBAConfig(enabled=True))
    drive(fe, [replace(f, depth=None) for f in frames])
    assert fe.mono and fe.stats["local_ba_runs"] > 0 and fe.stats["blurred_keyframes"] == 0


def test_rectified_keyframes_lower_the_ate_of_a_rolling_shutter_rgbd_sequence():
    """End to end: a synthetic RGB-D sequence rendered row by row with a 30 ms readout, tracked with the frontend's
    rolling-shutter correction; the local BA's keyframe observations rectified (``rgbd``) or not (the default)."""
    from dm_vo.eval.trajectory_metrics import evaluate_ape
    from dm_vo.matchers import create_matcher
    from dm_vo.synth.generate import generate_sequence
    from dm_vo.tracking.frontend import Frontend, drive
    from dm_vo.trajectory_io import Trajectory

    frames = generate_sequence(40, size=(192, 144), seed=5, speed=1.0, textures="procedural", readout_s=0.03)
    ate = {}
    for mode in ("rgbd", "none"):
        fe = Frontend(create_matcher("sift", contrast_threshold=0.01), local_ba=LocalBAConfig(rolling_shutter=mode))
        tr = drive(fe, frames)
        assert len(tr.poses) == len(frames) and fe.stats["local_ba_runs"] > 0
        ref = Trajectory(tr.timestamps, np.stack(tr.gt_poses))
        ate[mode] = evaluate_ape(ref, Trajectory(tr.timestamps, tr.poses), align_mode="se3", sync=False).stats["rmse"]
    assert ate["rgbd"] < 0.85 * ate["none"], ate  # measured 16.4 mm -> 11.6 mm


def test_monocular_and_rgbd_runs_get_local_ba_by_default():
    """``local_ba.monocular`` / ``local_ba.rgbd`` (default true): both modes solve windows with ``enabled`` false;
    ``rgbd: false`` leaves the RGB-D run without (the mode is known at the first frame)."""
    from dataclasses import replace

    from dm_vo.matchers import create_matcher
    from dm_vo.synth.generate import generate_sequence
    from dm_vo.tracking.frontend import Frontend, drive

    frames = generate_sequence(30, size=(192, 144), seed=1, speed=1.0, textures="procedural")
    for mono in (True, False):
        for rgbd in (True, False):
            fe = Frontend(create_matcher("sift", contrast_threshold=0.01), local_ba=LocalBAConfig(rgbd=rgbd))
            tr = drive(fe, [replace(f, depth=None) for f in frames] if mono else frames)
            on = mono or rgbd
            assert len(tr.poses) > 20 and fe.mono == mono
            assert (fe.stats["local_ba_runs"] > 0) == on and (fe.local_ba is not None) == on
            assert ("local_ba" in fe.timings) == on


def test_monocular_default_is_off_for_a_detector_free_matcher_and_enabled_still_wins():
    """A matcher whose keypoints change per pair (``persistent_keypoints`` False, DeepMatcher with
    ``symmetric_anchor: false``) cannot make multi-view tracks, so only ``enabled`` turns the monocular BA on."""
    from dataclasses import replace

    from dm_vo.matchers import create_matcher
    from dm_vo.synth.generate import generate_sequence
    from dm_vo.tracking.frontend import Frontend, drive

    frames = [replace(f, depth=None) for f in generate_sequence(30, size=(192, 144), seed=1, speed=1.0,
                                                                 textures="procedural")]
    for enabled in (False, True):
        matcher = create_matcher("sift", contrast_threshold=0.01)
        matcher.persistent_keypoints = False  # stands in for a detector-free matcher
        fe = Frontend(matcher, local_ba=LocalBAConfig(enabled=enabled))
        tr = drive(fe, frames)
        assert len(tr.poses) > 20 and fe.mono
        assert (fe.stats["local_ba_runs"] > 0) == enabled


def test_pose_graph_ba_edges_replace_each_other_and_enter_the_final_batch():
    from dm_vo.graph import PoseGraph

    gt = gt_poses()[:5]
    rng = np.random.default_rng(0)
    g = PoseGraph()
    g.add_pose(0, gt[0])
    for k in range(1, 5):
        T = invert_pose(gt[k - 1]) @ gt[k] @ make_pose(cv2.Rodrigues(rng.normal(0, 0.01, 3))[0], rng.normal(0, 0.01, 3))
        g.add_pose(k, g.pose(k - 1) @ T)
        g.add_between(k - 1, k, T, 0.01, 0.01)
        g.update()
    err = lambda: max(np.linalg.norm(g.pose(k)[:3, 3] - gt[k][:3, 3]) for k in range(5))  # noqa: E731
    assert err() > 5e-3
    off = make_pose(np.eye(3), [0.05, 0, 0])
    wrong = [(k - 1, k, invert_pose(gt[k - 1]) @ gt[k] @ off, 1e-4, 1e-4) for k in range(1, 5)]
    g.set_local_ba_edges(wrong)
    assert err() > 0.1  # tight BA edges dominate the odometry
    g.set_local_ba_edges([(k - 1, k, invert_pose(gt[k - 1]) @ gt[k], 1e-4, 1e-4) for k in range(1, 5)])
    assert len(g._ba) == 4 and err() < 2e-3  # replaced, not averaged with the wrong ones
    g.optimize()
    assert err() < 2e-3  # the final batch keeps them
    # An information matrix (a depth ICP's) adds to an edge's sigmas: loose sigmas, exact information, exact poses.
    info = np.eye(6) * 1e10
    g.set_local_ba_edges([(k - 1, k, invert_pose(gt[k - 1]) @ gt[k], 1.0, 1.0, info) for k in range(1, 5)])
    assert len(g._ba) == 4 and err() < 2e-3


def test_local_ba_config_is_checked():
    from dm_vo.errors import DmVoError
    from dm_vo.vo_runner import load_vo_config

    assert load_vo_config(None, {"local_ba": {"enabled": True, "window": 10}}).local_ba.window == 10
    with pytest.raises(DmVoError, match="kernel"):
        load_vo_config(None, {"local_ba": {"kernel": "tukey"}})
    with pytest.raises(DmVoError, match="window"):
        load_vo_config(None, {"local_ba": {"window": 1}})
    with pytest.raises(DmVoError, match="gate_shrink"):
        load_vo_config(None, {"local_ba": {"gate_shrink": 1.0}})  # the gate would never reach outlier_px
    with pytest.raises(DmVoError, match="track_reproj_px"):
        load_vo_config(None, {"local_ba": {"track_reproj_px": 0}})
    with pytest.raises(DmVoError, match="mono_window"):
        load_vo_config(None, {"local_ba": {"mono_window": 1}})
    with pytest.raises(DmVoError, match="keyframe_landmarks"):
        load_vo_config(None, {"local_ba": {"keyframe_landmarks": -1}})
