"""A new sparse keyframe's structure (dm_vo.tracking.structure): triangulated against its reference at the relative
pose's scale, the reference's known points carried over only where the rays are too parallel."""

from __future__ import annotations

import numpy as np
import pytest

from dm_vo.geometry.scale import SparseDepth
from dm_vo.geometry.transforms import invert_pose, make_pose
from dm_vo.geometry.two_view import TwoViewConfig, TwoViewResult
from dm_vo.matchers.base import Matches
from dm_vo.tracking.config import FrontendConfig
from dm_vo.tracking.keyframes import Keyframe
from dm_vo.tracking.relative_pose import Relative
from dm_vo.tracking.structure import sparse_structure
from dm_vo.types import Frame, Intrinsics

K = Intrinsics(300.0, 300.0, 159.5, 119.5, 320, 240)


def _pixels(X: np.ndarray) -> np.ndarray:
    return np.column_stack((K.fx * X[:, 0] / X[:, 2] + K.cx, K.fy * X[:, 1] / X[:, 2] + K.cy))


def _case(t_scale: float):
    """Points 2-4 m in front of the reference, the new camera 0.3 m to the side; the reference knows the true depth
    of every other point; the relative pose's translation is ``t_scale`` times the true one."""
    rng = np.random.default_rng(0)
    u, v = np.meshgrid(np.arange(20.0, 300.0, 20.0), np.arange(20.0, 220.0, 20.0))  # pixels 20 px apart
    z = rng.uniform(2, 4, u.size)
    X = np.column_stack(((u.ravel() - K.cx) / K.fx * z, (v.ravel() - K.cy) / K.fy * z, z))
    T_true = make_pose(np.eye(3), [0.3, 0.0, 0.05])  # new camera in the reference's frame
    Xc = X @ invert_pose(T_true)[:3, :3].T + invert_pose(T_true)[:3, 3]
    k0, k1 = _pixels(X), _pixels(Xc)
    known = np.arange(len(X)) % 2 == 0
    img = np.zeros((K.height, K.width), np.uint8)
    ref = Keyframe(0, 0, 0.0, Frame(0, 0.0, img, K), None, 0, sparse=SparseDepth(k0[known], X[known, 2]))
    m = Matches(k0.astype(np.float32), k1.astype(np.float32), np.ones(len(X), np.float32))
    inl = np.ones(len(X), bool)
    T_kc = make_pose(np.eye(3), t_scale * T_true[:3, 3])
    rel = Relative(T_kc, len(X), 0.1, TwoViewResult(True, inliers=inl, model="essential"), m, inl, "pnp")
    # What a consistent structure is: the true points of the reference frame seen from the pose as estimated.
    T_ck = invert_pose(T_kc)
    expected = (X @ T_ck[:3, :3].T + T_ck[:3, 3])[:, 2]
    return ref, Frame(1, 0.1, img, K), rel, k1, expected


@pytest.mark.parametrize("t_scale", [1.0, 0.8])
def test_new_points_are_triangulated_at_the_relative_poses_scale(t_scale):
    """A consistent pose gives the true structure; with a translation 20 % short the points are triangulated at that
    scale (the structure follows the pose, not the depth the reference already knew for half of them)."""
    ref, frame, rel, k1, expected = _case(t_scale)
    uv, z = sparse_structure(ref, frame, rel, FrontendConfig(), TwoViewConfig(), K.fx)
    assert len(z) == len(k1)
    got = z[np.lexsort((uv[:, 1], uv[:, 0]))] / expected[np.lexsort((k1[:, 1], k1[:, 0]))]
    if t_scale == 1.0:
        np.testing.assert_allclose(got, 1.0, rtol=0.01)
    else:
        assert np.median(np.abs(got - 1)) > 0.1
