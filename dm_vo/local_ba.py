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
  images (``dm_vo.local_ba_icp`` over ``dm_vo.geometry.icp``; information only on the directions the surfaces
  constrain), Cauchy kernel widened with the gates. A pair whose ICP the solution agrees with is returned with its
  information for the pose graph.

Landmarks start (``dm_vo.local_ba_landmarks``) from depth (an observation with valid depth, back-projected with the
current pose) or from two-view triangulation (``dm_vo.geometry.triangulate``) with the current poses: of a few such
candidates per track, the one that most observations agree with (depth first on a tie). With ``structure_init``
(monocular keyframes) the landmarks found that way start from the observing keyframes' sparse structure where it
agrees as well, the depth the frontend tracks with. Observations reprojecting worse than
``init_gate_px`` at the start are left out (gross outliers: a robust kernel only bounds their pull); after each solve
the gate is tightened (/``gate_shrink``, down to ``outlier_px``) against the solution and the window is solved again
from it, the kernel width shrinking with the gate (``kernel_k`` x gate / ``outlier_px``: graduated, so a badly
started keyframe is pulled in, not written off).
The result gives the refined window poses, the refined landmarks (which ``dm_vo.tracking.local_map`` tracks the
frames between keyframes against), and, for the pose graph, the relative poses of consecutive keyframes with the
number of landmarks they share.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import gtsam
import numpy as np

from dm_vo.geometry.rolling_shutter import is_rolling, rectify_points
from dm_vo.geometry.scale import SparseDepth, depth_at
from dm_vo.geometry.transforms import invert_pose
from dm_vo.geometry.two_view import normalize_points
from dm_vo.local_ba_config import LocalBAConfig
from dm_vo.local_ba_icp import KeyframeICP
from dm_vo.local_ba_landmarks import init_landmarks, project
from dm_vo.tracks import build_tracks, select_tracks
from dm_vo.types import CameraVelocity, Intrinsics

VelocityOf = Callable[[], "CameraVelocity | None"]
StructureOf = Callable[[], "SparseDepth | None"]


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
        self._velocity: dict[int, VelocityOf] = {}  # rolling-shutter keyframes: their velocity, read at each solve
        self._structure: dict[int, StructureOf] = {}  # keyframes without depth: their sparse structure, read per solve
        self._pairs: list[tuple[int, int, np.ndarray, np.ndarray]] = []
        self._icp = KeyframeICP(self.cfg, depth_range, self._depth, self._intr)
        self.runs = 0
        self.last: LocalBAResult | None = None  # the latest solve (for figures and diagnostics)

    def add_keyframe(self, kf_id: int, intrinsics: Intrinsics, depth: np.ndarray | None = None,
                     sigma_scale: float = 1.0, velocity: VelocityOf | None = None,
                     structure: StructureOf | None = None) -> None:
        """Register a new keyframe (its dense metric depth when the run has depth; ``sigma_scale`` multiplies the
        projection sigma of its observations; ``velocity()``: its camera velocity or None, read at every solve:
        the frontend replaces it by a central difference once the next frame is tracked; ``structure()``: without
        depth, its current sparse structure or None, also read at every solve)."""
        kf_id = int(kf_id)
        self._intr[kf_id] = intrinsics
        self._sigma_scale[kf_id] = float(sigma_scale)
        mode = self.cfg.rolling_shutter
        if velocity is not None and intrinsics.readout_s > 0.0 and (mode == "all" or (mode == "rgbd" and
                                                                                     depth is not None)):
            self._velocity[kf_id] = velocity
        if depth is not None:
            self._depth[kf_id] = depth
        elif structure is not None:
            self._structure[kf_id] = structure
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
        for d in (self._depth, self._intr, self._sigma_scale, self._velocity, self._structure):
            for k in [k for k in d if k not in used and k not in window]:
                del d[k]
        self._icp.prune(used | window)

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
        keep_t = select_tracks(tr, cfg.max_landmarks, win, cfg.keyframe_landmarks)
        remap = np.full(tr.num_tracks, -1)
        remap[keep_t] = np.arange(len(keep_t))
        sel = remap[trk] >= 0
        img, uv, trk = img[sel], uv[sel], remap[trk[sel]]
        xn, uvu, z = self._measurements(img, uv)
        # With structure_init the same landmarks start where they can from the keyframes' own structure (the depth
        # the frontend tracks with); a track too parallel to triangulate stays out, its depth would be free.
        z_start = np.where(z > 0, z, self._structure_depth(img, uv)) if cfg.structure_init and self._structure else None
        X, ok = init_landmarks(poses, img, xn, uvu, z, trk, int(keep_t.size), self._intr, cfg.init_gate_px,
                               cfg.min_tri_angle_deg, z_start)
        good = ok[trk]
        img, uv, xn, uvu, z, trk = img[good], uv[good], xn[good], uvu[good], z[good], trk[good]
        if len(img) == 0:
            return None
        self._rectify(poses, X, img, uv, trk, xn, uvu, z)
        order = {k: n for n, k in enumerate(sorted(set(img.tolist()) | set(win)))}
        counts = {int(k): int(c) for k, c in zip(*np.unique(img, return_counts=True))}
        opt = [k for k in win if counts.get(k, 0) >= cfg.min_observations]
        # A window keyframe with fewer observations is left out of this solve: held fixed at its unrefined pose it
        # would become the window's gauge, and every other keyframe would follow it.
        seen = ~np.isin(img, [k for k in win if k not in opt])
        img, uv, xn, uvu, z, trk = img[seen], uv[seen], xn[seen], uvu[seen], z[seen], trk[seen]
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
        icp = (self._icp.factors([(p[0], p[1]) for p in self._pairs], all_poses, set(opt), set(fixed))
               if cfg.icp else [])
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

    def _rectify(self, poses: dict[int, np.ndarray], X: np.ndarray, img: np.ndarray, uv: np.ndarray, trk: np.ndarray,
                 xn: np.ndarray, uvu: np.ndarray, z: np.ndarray) -> None:
        """In place: the observations of rolling-shutter keyframes with a known velocity moved to the keyframe's
        timestamp (``dm_vo.geometry.rolling_shutter``), each at its measured depth or, without one, at its
        landmark's start depth, so the factors see one camera pose per keyframe."""
        for i in np.unique(img):
            get = self._velocity.get(int(i))
            vel = get() if get is not None else None
            k = self._intr[int(i)]
            if not is_rolling(k, vel):
                continue
            s = np.flatnonzero(img == i)
            T = invert_pose(poses[int(i)])
            d = np.where(z[s] > 0, z[s], (X[trk[s]] @ T[:3, :3].T + T[:3, 3])[:, 2])
            ahead = d > 1e-6
            s = s[ahead]
            Xt = rectify_points(uv[s], d[ahead], k, vel)
            front = Xt[:, 2] > 1e-6
            s, Xt = s[front], Xt[front]
            xn[s] = Xt[:, :2] / Xt[:, 2:3]
            uvu[s] = np.column_stack((k.fx * xn[s, 0] + k.cx, k.fy * xn[s, 1] + k.cy))
            z[s] = np.where(z[s] > 0, Xt[:, 2], 0.0)

    @staticmethod
    def _enough(use: np.ndarray, trk: np.ndarray, z: np.ndarray, n: int) -> np.ndarray:
        """``use`` without the observations of landmarks left with one observation (free along its ray) unless
        that observation has depth."""
        n_use = np.bincount(trk[use], minlength=n)
        n_dep = np.bincount(trk[use & (z > 0)], minlength=n)
        return use & ((n_use[trk] >= 2) | (n_dep[trk] >= 1))

    def icp_to_keyframe(self, kf_id: int, depth: np.ndarray, intr: Intrinsics, T_kc: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray] | None:
        """The ICP of a tracking frame's ``depth`` in keyframe ``kf_id`` (still in the window) from ``T_kc``:
        (camera-to-keyframe pose, information), or None where it cannot be trusted (``KeyframeICP``)."""
        return self._icp.to_keyframe(kf_id, depth, intr, T_kc)

    @property
    def icp_used(self) -> int:
        """Keyframe-pair ICPs trusted so far."""
        return self._icp.used

    def _structure_depth(self, img: np.ndarray, uv: np.ndarray) -> np.ndarray:
        """Per observation: the depth of its keyframe's own sparse structure there (keyframes without depth, map
        units; 0 where the structure has no point within ``merge_px``)."""
        zs = np.zeros(len(uv))
        for i in np.unique(img):
            get = self._structure.get(int(i))
            sp = get() if get is not None else None
            if sp is not None and len(sp):
                s = img == i
                zs[s] = sp.lookup(uv[s], self.cfg.merge_px)
        return zs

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
