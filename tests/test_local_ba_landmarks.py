"""Landmark initialisation of the local BA: from depth or triangulation, whichever most observations agree with,
so one wrong observation cannot place a landmark; projection into keyframes."""

from __future__ import annotations

import numpy as np

from dm_vo.geometry.transforms import invert_pose, make_pose
from dm_vo.local_ba_landmarks import init_landmarks, project
from dm_vo.types import Intrinsics

INTR = Intrinsics(300.0, 300.0, 160.0, 120.0, 320, 240)


def setup(n: int = 30, seed: int = 0):
    """Three keyframes 20 cm apart, ``n`` points 2-3 m ahead seen in all three: per observation its keyframe,
    track, normalised coordinates and pixels."""
    rng = np.random.default_rng(seed)
    poses = {k: make_pose(np.eye(3), [0.2 * k, 0.0, 0.0]) for k in range(3)}
    X = np.column_stack((rng.uniform(-0.5, 0.9, n), rng.uniform(-0.4, 0.4, n), rng.uniform(2.0, 3.0, n)))
    img = np.repeat(np.arange(3), n)
    trk = np.tile(np.arange(n), 3)
    uv = project(poses, X[trk], img, {k: INTR for k in poses})
    xn = np.column_stack(((uv[:, 0] - INTR.cx) / INTR.fx, (uv[:, 1] - INTR.cy) / INTR.fy))
    return poses, X, img, trk, xn, uv


def run(poses, img, trk, xn, uv, z, n):
    return init_landmarks(poses, img, xn, uv, z, trk, n, {k: INTR for k in poses}, init_gate_px=5.0,
                          min_tri_angle_deg=1.0)


def test_triangulated_landmarks_are_exact_and_a_wrong_observation_does_not_place_one():
    poses, X, img, trk, xn, uv = setup()
    n = len(X)
    bad = (img == 0) & (trk == 3)  # track 3's first observation is a wrong match, 40 px off
    uv[bad] += 40.0
    xn[bad] += 40.0 / INTR.fx
    L, ok = run(poses, img, trk, xn, uv, np.zeros(len(img)), n)
    assert ok.all()
    np.testing.assert_allclose(L, X, atol=1e-6)  # track 3 from its two good views (second-last with last)


def test_depth_places_a_landmark_that_triangulation_cannot():
    poses, X, img, trk, xn, uv = setup()
    n = len(X)
    keep = img < 2  # two views only, and at frame 1 ...
    poses = {0: poses[0], 1: poses[0]}  # ... from the same place: no parallax to triangulate from
    img, trk, xn, uv = img[keep], trk[keep], np.where(keep[keep, None], xn[keep], 0), uv[keep]
    sel = img == 1
    uv[sel], xn[sel] = uv[img == 0], xn[img == 0]
    L, ok = run(poses, img, trk, xn, uv, np.zeros(len(img)), n)
    assert not ok.any()
    z = np.where(img == 0, X[trk, 2], 0.0)  # depth in keyframe 0 (camera 0 at the origin: z is the world z)
    L, ok = run(poses, img, trk, xn, uv, z, n)
    assert ok.all()
    np.testing.assert_allclose(L, X, atol=1e-9)


def test_points_behind_a_camera_project_to_infinity():
    poses = {0: np.eye(4), 1: make_pose(np.eye(3), [0.0, 0.0, 5.0])}
    uv = project(poses, np.array([[0.0, 0.0, 2.0], [0.0, 0.0, 2.0]]), np.array([0, 1]), {0: INTR, 1: INTR})
    np.testing.assert_allclose(uv[0], [INTR.cx, INTR.cy])
    assert np.isinf(uv[1]).all()
    T = invert_pose(poses[1])
    assert (T[:3, :3] @ [0.0, 0.0, 2.0] + T[:3, 3])[2] < 0
