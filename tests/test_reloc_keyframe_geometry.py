"""Lifting keyframe pixels to 3-D: dense depth (any resolution, holes, occlusion edges), sparse points, world frame,
and the localizer's config reading the same settings."""

from __future__ import annotations

import numpy as np
import pytest

from dm_vo.geometry.transforms import make_pose
from dm_vo.reloc.keyframe_geometry import KeyframeGeometry, LiftConfig
from dm_vo.reloc.localizer import LocalizerConfig
from dm_vo.types import Intrinsics


def test_lift_from_depth_and_sparse_points():
    K = Intrinsics(100.0, 100.0, 49.5, 39.5, 100, 80)
    depth = np.full((80, 100), 2.0, np.float32)
    depth[:, 60:] = 4.0  # an occlusion edge at u = 60
    depth[10, 10] = 0.0  # a hole
    g = KeyframeGeometry(0, np.eye(4), K, depth=depth)
    uv = np.array([[20.0, 30.0], [80.0, 30.0], [60.0, 30.0], [10.0, 10.0], [49.5, 39.5]])
    X, valid = g.lift(uv, LiftConfig())
    assert valid.tolist() == [True, True, False, False, True]
    np.testing.assert_allclose(X[0], [2.0 * (20 - 49.5) / 100, 2.0 * (30 - 39.5) / 100, 2.0])
    np.testing.assert_allclose(X[4], [0.0, 0.0, 2.0])
    # half-resolution depth is read at the corresponding pixel
    g2 = KeyframeGeometry(0, np.eye(4), K, depth=depth[::2, ::2].copy())
    X2, v2 = g2.lift(uv[:2], LiftConfig())
    assert v2.all() and X2[1, 2] == 4.0
    # sparse points: a pixel near a stored point takes its depth, a far one is invalid
    gs = KeyframeGeometry(0, np.eye(4), K, point_uv=np.array([[20.0, 30.0], [22.0, 30.0]]), point_depth=np.array([3.0, 3.02]))
    Xs, vs = gs.lift(np.array([[21.0, 31.0], [70.0, 70.0]]), LiftConfig(point_radius_px=4.0))
    assert vs.tolist() == [True, False] and Xs[0, 2] == pytest.approx(3.01, abs=0.011)


def test_lift_world_moves_the_valid_points_by_the_keyframe_pose():
    K = Intrinsics(100.0, 100.0, 49.5, 39.5, 100, 80)
    depth = np.full((80, 100), 2.0, np.float32)
    depth[10, 10] = 0.0
    pose = make_pose(np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]), [1.0, 2.0, 3.0])
    g = KeyframeGeometry(0, pose, K, depth=depth)
    uv = np.array([[49.5, 39.5], [10.0, 10.0], [59.5, 39.5]])
    Xw, valid = g.lift_world(uv, LocalizerConfig())  # the localizer's config carries the same lifting settings
    assert valid.tolist() == [True, False, True] and Xw.shape == (2, 3)
    np.testing.assert_allclose(Xw, [[1.0, 2.0, 5.0], [1.0, 2.2, 5.0]], atol=1e-12)
    assert LocalizerConfig().depth_edge_rel == LiftConfig().depth_edge_rel
