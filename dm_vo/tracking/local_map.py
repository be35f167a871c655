"""Tracking against the local map: a tracking frame's pose from the landmarks of the latest local BA window (no I/O).

Without it a frame between keyframes gets its pose from PnP against its keyframe's raw structure (one depth image,
or two-view points), so every error of that structure (depth noise, depth / colour misregistration) moves the frame,
and which matches RANSAC keeps changes from frame to frame. After every window solve (``dm_vo.local_ba``)
``LocalMap.update`` keeps the refined landmarks, each with its observations in the window's keyframes; a tracking
frame's matches against its keyframe then take the 3-D point of the landmark that keyframe observes at the matched
keypoint (within ``assoc_px``; SIFT / ORB keypoints are persistent, so the keyframe's own keypoints are the
observations; a detector-free matcher's land within a pixel). ``track`` solves PnP RANSAC (``cv2.solvePnPRansac``)
on those points, and refines the pose alone in GTSAM (projection factors to the landmarks held fixed, robust
kernel). With fewer than ``min_landmarks`` associated landmarks, or a failed solve, it answers "not ok" and the
caller keeps its own pose (the keyframe-structure path).

An independent measurement of the same pose (``PosePrior``: an RGB-D frame's depth ICP against its keyframe) is
fused where the two agree: the projection-only pose and the prior differ by no more than their two covariances
allow (``prior_max_chi2``), and the refinement is then solved again with the prior as one more factor. A prior
that disagrees (a noisy depth camera's ICP is biased by millimetres) leaves the projections' pose alone.

Poses are relative to the keyframe as the window solved it, so the caller stores them like any tracking pose
(relative to the keyframe, moving with it in the pose graph).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import gtsam
import numpy as np
from scipy.spatial import cKDTree

from dm_vo.geometry.pnp import PnPConfig, reprojection_errors, solve_pnp
from dm_vo.geometry.transforms import invert_pose, make_pose
from dm_vo.geometry.two_view import normalize_points
from dm_vo.types import Intrinsics


@dataclass
class LocalMapTrackingConfig:
    """Settings of local-map tracking (``configs/vo.yaml`` section ``local_ba``, keys ``track_*``)."""

    min_landmarks: int = 30  # fewer associated landmarks: the keyframe-structure pose is kept
    assoc_px: float = 1.5  # a matched keyframe keypoint takes the landmark observed within this distance
    reproj_px: float = 1.0  # PnP RANSAC inlier threshold, and the final inlier gate
    sigma_px: float = 1.0  # projection noise of the motion-only refinement
    kernel_k: float = 1.0  # its Cauchy kernel width (sigma units)
    max_iters: int = 10  # its Levenberg-Marquardt iterations (0: no refinement, PnP's LM pose is kept)
    prior_max_chi2: float = 16.8  # a PosePrior is fused when it differs from the projections' pose by at most this
    # squared Mahalanobis distance under both covariances (chi-square, 6 degrees of freedom, 99 %)


@dataclass
class PosePrior:
    """An independent measurement of the frame's camera-to-keyframe pose ``T_kc`` [4,4] with its ``information``
    [6,6] on GTSAM's Pose3 tangent (rotation, translation; right perturbation), full rank."""

    T_kc: np.ndarray
    information: np.ndarray


@dataclass
class RefinedPose:
    T_ck: np.ndarray  # [4,4] keyframe-to-camera (points-to-camera) pose
    covariance: np.ndarray | None  # [6,6] of the camera-to-keyframe pose, GTSAM's Pose3 tangent (None: not asked)


@dataclass
class LocalMapPose:
    ok: bool
    T_kc: np.ndarray = field(default_factory=lambda: np.eye(4))  # frame camera-to-keyframe camera
    inliers: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))  # over the given matches
    landmarks: int = 0  # matches with a landmark
    rms_px: float = float("inf")
    reason: str = ""
    prior_chi2: float = float("nan")  # the prior's distance from the projections' pose (NaN: no prior)
    fused: bool = False  # the prior agreed and was fused

    @property
    def num_inliers(self) -> int:
        return int(np.count_nonzero(self.inliers))


class LocalMap:
    """The latest window solve's landmarks, indexed by their observations in each keyframe of the solve."""

    def __init__(self, assoc_px: float = 1.5):
        self.assoc_px = float(assoc_px)
        self._obs: dict[int, tuple[cKDTree, np.ndarray]] = {}  # keyframe -> (tree of its observations, X in its camera)

    def __contains__(self, kf_id: int) -> bool:
        return int(kf_id) in self._obs

    def update(self, poses: dict[int, np.ndarray], landmarks: np.ndarray, obs_image: np.ndarray,
               obs_landmark: np.ndarray, obs_uv: np.ndarray) -> None:
        """Replace the map by a window solve: keyframe poses (camera-to-world, optimised and fixed), landmarks
        [L,3] in world, and the observations (keyframe id, landmark index, original pixel position) it kept."""
        self._obs.clear()
        for k in np.unique(obs_image):
            P = poses.get(int(k))
            if P is None:
                continue
            sel = obs_image == k
            T = invert_pose(P)
            Xc = landmarks[obs_landmark[sel]] @ T[:3, :3].T + T[:3, 3]
            front = Xc[:, 2] > 0
            if front.any():
                self._obs[int(k)] = (cKDTree(np.asarray(obs_uv[sel][front], np.float64)), Xc[front])

    def points(self, kf_id: int, kpts: np.ndarray) -> np.ndarray:
        """3-D points [K,3] in keyframe ``kf_id``'s camera for its keypoints ``kpts`` [K,2]: the landmark it observes
        nearest each keypoint within ``assoc_px``, NaN where none."""
        kpts = np.asarray(kpts, np.float64).reshape(-1, 2)
        out = np.full((len(kpts), 3), np.nan)
        entry = self._obs.get(int(kf_id))
        if entry is None or len(kpts) == 0:
            return out
        tree, Xc = entry
        d, idx = tree.query(kpts, k=1, distance_upper_bound=self.assoc_px)
        hit = np.isfinite(d)
        out[hit] = Xc[idx[hit]]
        return out


def track(X_k: np.ndarray, kpts: np.ndarray, intr: Intrinsics, cfg: LocalMapTrackingConfig,
          T_kc_guess: np.ndarray | None = None, pnp: PnPConfig | None = None,
          prior: Callable[[np.ndarray], PosePrior | None] | None = None) -> LocalMapPose:
    """Pose of a frame from 3-D points ``X_k`` [K,3] (keyframe camera, NaN: none) and its keypoints ``kpts`` [K,2]:
    PnP RANSAC (seeded by ``T_kc_guess``), then the motion-only refinement, then inliers within ``reproj_px``.
    ``prior(T_kc)``: an independent measurement of the pose started from the refined one (None: none), fused
    where it agrees."""
    X_k = np.asarray(X_k, np.float64).reshape(-1, 3)
    kpts = np.asarray(kpts, np.float64).reshape(-1, 2)
    have = np.all(np.isfinite(X_k), axis=1)
    n = int(have.sum())
    if n < cfg.min_landmarks:
        return LocalMapPose(False, landmarks=n, inliers=np.zeros(len(kpts), bool),
                            reason=f"{n} matches with a landmark < {cfg.min_landmarks}")
    base = pnp or PnPConfig()
    pcfg = PnPConfig(cfg.reproj_px, base.iterations, base.confidence, max(4, min(base.min_inliers, cfg.min_landmarks)),
                     True, base.ransac_max_points)
    R0 = t0 = None
    if T_kc_guess is not None:
        T_ck = invert_pose(T_kc_guess)
        R0, t0 = T_ck[:3, :3], T_ck[:3, 3]
    res = solve_pnp(X_k[have], kpts[have], intr, pcfg, R0, t0)
    if not res.ok or res.num_inliers < cfg.min_landmarks:
        return LocalMapPose(False, landmarks=n, inliers=np.zeros(len(kpts), bool),
                            reason=res.reason or "too few inliers")
    R, t = res.R, res.t
    chi2, fused = float("nan"), False
    if cfg.max_iters > 0:
        # The refinement sees every match within a wider gate: the kernel, not RANSAC's cut, weighs the borderline.
        err = reprojection_errors(R, t, X_k[have], kpts[have], intr)
        use = err < 3.0 * cfg.reproj_px
        Xu, ku = X_k[have][use], kpts[have][use]
        refined = refine_pose(Xu, ku, intr, make_pose(R, t), cfg, covariance=prior is not None)
        if refined is not None and prior is not None:
            T_kc = invert_pose(refined.T_ck)
            measured = prior(T_kc)
            if measured is not None:
                chi2 = prior_distance(T_kc, refined.covariance, measured)
                if chi2 <= cfg.prior_max_chi2:
                    with_prior = refine_pose(Xu, ku, intr, refined.T_ck, cfg, measured)
                    if with_prior is not None:
                        refined, fused = with_prior, True
        if refined is not None:
            R, t = refined.T_ck[:3, :3], refined.T_ck[:3, 3]
    err = reprojection_errors(R, t, X_k[have], kpts[have], intr)
    inl_have = err < cfg.reproj_px
    if inl_have.sum() < cfg.min_landmarks:
        return LocalMapPose(False, landmarks=n, inliers=np.zeros(len(kpts), bool),
                            reason="too few inliers after refinement")
    inl = np.zeros(len(kpts), bool)
    inl[np.flatnonzero(have)[inl_have]] = True
    rms = float(np.sqrt(np.mean(err[inl_have] ** 2)))
    return LocalMapPose(True, invert_pose(make_pose(R, t)), inl, n, rms, prior_chi2=chi2, fused=fused)


def prior_distance(T_kc: np.ndarray, covariance: np.ndarray, prior: PosePrior) -> float:
    """Squared Mahalanobis distance between the pose ``T_kc`` (with ``covariance`` [6,6], metres and radians) and
    an independent ``prior`` of it: the tangent of T_kc^-1 prior.T_kc under the sum of the two covariances."""
    d = gtsam.Pose3.Logmap(gtsam.Pose3(invert_pose(T_kc) @ prior.T_kc))
    S = covariance + np.linalg.pinv(prior.information)
    try:
        return float(d @ np.linalg.solve(S, d))
    except np.linalg.LinAlgError:
        return float("inf")


def refine_pose(X: np.ndarray, kpts: np.ndarray, intr: Intrinsics, T_ck: np.ndarray,
                cfg: LocalMapTrackingConfig, prior: PosePrior | None = None,
                covariance: bool = False) -> RefinedPose | None:
    """Motion-only refinement: the camera pose (points-to-camera ``T_ck``) under the projections of the points ``X``
    [N,3] held fixed, keypoints undistorted into the pinhole camera first, with a Cauchy kernel (width
    ``kernel_k`` x ``sigma_px``) by iteratively reweighted least squares: GTSAM Levenberg-Marquardt on one
    ``CustomFactor`` holding every projection (vectorised residual and Jacobian, weights fixed per round, three
    rounds), so the cost is a few numpy operations per iteration, not one factor and one variable per point.
    ``prior`` adds a ``PriorFactorPose3`` with its information. Returns the refined points-to-camera pose (with
    ``covariance``, the pose's marginal covariance at projection noise ``sigma_px``), or None when the solve
    fails."""
    if len(X) < 4:
        return None
    xn = normalize_points(kpts, intr)
    uvu = np.column_stack((intr.fx * xn[:, 0] + intr.cx, intr.fy * xn[:, 1] + intr.cy))
    f = np.array([intr.fx, intr.fy])
    c = np.array([intr.cx, intr.cy])
    key = gtsam.symbol("x", 0)
    sw = np.ones(len(X))  # square roots of the IRLS weights of this round

    def project(T_kc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        Xc = (X - T_kc[:3, 3]) @ T_kc[:3, :3]  # points in the camera: R^T (X - t)
        z = np.where(np.abs(Xc[:, 2]) > 1e-9, Xc[:, 2], 1e-9)
        return Xc, f * Xc[:, :2] / z[:, None] + c

    def error(_, values, jac):
        Xc, uv = project(values.atPose3(key).matrix())
        r = ((uv - uvu) / cfg.sigma_px) * sw[:, None]
        if jac is not None:
            # Pose3 tangent (rotation, translation) in the body frame: d Xc = [Xc]x w - v.
            x, y, z = Xc[:, 0], Xc[:, 1], np.where(np.abs(Xc[:, 2]) > 1e-9, Xc[:, 2], 1e-9)
            zero = np.zeros_like(z)
            dp = np.stack((np.stack((f[0] / z, zero, -f[0] * x / z ** 2), -1),
                           np.stack((zero, f[1] / z, -f[1] * y / z ** 2), -1)), 1)  # [N,2,3] d uv / d Xc
            skew = np.stack((np.stack((zero, -z, y), -1), np.stack((z, zero, -x), -1),
                             np.stack((-y, x, zero), -1)), 1)  # [Xc]x
            J = np.concatenate((dp @ skew, -dp), 2) * (sw / cfg.sigma_px)[:, None, None]
            jac[0] = J.reshape(-1, 6)
        return r.reshape(-1)

    est = gtsam.Pose3(invert_pose(T_ck))  # GTSAM poses are camera-to-world (here: camera-to-keyframe)
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(cfg.max_iters)
    params.setRelativeErrorTol(1e-6)
    for _ in range(3):
        _, uv = project(est.matrix())
        e = np.linalg.norm(uv - uvu, axis=1) / (cfg.kernel_k * cfg.sigma_px)
        sw[:] = 1.0 / np.sqrt(1.0 + e ** 2)  # Cauchy: w = 1 / (1 + (r / k)^2)
        g = gtsam.NonlinearFactorGraph()
        g.push_back(gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(2 * len(X)), [key], error))
        if prior is not None:
            g.push_back(gtsam.PriorFactorPose3(key, gtsam.Pose3(prior.T_kc),
                                               gtsam.noiseModel.Gaussian.Information(prior.information)))
        v = gtsam.Values()
        v.insert(key, est)
        try:
            result = gtsam.LevenbergMarquardtOptimizer(g, v, params).optimize()
        except RuntimeError:
            return None
        est = result.atPose3(key)
    T_kc = est.matrix()
    if not np.all(np.isfinite(T_kc)):
        return None
    cov = None
    if covariance:  # one variable: its marginal covariance is the inverse of the graph's Hessian
        H = np.asarray(g.linearize(result).hessian()[0])
        if not np.all(np.isfinite(H)) or np.linalg.matrix_rank(H) < 6:
            return None
        cov = np.linalg.inv(H)
    return RefinedPose(invert_pose(T_kc), cov)
