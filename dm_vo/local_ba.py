"""Local bundle adjustment in GTSAM over a sliding window of keyframes, from multi-view tracks (no I/O).

The frontend hands over every keyframe (intrinsics, dense depth for RGB-D runs) and the geometric inlier matches of
every keyframe edge it makes (new keyframe against its reference and the recent keyframes). After each new keyframe
``optimize`` builds the tracks (``dm_vo.tracks``) of the pairs that touch the window (the newest ``window``
keyframes), makes one landmark per track and solves, with Levenberg-Marquardt:

- a ``GenericProjectionFactorCal3_S2`` per observation (keypoints undistorted into the pinhole camera), Cauchy or
  Huber kernel, ``sigma_px`` times the keyframe's ``sigma_scale`` (the frontend widens it for blurred keyframes);
- for RGB-D, a ``RangeFactor3D`` per observation with valid depth (camera centre to landmark distance = depth x ray
  length), sigma ``depth_sigma`` x z^2 (depth-camera noise grows with the square of the depth), same kernel;
- a tight prior on every fixed pose: the keyframes outside the window that see its landmarks, or, when there are
  none, the oldest window keyframe; in a monocular run with a single fixed pose, a ``RangeFactorPose3`` also
  holds its distance to the oldest optimised keyframe (the map scale cannot drift inside the window, the rest of
  that keyframe's pose is refined);
- a weak prior (``weak_prior_sigma_*``) on every optimised pose, so a keyframe seeing few landmarks cannot make the
  system singular;
- for RGB-D with ``icp``, a ``BetweenFactorPose3`` per matched keyframe pair from a point-to-plane ICP of their depth
  images (``dm_vo.geometry.icp``; information only on the directions the surfaces constrain), Cauchy kernel widened
  with the gates. A pair whose ICP the solution agrees with is returned with its information for the pose graph.

Landmarks start from depth (an observation with valid depth, back-projected with the current pose) or from two-view
triangulation (``dm_vo.geometry.triangulate``) with the current poses: of a few such candidates per track, the one
that most observations agree with. Observations reprojecting worse than ``init_gate_px`` at the start are left out
(gross outliers: a robust kernel only bounds their pull); after each solve the gate is tightened (/``gate_shrink``, down
to ``outlier_px``) against the solution and the window is solved again from it, the kernel width shrinking with the
gate (``kernel_k`` x gate / ``outlier_px``: graduated, so a badly started keyframe is pulled in, not written off).
The result gives the refined window poses, the refined landmarks (which ``dm_vo.tracking.local_map`` tracks the
frames between keyframes against), and, for the pose graph, the relative poses of consecutive keyframes with the
number of landmarks they share.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import ClassVar

import gtsam
import numpy as np

from dm_vo.config_merge import NON_NEGATIVE, POSITIVE, above, at_least, one_of
from dm_vo.geometry.icp import DepthCloud, ICPConfig, align
from dm_vo.geometry.scale import depth_at
from dm_vo.geometry.transforms import invert_pose, rotation_angle_deg
from dm_vo.geometry.triangulate import triangulate
from dm_vo.geometry.two_view import normalize_points
from dm_vo.tracks import build_tracks
from dm_vo.types import Intrinsics


@dataclass
class LocalBAConfig:
    """Sliding-window bundle adjustment (``configs/vo.yaml`` section ``local_ba``)."""

    enabled: bool = False
    # on in monocular runs even when not enabled, with a matcher whose keypoints persist (sift/orb/xfeat; measured
    # 2.1 % -> 0.3 % of the path; DeepMatcher with symmetric_anchor, the VO adapter's default, or symmetric_fine
    # false, whose keyframe keypoints are then its token centres; not with the plain symmetric midpoint; docs/vo.md)
    monocular: bool = True
    # on in RGB-D runs even when not enabled, with such a matcher (session 13, SIFT with the motion prior: TUM fr1
    # xyz 6.56 -> 6.30 mm, held-out fr1 xyz 300-539 5.72 -> 4.67, 540-797 5.41 -> 4.39, seed-11 loop 13.2 -> 7.6,
    # bundled sample 4.28 -> 2.87; synthetic seed 3 3.44 -> 3.65; docs/vo.md)
    rgbd: bool = True
    window: int = 8  # newest keyframes optimised (older ones that see their landmarks are held fixed)
    cell_px: float = 2.0  # track grid cell (pixels)
    merge_px: float = 1.5  # keypoints of one image closer than this are one observation (detector-free jitter)
    min_views: int = 2
    max_landmarks: int = 800  # longest tracks first (bounds the cost)
    kernel: str = "cauchy"  # cauchy | huber (cauchy: redescending, a wrong match inside the gates pulls less)
    kernel_k: float = 1.0  # on the whitened residual (sigma units)
    sigma_px: float = 1.0  # projection noise
    # Blurred keyframes, RGB-D runs: their projection sigma is sigma_px x (median / own sharpness) ** blur_sigma_power,
    # at most blur_sigma_max (sharpness: variance of the Laplacian, median over the recent keyframes; 0 = off;
    # monocular runs keep sigma_px: there it raised the error, synthetic 0.20 % -> 0.40 % of the path)
    blur_sigma_power: float = 1.0  # session 15, SIFT RGB-D: synthetic seed 3 3.65 -> 3.48 mm, TUM fr1 xyz 6.30 -> 6.04
    blur_sigma_max: float = 4.0
    depth_sigma: float = 0.003  # RGB-D depth noise at 1 m (metres), scaled by z^2
    # RGB-D: a point-to-plane ICP between the depth images of every keyframe pair with matches
    # (dm_vo.geometry.icp), a BetweenFactorPose3 on the directions the surfaces constrain (depth does not blur)
    icp: bool = True
    icp_effective_points: float = 500.0  # the ICP information counts at most this many independent points
    icp_max_condition: float = 100.0  # directions constrained this much worse than the best are left to the BA
    icp_kernel_k: float = 3.0  # Cauchy kernel on the whitened 6-D ICP error
    icp_max_correction_m: float = 0.03  # an ICP result further than this from the start pose is not used ...
    icp_max_correction_deg: float = 2.0  # ... nor one rotated further than this
    icp_min_inlier_fraction: float = 0.5  # ... nor one with fewer source points associated
    # A pose-graph edge of a keyframe pair whose ICP agrees with the solve (whitened squared error at most this)
    # adds the ICP information to its sigmas: the edge is then as certain as the surfaces make it
    icp_consistent_chi2: float = 16.8  # chi-square, 6 degrees of freedom, 99 %
    icp_edge_sigma_scale: float = 0.2  # ... and its sigmas shrink by this (the BA's pose then outweighs the pair's)
    min_tri_angle_deg: float = 1.0  # monocular landmark initialisation
    init_gate_px: float = 15.0  # observations reprojecting worse than this at the start are left out
    outlier_px: float = 3.0  # the last gate: observations reprojecting worse than this are left out of the final solve
    gate_shrink: float = 2.5  # the gate is divided by this after each solve, down to outlier_px (one solve per step)
    max_iters: int = 10  # Levenberg-Marquardt iterations per solve
    rel_error_tol: float = 1e-3  # ... which stops once the cost falls by less than this fraction
    min_observations: int = 30  # a window keyframe with fewer observations is held fixed
    fixed_sigma: float = 1e-6  # prior on the fixed poses
    scale_sigma: float = 1e-3  # monocular, one fixed pose: relative sigma of the distance held to the next keyframe
    weak_prior_sigma_rot: float = 0.1  # rad, prior on the optimised poses at their current estimate
    weak_prior_sigma_trans: float = 0.5  # map units
    edge_sigma_scale: float = 0.5  # pose-graph edges from the BA: sigmas_from_inliers(shared landmarks) x this
    mono_edge_sigma_scale: float = 0.2  # ... in monocular runs (their pairwise edges carry the two-view scale drift)
    # monocular: when a keyframe's sparse structure takes the refined landmarks, the frames already tracked against
    # it are rescaled by the same depth ratio (their translations were measured in the old structure's units)
    rescale_frames: bool = True
    # Tracking frames against the window's landmarks (dm_vo.tracking.local_map), when the BA is enabled.
    track_local_map: bool = True
    track_with_structure: bool = True  # matches without a landmark keep the keyframe's own structure point
    track_min_landmarks: int = 30  # fewer matches with a landmark: the keyframe-structure pose is kept
    track_assoc_px: float = 1.5  # a matched keyframe keypoint takes the landmark observed within this distance
    track_reproj_px: float = 1.0  # PnP RANSAC inlier threshold and final gate
    track_sigma_px: float = 1.0  # motion-only refinement: projection noise
    track_kernel_k: float = 1.0  # ... Cauchy kernel width (sigma units)
    track_max_iters: int = 10  # ... Levenberg-Marquardt iterations (0: PnP's own LM pose)
    # RGB-D with icp: a tracking frame's depth ICP against its keyframe, fused with the landmarks' projections
    # where the two agree (dm_vo.tracking.local_map.PosePrior)
    track_icp: bool = True
    track_icp_chi2: float = 16.8  # ... agree: squared Mahalanobis distance under both covariances (6 dof, 99 %)
    track_icp_max_points: int = 5000  # the frame's depth points per ICP level (a regular subsample beyond)
    track_icp_levels: int = 1  # ... its pyramid levels and Gauss-Newton iterations (it starts from the landmarks'
    track_icp_iterations: int = 4  # pose, a few millimetres off, where a keyframe pair starts centimetres off)

    RANGES: ClassVar[dict] = {  # checked by dm_vo.config_merge.merge_config
        "window": at_least(2), "cell_px": POSITIVE, "merge_px": NON_NEGATIVE, "min_views": at_least(2),
        "max_landmarks": at_least(1), "kernel": one_of("cauchy", "huber"), "kernel_k": POSITIVE, "sigma_px": POSITIVE,
        "blur_sigma_power": NON_NEGATIVE, "blur_sigma_max": at_least(1.0),
        "depth_sigma": POSITIVE, "icp_effective_points": POSITIVE, "icp_max_condition": above(1.0),
        "icp_kernel_k": POSITIVE, "icp_max_correction_m": POSITIVE, "icp_max_correction_deg": POSITIVE,
        "icp_min_inlier_fraction": NON_NEGATIVE, "icp_consistent_chi2": POSITIVE, "icp_edge_sigma_scale": POSITIVE,
        "min_tri_angle_deg": NON_NEGATIVE, "init_gate_px": POSITIVE, "outlier_px": POSITIVE,
        "gate_shrink": above(1.0),
        "max_iters": at_least(1), "rel_error_tol": POSITIVE, "min_observations": at_least(3),
        "fixed_sigma": POSITIVE, "scale_sigma": POSITIVE,
        "weak_prior_sigma_rot": POSITIVE, "weak_prior_sigma_trans": POSITIVE, "edge_sigma_scale": POSITIVE,
        "mono_edge_sigma_scale": POSITIVE, "track_min_landmarks": at_least(4), "track_assoc_px": NON_NEGATIVE,
        "track_reproj_px": POSITIVE,
        "track_sigma_px": POSITIVE, "track_kernel_k": POSITIVE, "track_max_iters": NON_NEGATIVE,
        "track_icp_chi2": POSITIVE,
        "track_icp_max_points": at_least(100), "track_icp_levels": at_least(1),
        "track_icp_iterations": at_least(1),
    }


@dataclass
class LocalBAResult:
    poses: dict[int, np.ndarray]  # refined camera-to-world poses of the optimised keyframes
    fixed: list[int]
    edges: list[tuple[int, int, np.ndarray, int, float]]  # (i, j, T_ij, shared landmarks, median depth in j)
    landmarks: np.ndarray  # [L,3] world points after the solve
    obs_image: np.ndarray  # [M] keyframe id per kept observation
    obs_landmark: np.ndarray  # [M] landmark index
    rms_before_px: float
    rms_after_px: float
    outliers: int
    stats: dict = field(default_factory=dict)
    start_poses: dict[int, np.ndarray] = field(default_factory=dict)  # every pose the solve used, before it
    fixed_poses: dict[int, np.ndarray] = field(default_factory=dict)
    obs_uv: np.ndarray | None = None  # [M,2] original (distorted) pixel position of each kept observation
    # (a, b) -> [6,6] information of the pair's ICP where the solution agrees with it (RGB-D with local_ba.icp)
    icp_information: dict[tuple[int, int], np.ndarray] = field(default_factory=dict)

    def points_in(self, kf_id: int) -> tuple[np.ndarray, np.ndarray]:
        """The refined landmarks keyframe ``kf_id`` observes: pixel positions [K,2] and depths [K] in its camera
        (from the solved pose); empty when it was not solved."""
        P = self.poses.get(kf_id, self.fixed_poses.get(kf_id))
        sel = self.obs_image == kf_id
        if P is None or self.obs_uv is None or not sel.any():
            return np.zeros((0, 2)), np.zeros(0)
        T = invert_pose(P)
        z = (self.landmarks[self.obs_landmark[sel]] @ T[:3, :3].T + T[:3, 3])[:, 2]
        ok = z > 0
        return self.obs_uv[sel][ok], z[ok]


def _x(i: int) -> int:
    return gtsam.symbol("x", int(i))


def _l(j: int) -> int:
    return gtsam.symbol("l", int(j))


def _robust(kind: str, k: float, base):
    est = {"huber": gtsam.noiseModel.mEstimator.Huber, "cauchy": gtsam.noiseModel.mEstimator.Cauchy}.get(kind)
    if est is None:
        raise ValueError(f"local_ba.kernel: unknown robust kernel '{kind}' (huber, cauchy)")
    return gtsam.noiseModel.Robust.Create(est.Create(k), base)


def _chi2(T: np.ndarray, T_meas: np.ndarray, information: np.ndarray) -> float:
    """Whitened squared error of relative pose ``T`` against a measurement with ``information`` (GTSAM's
    BetweenFactorPose3 error: the tangent of T_meas^-1 T)."""
    e = gtsam.Pose3.Logmap(gtsam.Pose3(invert_pose(T_meas) @ T))
    return float(e @ information @ e)


def project(poses: dict[int, np.ndarray], X: np.ndarray, img: np.ndarray, intr: dict[int, Intrinsics]) -> np.ndarray:
    """Undistorted pixel projections [M,2] of world points ``X`` [M,3] in keyframes ``img`` [M] (inf behind)."""
    out = np.full((len(X), 2), np.inf)
    for i in np.unique(img):
        sel = img == i
        T = invert_pose(poses[int(i)])
        Xc = X[sel] @ T[:3, :3].T + T[:3, 3]
        k = intr[int(i)]
        z = Xc[:, 2]
        ok = z > 1e-9
        uv = np.column_stack((k.fx * Xc[:, 0] / np.where(ok, z, 1) + k.cx, k.fy * Xc[:, 1] / np.where(ok, z, 1) + k.cy))
        uv[~ok] = np.inf
        out[sel] = uv
    return out


class LocalBA:
    """Window state (keyframes, their edges' matches) and the solve. Memory is bounded by the window."""

    def __init__(self, config: LocalBAConfig | None = None, depth_range: tuple[float, float] = (0.05, 50.0)):
        self.cfg = config or LocalBAConfig()
        _robust(self.cfg.kernel, 1.0, gtsam.noiseModel.Isotropic.Sigma(1, 1.0))  # fail early on a bad kernel name
        self.depth_range = depth_range
        self._order: list[int] = []  # keyframe ids, oldest first (only the window and newer context)
        self._intr: dict[int, Intrinsics] = {}
        self._depth: dict[int, np.ndarray] = {}
        self._sigma_scale: dict[int, float] = {}
        self._pairs: list[tuple[int, int, np.ndarray, np.ndarray]] = []
        self._clouds: dict[int, DepthCloud] = {}
        self._icp_cfg = ICPConfig(effective_points=self.cfg.icp_effective_points,
                                  max_condition=self.cfg.icp_max_condition)
        self._icp: dict[tuple[int, int], tuple[np.ndarray, np.ndarray] | None] = {}  # (T_ab, information) per pair
        # A tracking frame aligns fewer of its points: one ICP per frame, not per keyframe pair
        self._track_icp_cfg = replace(self._icp_cfg, max_points=self.cfg.track_icp_max_points,
                                      levels=self.cfg.track_icp_levels)
        self.icp_used = 0
        self.runs = 0
        self.last: LocalBAResult | None = None  # the latest solve (for figures and diagnostics)

    def add_keyframe(self, kf_id: int, intrinsics: Intrinsics, depth: np.ndarray | None = None,
                     sigma_scale: float = 1.0) -> None:
        """Register a new keyframe (its dense metric depth when the run has depth; ``sigma_scale`` multiplies the
        projection sigma of its observations)."""
        kf_id = int(kf_id)
        self._intr[kf_id] = intrinsics
        self._sigma_scale[kf_id] = float(sigma_scale)
        if depth is not None:
            self._depth[kf_id] = depth
        if kf_id not in self._order:
            self._order.append(kf_id)

    def add_pair(self, a: int, b: int, kpts_a: np.ndarray, kpts_b: np.ndarray) -> None:
        """Geometric inlier matches between keyframes ``a`` and ``b`` (original pixel coordinates)."""
        if len(kpts_a):
            self._pairs.append((int(a), int(b), np.asarray(kpts_a, np.float64), np.asarray(kpts_b, np.float64)))

    def keyframes(self) -> set[int]:
        """Every keyframe the next solve may need a pose for: the window and the other ends of its pairs."""
        return set(self._order) | {p[0] for p in self._pairs} | {p[1] for p in self._pairs}

    def window(self) -> list[int]:
        return self._order[-self.cfg.window:]

    def _prune(self, window: set[int]) -> None:
        """Forget pairs that no longer touch the window, and depth / intrinsics nothing refers to any more."""
        self._pairs = [p for p in self._pairs if p[0] in window or p[1] in window]
        used = window | {p[0] for p in self._pairs} | {p[1] for p in self._pairs}
        self._order = [k for k in self._order if k in window]
        for d in (self._depth, self._intr, self._sigma_scale, self._clouds):
            for k in [k for k in d if k not in used and k not in window]:
                del d[k]
        self._icp = {ab: r for ab, r in self._icp.items() if ab[0] in used and ab[1] in used}

    def optimize(self, poses: dict[int, np.ndarray]) -> LocalBAResult | None:
        """One window solve from the current ``poses`` (camera-to-world, every keyframe the window's pairs touch).

        Returns None when there is nothing to optimise (fewer than two keyframes with enough observations)."""
        cfg = self.cfg
        win = [k for k in self.window() if k in poses]
        self._prune(set(self.window()))
        known = set(poses) & set(self._intr)
        pairs = [p for p in self._pairs if p[0] in known and p[1] in known]
        tr = build_tracks(pairs, cfg.cell_px, cfg.merge_px, cfg.min_views)
        if tr.num_tracks == 0 or len(win) < 2:
            return None
        img, uv, trk = tr.image, tr.uv, tr.track
        # Longest tracks first, at most max_landmarks of them.
        views = tr.views()
        keep_t = np.argsort(-views, kind="stable")[: cfg.max_landmarks]
        remap = np.full(tr.num_tracks, -1)
        remap[keep_t] = np.arange(len(keep_t))
        sel = remap[trk] >= 0
        img, uv, trk = img[sel], uv[sel], remap[trk[sel]]
        xn, uvu, z = self._measurements(img, uv)
        X, ok = self._init_landmarks(poses, img, xn, uvu, z, trk, int(keep_t.size))
        good = ok[trk]
        img, uv, xn, uvu, z, trk = img[good], uv[good], xn[good], uvu[good], z[good], trk[good]
        if len(img) == 0:
            return None
        order = {k: n for n, k in enumerate(sorted(set(img.tolist()) | set(win)))}
        counts = {int(k): int(c) for k, c in zip(*np.unique(img, return_counts=True))}
        opt = [k for k in win if counts.get(k, 0) >= cfg.min_observations]
        fixed = sorted({int(k) for k in np.unique(img)} - set(opt), key=order.get)
        while not fixed and len(opt) > 1:
            fixed.append(opt.pop(0))
        if not opt or not fixed:
            return None
        # Metric depth fixes the scale. Monocular with one fixed pose: the distance from it to the oldest optimised
        # keyframe is held (a RangeFactorPose3), so the map scale cannot drift in the window; that keyframe's
        # rotation and direction are still refined. Without a usable baseline it is fixed instead.
        scale = None
        if len(fixed) < 2 and not np.any(z > 0):
            d = float(np.linalg.norm(poses[opt[0]][:3, 3] - poses[fixed[0]][:3, 3]))
            if d > 1e-6:
                scale = (fixed[0], opt[0], d)
            elif len(opt) > 1:
                fixed.append(opt.pop(0))
            else:
                return None
        all_poses = {int(k): poses[int(k)] for k in np.unique(img)}
        rms0 = self._rms(all_poses, X, img, trk, uvu)
        # Gross outliers (wrong matches) are left out before the first solve: the kernels only bound their pull.
        # The gate of a keyframe whose start pose is off (all its observations reproject badly) widens with it.
        err0 = np.linalg.norm(project(all_poses, X[trk], img, self._intr) - uvu, axis=1)
        gate0 = np.full(len(err0), cfg.init_gate_px)
        for i in np.unique(img):
            s = img == i
            gate0[s] = max(cfg.init_gate_px, 2.5 * float(np.median(err0[s])))
        use0 = self._enough(err0 <= gate0, trk, z, len(X))
        icp = self._icp_factors(all_poses, set(opt), set(fixed)) if cfg.icp else []
        est, X1, use = self._solve(all_poses, X, img, trk, uvu, xn, z, opt, fixed, use0, scale,
                                   cfg.init_gate_px / cfg.outlier_px, icp)
        if est is None:
            return None
        # Re-gate against the solution, tightening geometrically down to outlier_px, and solve again.
        gate = cfg.init_gate_px
        while gate > cfg.outlier_px:
            gate = max(gate / cfg.gate_shrink, cfg.outlier_px)
            err = np.linalg.norm(project(est, X1[trk], img, self._intr) - uvu, axis=1)
            nxt = self._enough(use & (err <= gate), trk, z, len(X1))
            if np.array_equal(nxt, use) and gate > cfg.outlier_px:
                continue  # nothing gated: the final solve (the narrowest kernel) still comes
            est2, X2, _ = self._solve(est, X1, img, trk, uvu, xn, z, opt, fixed, nxt, scale, gate / cfg.outlier_px,
                                      icp)
            if est2 is None:
                break
            est, X1, use = est2, X2, nxt
        bad = use0 & ~use
        # A keyframe the gates left with too few observations is not refined (its solution is its weak prior).
        n_used = np.bincount(np.searchsorted(np.unique(img), img[use]), minlength=len(np.unique(img)))
        used_of = dict(zip(np.unique(img).tolist(), n_used.tolist()))
        opt = [k for k in opt if used_of.get(k, 0) >= cfg.min_observations]
        if not opt:
            return None
        self.runs += 1
        rms1 = self._rms(est, X1, img[use], trk[use], uvu[use])
        agree = {(a, b): info for a, b, T_ab, info in icp
                 if _chi2(invert_pose(est[a]) @ est[b], T_ab, info) <= cfg.icp_consistent_chi2}
        edges = self._edges(est, X1, img[use], trk[use], [k for k in fixed if k < min(opt)][-1:] + opt)
        self.last = LocalBAResult(
            {k: est[k] for k in opt}, fixed, edges, X1, img[use], trk[use], rms0, rms1, int(bad.sum()),
            {"landmarks": int(len(np.unique(trk[use]))), "observations": int(use.sum()),
             "depth_observations": int(np.count_nonzero(z[use] > 0)), "refused_matches": int(tr.refused),
             "icp_factors": len(icp), "icp_consistent": len(agree)},
            all_poses, {k: est[k] for k in fixed}, uv[use], agree)
        return self.last

    def _measurements(self, img: np.ndarray, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per observation: normalised (undistorted) coordinates, undistorted pixels (what the pinhole Cal3_S2
        factors measure) and depth from the keyframe's depth image (0 where unknown or out of range)."""
        xn, uvu, z = np.zeros_like(uv), np.zeros_like(uv), np.zeros(len(uv))
        lo, hi = self.depth_range
        for i in np.unique(img):
            s = img == i
            k = self._intr[int(i)]
            xn[s] = normalize_points(uv[s], k)
            uvu[s] = np.column_stack((k.fx * xn[s, 0] + k.cx, k.fy * xn[s, 1] + k.cy))
            d = self._depth.get(int(i))
            if d is not None:
                zi = depth_at(d, uv[s], (k.width, k.height))
                z[s] = np.where((zi > lo) & (zi < hi), zi, 0.0)
        return xn, uvu, z

    @staticmethod
    def _enough(use: np.ndarray, trk: np.ndarray, z: np.ndarray, n: int) -> np.ndarray:
        """``use`` without the observations of landmarks left with one observation (free along its ray) unless
        that observation has depth."""
        n_use = np.bincount(trk[use], minlength=n)
        n_dep = np.bincount(trk[use & (z > 0)], minlength=n)
        return use & ((n_use[trk] >= 2) | (n_dep[trk] >= 1))

    def _init_landmarks(self, poses, img, xn, uvu, z, trk, n) -> tuple[np.ndarray, np.ndarray]:
        """World points [n,3] and a validity mask. Candidates per track: the back-projected depth of its first, second
        and last observation with depth, and triangulations (current poses) of its first with its last, first with
        second and second-last with last observation; the candidate that reprojects within ``init_gate_px`` in the
        most observations wins (a wrong match then cannot place the landmark)."""
        rank = {k: r for r, k in enumerate(sorted(set(img.tolist())))}
        age = np.array([rank[int(i)] for i in img])
        cands: list[tuple[np.ndarray, np.ndarray]] = []
        by_age = np.lexsort((age, trk))  # per track, oldest keyframe first
        d = by_age[z[by_age] > 0]
        for pick in self._picks(trk[d], (0, 1, -1)):
            o = d[pick]
            X = np.zeros((n, 3))
            for i in np.unique(img[o]):
                s = o[img[o] == i]
                T = poses[int(i)]
                X[trk[s]] = np.column_stack((xn[s] * z[s, None], z[s])) @ T[:3, :3].T + T[:3, 3]
            ok = np.zeros(n, bool)
            ok[trk[o]] = True
            cands.append((X, ok))
        p0, p1, pm, p2 = self._picks(trk[by_age], (0, 1, -2, -1))
        for u, v in ((p0, p2), (p0, p1), (pm, p2)):
            cands.append(self._triangulate(poses, img, xn, trk, by_age[u], by_age[v], n))
        best_X, best_n = np.zeros((n, 3)), np.zeros(n, np.int64)
        for X, ok in cands:
            err = np.linalg.norm(project(poses, X[trk], img, self._intr) - uvu, axis=1)
            inl = np.bincount(trk[ok[trk] & (err <= self.cfg.init_gate_px)], minlength=n)
            better = inl > best_n
            best_X[better], best_n[better] = X[better], inl[better]
        return best_X, best_n >= 2

    @staticmethod
    def _picks(sorted_trk: np.ndarray, ranks: tuple[int, ...]) -> list[np.ndarray]:
        """For rows grouped by track (``sorted_trk``), the row of each given rank within every track (negative
        ranks count from the end; clipped to the track)."""
        if len(sorted_trk) == 0:
            return [np.zeros(0, np.int64) for _ in ranks]
        _, start, count = np.unique(sorted_trk, return_index=True, return_counts=True)
        return [start + (np.minimum(r, count - 1) if r >= 0 else np.maximum(count + r, 0)) for r in ranks]

    def _triangulate(self, poses, img, xn, trk, o0, o1, n) -> tuple[np.ndarray, np.ndarray]:
        """Landmarks of the tracks of observations ``o0`` and ``o1`` (two views each) by two-view triangulation."""
        X = np.zeros((n, 3))
        ok = np.zeros(n, bool)
        two = img[o0] != img[o1]
        o0, o1 = o0[two], o1[two]
        if len(o0) == 0:
            return X, ok
        for a, b in np.unique(np.column_stack((img[o0], img[o1])), axis=0):
            s = (img[o0] == a) & (img[o1] == b)
            Ta, Tb = poses[int(a)], poses[int(b)]
            T_ba = invert_pose(Tb) @ Ta  # camera a -> camera b
            Xa, v = triangulate(T_ba[:3, :3], T_ba[:3, 3], xn[o0[s]], xn[o1[s]], self.cfg.min_tri_angle_deg,
                                max_reproj=self.cfg.init_gate_px / self._intr[int(a)].fx)
            t = trk[o0[s]][v]
            X[t] = Xa[v] @ Ta[:3, :3].T + Ta[:3, 3]
            ok[t] = True
        return X, ok

    def _icp_factors(self, poses: dict[int, np.ndarray], opt: set[int], fixed: set[int]
                     ) -> list[tuple[int, int, np.ndarray, np.ndarray]]:
        """(a, b, T_ab, information) of the ICP between the depth images of every keyframe pair with matches that
        touches an optimised keyframe; computed once per pair from the poses of the first solve that needs it."""
        out = []
        for a, b in sorted({(p[0], p[1]) for p in self._pairs}):
            if not ({a, b} <= opt | fixed and {a, b} & opt):
                continue
            if (a, b) not in self._icp:
                self._icp[(a, b)] = self._run_icp(a, b, invert_pose(poses[a]) @ poses[b])
            r = self._icp[(a, b)]
            if r is not None:
                out.append((a, b, r[0], r[1]))
        return out

    def _cloud(self, k: int) -> DepthCloud | None:
        if k not in self._clouds and k in self._depth:
            self._clouds[k] = DepthCloud(self._depth[k], self._intr[k], self._icp_cfg, self.depth_range)
        return self._clouds.get(k)

    def _run_icp(self, a: int, b: int, T0: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """The ICP of keyframe b in a from ``T0`` (pose, information), or None where it cannot be trusted."""
        r = self._trusted_icp(self._cloud(a), self._cloud(b), T0)
        self.icp_used += int(r is not None)
        return r

    def icp_to_keyframe(self, kf_id: int, depth: np.ndarray, intr: Intrinsics, T_kc: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray] | None:
        """The ICP of a tracking frame's ``depth`` in keyframe ``kf_id`` (still in the window) from ``T_kc``:
        (camera-to-keyframe pose, information), or None as for a keyframe pair."""
        ca = self._cloud(int(kf_id))
        if ca is None or not ca.levels:
            return None
        cb = DepthCloud(depth, intr, self._track_icp_cfg, self.depth_range, grid=False)
        return self._trusted_icp(ca, cb, T_kc, (self.cfg.track_icp_iterations,))

    def _trusted_icp(self, ca: DepthCloud | None, cb: DepthCloud | None, T0: np.ndarray,
                     iterations: tuple[int, ...] | None = None) -> tuple[np.ndarray, np.ndarray] | None:
        """ICP of cloud b in a from ``T0``, or None where it cannot be trusted (no depth, too few points associated,
        or a correction beyond what the matches' pose can be off by)."""
        cfg = self.cfg
        if ca is None or cb is None or not ca.levels or not cb.levels:
            return None
        r = align(ca, cb, T0, iterations)
        if (r.inlier_fraction < cfg.icp_min_inlier_fraction or not np.any(r.information)
                or not np.all(np.isfinite(r.information))):
            return None
        d = invert_pose(T0) @ r.T_ab
        too_far = np.linalg.norm(d[:3, 3]) > cfg.icp_max_correction_m
        if too_far or rotation_angle_deg(d[:3, :3]) > cfg.icp_max_correction_deg:
            return None
        return r.T_ab, r.information

    def _solve(self, poses, X, img, trk, uvu, xn, z, opt, fixed, use, scale=None, widen=1.0, icp=()):
        """Levenberg-Marquardt over the window; (poses, landmarks, observation mask) or (None, None, None).
        ``widen``: the kernel width factor of this solve (it shrinks with the gate, down to ``kernel_k``), so a
        keyframe that starts several pixels off is pulled in rather than down-weighted as an outlier."""
        cfg = self.cfg
        k_eff = cfg.kernel_k * widen
        g = gtsam.NonlinearFactorGraph()
        v = gtsam.Values()
        proj_noise = {i: _robust(cfg.kernel, k_eff, gtsam.noiseModel.Isotropic.Sigma(
            2, cfg.sigma_px * self._sigma_scale.get(i, 1.0))) for i in self._intr}
        cal = {i: gtsam.Cal3_S2(k.fx, k.fy, 0.0, k.cx, k.cy) for i, k in self._intr.items()}
        for k in fixed + opt:
            v.insert(_x(k), gtsam.Pose3(poses[k]))
        tight = gtsam.noiseModel.Isotropic.Sigma(6, cfg.fixed_sigma)
        weak_sigmas = [cfg.weak_prior_sigma_rot] * 3 + [cfg.weak_prior_sigma_trans] * 3
        weak = gtsam.noiseModel.Diagonal.Sigmas(np.array(weak_sigmas))
        for k in fixed:
            g.push_back(gtsam.PriorFactorPose3(_x(k), gtsam.Pose3(poses[k]), tight))
        if scale is not None:
            a, b, d = scale
            # Not as tight as the pose priors: the distance is nonlinear in the second pose, and a stiffer factor
            # stalls Levenberg-Marquardt's first steps.
            noise = gtsam.noiseModel.Isotropic.Sigma(1, cfg.scale_sigma * d)
            g.push_back(gtsam.RangeFactorPose3(_x(a), _x(b), d, noise))
        for k in opt:
            g.push_back(gtsam.PriorFactorPose3(_x(k), gtsam.Pose3(poses[k]), weak))
        for a, b, T_ab, info in icp:
            noise = _robust("cauchy", cfg.icp_kernel_k * widen, gtsam.noiseModel.Gaussian.Information(info))
            g.push_back(gtsam.BetweenFactorPose3(_x(a), _x(b), gtsam.Pose3(T_ab), noise))
        used_l = np.unique(trk[use])
        for j in used_l:
            v.insert(_l(j), X[j])
        ray = np.sqrt(1.0 + xn[:, 0] ** 2 + xn[:, 1] ** 2)
        # Range sigmas on a 2 % log grid: one noise model per bin instead of one per factor.
        s_bin = np.rint(np.log(np.maximum(cfg.depth_sigma * z ** 2 * ray, 1e-9)) / 0.02).astype(np.int64)
        range_noise: dict[int, object] = {}
        for m in np.flatnonzero(use):
            i, j = int(img[m]), int(trk[m])
            g.push_back(gtsam.GenericProjectionFactorCal3_S2(uvu[m], proj_noise[i], _x(i), _l(j), cal[i]))
            if z[m] > 0:
                b = int(s_bin[m])
                noise = range_noise.get(b)
                if noise is None:
                    base = gtsam.noiseModel.Isotropic.Sigma(1, float(np.exp(0.02 * b)))
                    noise = range_noise[b] = _robust(cfg.kernel, k_eff, base)
                g.push_back(gtsam.RangeFactor3D(_x(i), _l(j), float(z[m] * ray[m]), noise))
        params = gtsam.LevenbergMarquardtParams()
        params.setMaxIterations(cfg.max_iters)
        params.setRelativeErrorTol(cfg.rel_error_tol)
        try:
            res = gtsam.LevenbergMarquardtOptimizer(g, v, params).optimize()
        except RuntimeError:  # indeterminate system (e.g. a landmark seen along one ray only)
            return None, None, None
        est = {k: res.atPose3(_x(k)).matrix() for k in fixed + opt}
        X1 = X.copy()
        for j in used_l:
            X1[j] = res.atPoint3(_l(j))
        return est, X1, use

    def _rms(self, poses, X, img, trk, uvu) -> float:
        err = np.linalg.norm(project(poses, X[trk], img, self._intr) - uvu, axis=1)
        err = err[np.isfinite(err)]
        return float(np.sqrt(np.mean(err ** 2))) if len(err) else float("inf")

    def _edges(self, est, X, img, trk, chain) -> list[tuple[int, int, np.ndarray, int, float]]:
        """Relative poses of consecutive keyframes in ``chain`` (the newest fixed one before the window, then the
        optimised ones), with the landmarks both see and the median landmark depth in the second."""
        out = []
        seen = {int(k): set(trk[img == k].tolist()) for k in chain}
        for a, b in zip(chain[:-1], chain[1:]):
            shared = len(seen[a] & seen[b])
            T = invert_pose(est[b])
            zb = (X[trk[img == b]] @ T[:3, :3].T + T[:3, 3])[:, 2]
            md = float(np.median(zb)) if len(zb) else 1.0
            out.append((a, b, invert_pose(est[a]) @ est[b], shared, md))
        return out
