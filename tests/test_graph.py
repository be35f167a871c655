"""GTSAM pose graph: incremental updates, batch optimisation, loop closures, robust rejection of a bad loop."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from dm_vo.geometry.transforms import invert_pose, make_pose
from dm_vo.graph import GraphConfig, PoseGraph, sigmas_from_inliers
from dm_vo.types import LoopConstraint

N = 20


def circle() -> list[np.ndarray]:
    return [make_pose(cv2.Rodrigues(np.array([0.0, 2 * np.pi * i / N, 0.0]))[0],
                      [2 * np.cos(2 * np.pi * i / N), 0.0, 2 * np.sin(2 * np.pi * i / N)]) for i in range(N)]


def odometry_graph(gt, seed=0, config=None) -> PoseGraph:
    rng = np.random.default_rng(seed)
    g = PoseGraph(config)
    g.add_pose(0, gt[0])
    g.update()
    for i in range(1, N):
        T = invert_pose(gt[i - 1]) @ gt[i]
        noisy = T @ make_pose(cv2.Rodrigues(rng.normal(0, 0.01, 3))[0], rng.normal(0, 0.02, 3))
        g.add_pose(i, g.pose(i - 1) @ noisy)
        g.add_between(i - 1, i, noisy, 0.01, 0.02)
        g.update()
    return g


def mean_err(g: PoseGraph, gt) -> float:
    return float(np.mean([np.linalg.norm(g.pose(i)[:3, 3] - gt[i][:3, 3]) for i in range(N)]))


def test_exact_chain_is_reproduced_and_first_pose_anchored():
    gt = circle()
    g = PoseGraph()
    g.add_pose(0, gt[0])
    for i in range(1, N):
        g.add_pose(i, gt[i] @ make_pose(np.eye(3), [0.05, 0, 0]))  # perturbed initial guess
        g.add_between(i - 1, i, invert_pose(gt[i - 1]) @ gt[i], 0.01, 0.01)
    g.update()
    poses = g.optimize()
    assert set(poses) == set(range(N)) and 0 in g and N not in g
    assert max(np.abs(poses[i] - gt[i]).max() for i in range(N)) < 1e-6
    assert g.error() < 1e-8


def test_loop_closure_reduces_drift_and_bad_loop_is_rejected():
    gt = circle()
    base = odometry_graph(gt)
    drift = mean_err(base, gt)
    good = odometry_graph(gt)
    good.add_loop(LoopConstraint(0, N - 1, invert_pose(gt[0]) @ gt[N - 1], 0.01, 0.01))
    good.update()
    good.optimize()
    assert good.num_loops == 1
    assert mean_err(good, gt) < 0.6 * drift
    both = odometry_graph(gt)
    both.add_loop(LoopConstraint(0, N - 1, invert_pose(gt[0]) @ gt[N - 1], 0.01, 0.01))
    both.add_loop(LoopConstraint(0, 5, make_pose(np.eye(3), [5.0, 5.0, 5.0]), 0.01, 0.01))  # wrong loop
    both.update()
    both.optimize()
    assert mean_err(both, gt) < 0.6 * drift


def test_isam_and_batch_agree_without_loops():
    gt = circle()
    g = odometry_graph(gt)
    inc = {i: g.pose(i).copy() for i in range(N)}
    batch = g.optimize()
    assert max(np.abs(inc[i] - batch[i]).max() for i in range(N)) < 1e-4


def test_weak_link_keeps_segments_connected():
    g = PoseGraph()
    g.add_pose(0, np.eye(4))
    g.add_pose(1, make_pose(np.eye(3), [1.0, 0, 0]))
    g.add_between(0, 1, make_pose(np.eye(3), [1.0, 0, 0]), 0.01, 0.01)
    g.add_pose(2, make_pose(np.eye(3), [1.0, 0, 0]))  # new segment, no real measurement
    g.add_weak_link(1, 2)
    g.update()
    poses = g.optimize()
    assert np.allclose(poses[2][:3, 3], [1.0, 0, 0], atol=1e-6)


def test_sigmas_from_inliers_and_kernels():
    r1, t1 = sigmas_from_inliers(50, 0.5, 500.0, 2.0)
    r2, t2 = sigmas_from_inliers(500, 0.5, 500.0, 2.0)
    assert r2 < r1 and t2 < t1
    cfg = GraphConfig()
    r, t = sigmas_from_inliers(10**9, 0.0, 500.0, 1.0, cfg)
    assert r == cfg.min_sigma_rot and t == cfg.min_sigma_trans
    g = PoseGraph(GraphConfig(robust="cauchy"))
    g.add_pose(0, np.eye(4))
    g.add_pose(1, np.eye(4))
    g.add_between(0, 1, np.eye(4), 0.01, 0.01)
    g.update()
    with pytest.raises(ValueError):
        g.add_between(0, 1, np.eye(4), 0.01, 0.01, robust="tukey-ish")


def test_wrong_loop_alone_leaves_the_odometry_solution():
    gt = circle()
    ref = odometry_graph(gt)
    ref_poses = ref.optimize()
    g = odometry_graph(gt)
    g.add_loop(LoopConstraint(0, 7, make_pose(np.eye(3), [3.0, -2.0, 1.0]), 0.01, 0.01))
    g.update()
    poses = g.optimize()
    assert g.rejected_loops == 1
    assert max(np.abs(poses[i] - ref_poses[i]).max() for i in range(N)) < 1e-6



def test_extra_isam_updates_skipped_only_when_they_change_nothing():
    gt = circle()
    # Exact initial guesses: nothing to relinearize, so each keyframe costs one ISAM2.update().
    g = PoseGraph()
    g.add_pose(0, gt[0])
    g.update()
    for i in range(1, N):
        g.add_pose(i, gt[i])
        g.add_between(i - 1, i, invert_pose(gt[i - 1]) @ gt[i], 0.01, 0.01)
        g.update()
    assert g.isam_updates == N and len(g) == N == len(g.keys)
    # A far-off initial guess needs the extra updates, and the estimate matches always running them.
    def far(skip_check: bool) -> PoseGraph:
        h = PoseGraph(GraphConfig(isam_extra_updates=3))
        if not skip_check:
            h._would_relinearize = lambda: True
        h.add_pose(0, gt[0])
        for i in range(1, N):
            h.add_pose(i, gt[i] @ make_pose(cv2.Rodrigues(np.array([0.2, 0.0, 0.1]))[0], [0.3, 0, 0]))
            h.add_between(i - 1, i, invert_pose(gt[i - 1]) @ gt[i], 0.01, 0.01)
        h.update()
        return h
    a, b = far(True), far(False)
    assert 1 < a.isam_updates <= b.isam_updates == 4
    assert max(np.abs(a.pose(i) - b.pose(i)).max() for i in range(N)) < 1e-6
    assert max(np.abs(a.pose(i) - gt[i]).max() for i in range(N)) < 1e-3
