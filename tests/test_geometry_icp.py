"""Point-to-plane ICP between depth images: converges in a walled corner, leaves what a plane cannot see to the
start pose, associates distorted cameras correctly, and reports an information matrix that fits its errors."""

from __future__ import annotations

import cv2
import gtsam
import numpy as np
import pytest

from dm_vo.geometry.icp import DepthCloud, ICPConfig, align, depth_noise
from dm_vo.geometry.transforms import invert_pose, make_pose
from dm_vo.geometry.two_view import normalize_points
from dm_vo.types import Intrinsics


INTR = Intrinsics(250.0, 250.0, 159.5, 119.5, 320, 240)


def box_depth(intr: Intrinsics, T_wc: np.ndarray, planes=((0, 1.2), (1, 0.9), (2, 3.0), (0, -1.5), (1, -1.0))
              ) -> np.ndarray:
    """Depth seen by camera T_wc inside a box of axis-aligned walls (axis, offset): the nearest wall along each
    pixel's ray (distortion through the rays, so the depth image is that of the distorted camera)."""
    v, u = np.mgrid[0:intr.height, 0:intr.width]
    xn = normalize_points(np.column_stack((u.ravel(), v.ravel())).astype(np.float64), intr)
    rays = np.column_stack((xn, np.ones(len(xn)))) @ T_wc[:3, :3].T  # camera z = 1 per ray: t is the depth
    c = T_wc[:3, 3]
    t = np.full(len(rays), np.inf)
    for axis, off in planes:
        with np.errstate(divide="ignore", invalid="ignore"):
            ti = (off - c[axis]) / rays[:, axis]
        t = np.where((ti > 0) & (ti < t), ti, t)
    return np.where(np.isfinite(t), t, 0.0).reshape(u.shape)


def corner_views(intr: Intrinsics = INTR):
    """Two cameras looking into the corner of the box (three walls in view), 6 cm and 3 deg apart."""
    Ta = make_pose(cv2.Rodrigues(np.array([-0.25, 0.3, 0.0]))[0], [0.0, 0.0, 0.0])
    Tb = Ta @ make_pose(cv2.Rodrigues(np.array([0.03, -0.04, 0.02]))[0], [0.05, -0.02, 0.03])
    return Ta, Tb


def tangent_error(T: np.ndarray, T_true: np.ndarray) -> np.ndarray:
    return gtsam.Pose3.Logmap(gtsam.Pose3(invert_pose(T_true) @ T))


def nudge(T: np.ndarray, rot_deg: float, trans_m: float, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=3)
    return T @ make_pose(cv2.Rodrigues(np.radians(rot_deg) * axis / np.linalg.norm(axis))[0],
                         trans_m * rng.normal(size=3) / np.sqrt(3))


def test_icp_recovers_the_relative_pose_of_a_corner_from_a_poor_start():
    Ta, Tb = corner_views()
    T_true = invert_pose(Ta) @ Tb
    ca, cb = DepthCloud(box_depth(INTR, Ta), INTR), DepthCloud(box_depth(INTR, Tb), INTR)
    r = align(ca, cb, nudge(T_true, 1.0, 0.02))
    err = tangent_error(r.T_ab, T_true)
    assert r.converged and r.inlier_fraction > 0.9 and r.rms < 1e-3  # (the smoothed normals round the corner)
    assert np.linalg.norm(err[3:]) < 1e-4 and np.degrees(np.linalg.norm(err[:3])) < 0.01  # from 2 cm / 1 deg
    w = np.linalg.eigvalsh(r.information)
    assert np.count_nonzero(w > 1e-3 * w.max()) == 6  # three walls fix every direction


def test_a_subsampled_source_converges_as_well():
    """A tracking frame aligns at most ``max_points`` of its points per level (a regular subsample of the cloud,
    not a coarser grid: the thin walls at the image's edges keep their share, and with it the conditioning)."""
    Ta, Tb = corner_views()
    T_true = invert_pose(Ta) @ Tb
    ca = DepthCloud(box_depth(INTR, Ta), INTR)
    cb = DepthCloud(box_depth(INTR, Tb), INTR, ICPConfig(max_points=5000))
    assert len(cb.levels[0].points) > 3 * 5000
    r = align(ca, cb, nudge(T_true, 1.0, 0.02))
    err = tangent_error(r.T_ab, T_true)
    assert r.converged and np.linalg.norm(err[3:]) < 1e-4 and np.degrees(np.linalg.norm(err[:3])) < 0.01  # 0.07 mm


def test_a_one_level_source_from_a_close_start_takes_the_finest_gate():
    """A tracking frame: one pyramid level, four iterations, from a few millimetres off (the landmarks' pose)."""
    Ta, Tb = corner_views()
    T_true = invert_pose(Ta) @ Tb
    ca = DepthCloud(box_depth(INTR, Ta), INTR)
    cb = DepthCloud(box_depth(INTR, Tb), INTR, ICPConfig(levels=1, max_points=5000), grid=False)
    assert len(cb.levels) == 1 and cb.levels[0].grid_ok is None
    r = align(ca, cb, nudge(T_true, 0.2, 0.004), iterations=(4,))
    err = tangent_error(r.T_ab, T_true)
    assert np.linalg.norm(err[3:]) < 1e-4 and np.degrees(np.linalg.norm(err[:3])) < 0.01
    assert r.inliers > 0.9 * 5000
    with pytest.raises(ValueError, match="grid"):
        align(cb, ca, invert_pose(T_true))  # a source-only cloud cannot be the target


def test_the_information_fits_the_errors_of_noisy_depth():
    """Depth noise of 2 mm x z^2 (a Kinect's) and 1 mm quantisation: the whitened error stays that of a few degrees
    of freedom (the information is not the raw count of tens of thousands of correlated pixels)."""
    Ta, Tb = corner_views()
    T_true = invert_pose(Ta) @ Tb
    rng = np.random.default_rng(4)
    chi2 = []
    for k in range(4):
        da, db = (np.round((d + rng.normal(0, 0.002, d.shape) * d ** 2) * 1000) / 1000
                  for d in (box_depth(INTR, Ta), box_depth(INTR, Tb)))
        r = align(DepthCloud(da, INTR), DepthCloud(db, INTR), nudge(T_true, 0.5, 0.01, seed=k))
        err = tangent_error(r.T_ab, T_true)
        assert np.linalg.norm(err[3:]) < 6e-3  # measured 2.5-4.3 mm (4-9 mm noise per pixel at 1.3-3 m)
        chi2.append(float(err @ r.information @ err))
    assert np.median(chi2) < 20.0


def plane_depth(intr: Intrinsics, T_wc: np.ndarray, step: int = 1) -> np.ndarray:
    """Depth of the plane z = 2 (world) seen by camera T_wc, per pixel (distortion handled by the rays)."""
    v, u = np.mgrid[0:intr.height:step, 0:intr.width:step]
    xn = normalize_points(np.column_stack((u.ravel(), v.ravel())).astype(np.float64), intr)
    rays = np.column_stack((xn, np.ones(len(xn)))) @ T_wc[:3, :3].T
    s = (2.0 - T_wc[2, 3]) / rays[:, 2]  # world ray length scale to the plane; camera depth is s itself
    return np.where(s > 0, s, 0.0).reshape(u.shape)


def test_a_single_plane_constrains_three_directions_and_leaves_the_rest_at_the_start():
    intr = Intrinsics(250.0, 250.0, 159.5, 119.5, 320, 240)
    Ta = np.eye(4)
    Tb = make_pose(cv2.Rodrigues(np.array([0.0, 0.0, 0.02]))[0], [0.05, 0.02, 0.03])
    T_true = invert_pose(Ta) @ Tb
    start = T_true @ make_pose(np.eye(3), [0.01, -0.01, 0.004])  # off along the plane (x, y) and off it (z)
    r = align(DepthCloud(plane_depth(intr, Ta), intr), DepthCloud(plane_depth(intr, Tb), intr), start)
    # Distance to the plane is recovered; the in-plane offset stays where the start put it (no sliding).
    assert abs(r.T_ab[2, 3] - T_true[2, 3]) < 2e-4
    assert np.allclose(r.T_ab[:2, 3], start[:2, 3], atol=1e-3)
    w = np.linalg.eigvalsh(r.information)
    assert np.count_nonzero(w > 1e-3 * w.max()) == 3  # the plane's normal distance and two tilts


def test_exact_depth_gets_an_information_a_solver_can_invert():
    """Rendered depth of a plane fits to 1e-11 of the noise model's variance; without the floor its information is
    1e17 beside the weak directions' 1, beyond float64 (GTSAM's solves of a fused pose failed on it)."""
    intr = Intrinsics(250.0, 250.0, 159.5, 119.5, 320, 240)
    Ta = make_pose(np.eye(3), [0.0, 0.0, 0.0])
    Tb = make_pose(cv2.Rodrigues(np.array([0.01, -0.02, 0.0]))[0], [0.03, 0.01, 0.02])
    T_true = invert_pose(Ta) @ Tb
    eig = {}
    for floor in (1e-4, 1e-14):
        cfg = ICPConfig(min_variance_factor=floor)
        r = align(DepthCloud(plane_depth(intr, Ta), intr, cfg), DepthCloud(plane_depth(intr, Tb), intr, cfg), T_true)
        eig[floor] = np.linalg.eigvalsh(r.information)
    assert eig[1e-4].min() > 0.5 and eig[1e-4].max() < 1e12  # measured 1 and 3e10: positive definite
    assert eig[1e-14].max() > 1e15  # measured 3e17, and a negative eigenvalue beside it


def test_a_distorted_camera_aligns_through_its_rectified_grid():
    intr = Intrinsics(250.0, 250.0, 159.5, 119.5, 320, 240, dist=(0.25, -0.4, 0.001, -0.001, 0.1))
    Ta, Tb = corner_views(intr)
    T_true = invert_pose(Ta) @ Tb
    r = align(DepthCloud(box_depth(intr, Ta), intr), DepthCloud(box_depth(intr, Tb), intr),
              nudge(T_true, 0.5, 0.01, seed=3))
    err = tangent_error(r.T_ab, T_true)
    assert r.inlier_fraction > 0.9 and r.rms < 1e-3
    assert np.linalg.norm(err[3:]) < 5e-4 and np.degrees(np.linalg.norm(err[:3])) < 0.02


def test_degenerate_or_empty_depth_gives_no_information():
    intr = Intrinsics(250.0, 250.0, 159.5, 119.5, 320, 240)
    empty = DepthCloud(np.zeros((240, 320)), intr)
    full = DepthCloud(plane_depth(intr, np.eye(4)), intr)
    r = align(full, empty, np.eye(4))
    assert not r.converged and r.inliers == 0 and not np.any(r.information)
    assert len(DepthCloud(np.ones((10, 12)), intr, ICPConfig(step=2)).levels) == 0  # too small for a level


def test_only_noisy_depth_is_smoothed_for_normals():
    """Rendered depth keeps its exact normals (smoothing would round corners); a depth camera's noisy one is
    smoothed first."""
    Ta, _ = corner_views()
    exact = box_depth(INTR, Ta)
    noisy = exact + np.random.default_rng(0).normal(0, 0.0015, exact.shape) * exact ** 2
    assert depth_noise(np.round(exact * 1000) / 1000) < 0.3e-3 < 1e-3 < depth_noise(noisy)
    cfg = ICPConfig()
    assert DepthCloud(exact, INTR, cfg).noise_1m < cfg.smooth_above_m <= DepthCloud(noisy, INTR, cfg).noise_1m
