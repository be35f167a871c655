"""Relative pose from two views: confidence-weighted essential matrix, ``recoverPose`` and degeneracy checks.

Conventions: ``x1 = R @ x0 + t`` maps camera-0 coordinates into camera 1; ``t`` has unit norm (monocular
two-view geometry has no scale). Points are normalised with each camera's intrinsics (and undistorted when
the intrinsics carry distortion), so the two cameras may differ.

The matcher's confidences are used twice: matches are sorted by confidence so PROSAC samples the best ones
first, and the final pose is refined by robust least squares on the Sampson error with confidence weights.
Degenerate motion is detected by comparing a homography with the essential matrix (GRIC, Torr 1998) and by
the rotation-compensated parallax: pure rotation / tiny parallax gives ``model="rotation"`` (t = 0),
a homography-dominated scene with real parallax gives ``model="planar"``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import cv2
import numpy as np

from dm_vo.config_merge import NON_NEGATIVE, POSITIVE, Range, at_least, one_of
from dm_vo.types import Intrinsics

_METHODS = {"prosac": cv2.USAC_PROSAC, "magsac": cv2.USAC_MAGSAC, "ransac": cv2.RANSAC}


@dataclass
class TwoViewConfig:
    """Essential-matrix estimation settings (thresholds in pixels of the original images)."""

    method: str = "prosac"  # prosac (confidence-ordered sampling) | magsac | ransac
    threshold_px: float = 1.0
    confidence: float = 0.9999
    max_iters: int = 5000
    min_matches: int = 12
    min_inliers: int = 12
    refine: bool = True  # confidence-weighted robust refinement of (R, t)
    refine_iters: int = 6
    refine_max_points: int = 400
    huber_px: float = 1.0
    rotation_parallax_deg: float = 0.1  # median compensated parallax below this: treat as pure rotation
    gric_sigma_px: float = 0.7  # noise level assumed by GRIC model selection
    min_spread_px: float = 8.0  # matches spread less than this across their minor axis are degenerate

    RANGES: ClassVar[dict] = {  # checked by dm_vo.config_merge.merge_config
        "method": one_of(*_METHODS), "threshold_px": POSITIVE, "confidence": Range(0, 1, lo_open=True),
        "max_iters": at_least(1), "min_matches": at_least(5), "min_inliers": at_least(5),
        "refine_iters": NON_NEGATIVE, "refine_max_points": at_least(1), "huber_px": POSITIVE,
        "rotation_parallax_deg": NON_NEGATIVE, "gric_sigma_px": POSITIVE, "min_spread_px": NON_NEGATIVE,
    }


@dataclass
class TwoViewResult:
    """Outcome of :func:`estimate_relative_pose`; ``ok`` is False when no usable motion was found."""

    ok: bool
    R: np.ndarray = field(default_factory=lambda: np.eye(3))
    t: np.ndarray = field(default_factory=lambda: np.zeros(3))
    inliers: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))  # over the input matches
    model: str = "failed"  # essential | planar | rotation | failed (| pnp: summary of a metric PnP pose)
    parallax_deg: float = 0.0  # median rotation-compensated parallax of the inliers
    rms_px: float = float("inf")  # RMS Sampson error of the inliers, pixels
    gric_h: float = float("nan")
    gric_e: float = float("nan")
    reason: str = ""

    @property
    def num_inliers(self) -> int:
        return int(np.count_nonzero(self.inliers))


def normalize_points(kpts: np.ndarray, intr: Intrinsics) -> np.ndarray:
    """Pixel coordinates [N,2] to normalised image coordinates [N,2] (undistorted when ``intr.dist`` is set)."""
    kpts = np.asarray(kpts, np.float64).reshape(-1, 2)
    if len(kpts) == 0:
        return kpts.copy()
    if intr.dist is not None:
        return cv2.undistortPoints(kpts.reshape(-1, 1, 2), intr.K, np.asarray(intr.dist, np.float64)).reshape(-1, 2)
    return np.column_stack(((kpts[:, 0] - intr.cx) / intr.fx, (kpts[:, 1] - intr.cy) / intr.fy))


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def essential_from_pose(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    return _skew(np.asarray(t, float).reshape(3)) @ R


def sampson_errors(E: np.ndarray, x0: np.ndarray, x1: np.ndarray) -> np.ndarray:
    """Signed Sampson distance of each correspondence (normalised coordinates) to the epipolar geometry E."""
    h0 = np.column_stack((x0, np.ones(len(x0))))
    h1 = np.column_stack((x1, np.ones(len(x1))))
    Ex0 = h0 @ E.T
    Etx1 = h1 @ E
    num = np.sum(h1 * Ex0, axis=1)
    den = Ex0[:, 0] ** 2 + Ex0[:, 1] ** 2 + Etx1[:, 0] ** 2 + Etx1[:, 1] ** 2
    return num / np.sqrt(np.maximum(den, 1e-30))


def homography_errors(H: np.ndarray, x0: np.ndarray, x1: np.ndarray) -> np.ndarray:
    """Symmetric transfer error (RMS of both directions) of each correspondence under H, normalised units."""
    def transfer(M, a):
        h = np.column_stack((a, np.ones(len(a)))) @ M.T
        w = np.where(np.abs(h[:, 2:]) < 1e-12, 1e-12, h[:, 2:])
        return h[:, :2] / w

    try:
        Hinv = np.linalg.inv(H)
    except np.linalg.LinAlgError:
        return np.full(len(x0), np.inf)
    e1 = np.sum((transfer(H, x0) - x1) ** 2, axis=1)
    e0 = np.sum((transfer(Hinv, x1) - x0) ** 2, axis=1)
    return np.sqrt(0.5 * (e0 + e1))


def gric(errors: np.ndarray, sigma: float, d: int, k: int, r: int = 4) -> float:
    """Geometric robust information criterion (Torr): lower is better. d: model manifold dim, k: parameters."""
    n = len(errors)
    rho = np.minimum((errors / sigma) ** 2, 2.0 * (r - d))
    return float(np.sum(rho) + np.log(r) * d * n + np.log(r * n) * k)


def compensated_parallax_deg(R: np.ndarray, x0: np.ndarray, x1: np.ndarray) -> np.ndarray:
    """Angle between each ray of camera 1 and the rotated ray of camera 0: zero for pure rotation."""
    f0 = np.column_stack((x0, np.ones(len(x0)))) @ R.T
    f1 = np.column_stack((x1, np.ones(len(x1))))
    c = np.sum(f0 * f1, axis=1) / (np.linalg.norm(f0, axis=1) * np.linalg.norm(f1, axis=1))
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def rotation_from_homography(H: np.ndarray) -> np.ndarray:
    """Closest rotation to a normalised-coordinate homography (exact for pure rotation, H ~ R)."""
    U, _, Vt = np.linalg.svd(H)
    R = U @ Vt
    if np.linalg.det(R) < 0:
        R = -R
    return R


def _find_essential(x0: np.ndarray, x1: np.ndarray, thr: float, cfg: TwoViewConfig) -> tuple[np.ndarray, np.ndarray] | None:
    """Robust essential matrix on confidence-sorted matches; falls back to other estimators on cv2.error.

    OpenCV 5.x can assert inside the 5-point solver on degenerate samples (collinear or motionless points):
    that is caught and the next method is tried; None means no estimator produced a model.
    """
    order = [cfg.method] + [m for m in ("magsac", "ransac") if m != cfg.method]
    for name in order:
        try:
            E, mask = cv2.findEssentialMat(
                x0, x1, np.eye(3), method=_METHODS[name], prob=cfg.confidence, threshold=thr, maxIters=cfg.max_iters
            )
        except cv2.error:
            continue
        if E is None or mask is None or E.shape[0] < 3 or not np.all(np.isfinite(E)):
            continue
        if E.shape[0] == 3:
            return E, np.abs(sampson_errors(E, x0, x1)) < thr
        # RANSAC may return several stacked solutions; keep the one with most inliers.
        best, best_n = None, -1
        for i in range(E.shape[0] // 3):
            Ei = E[3 * i : 3 * i + 3]
            n = int(np.count_nonzero(np.abs(sampson_errors(Ei, x0, x1)) < thr))
            if n > best_n:
                best, best_n = Ei, n
        inl = np.abs(sampson_errors(best, x0, x1)) < thr
        return best, inl
    return None


def _recover_pose(E: np.ndarray, x0: np.ndarray, x1: np.ndarray, mask: np.ndarray):
    """Decompose E and keep the (R, t) that puts most inliers in front of both cameras (as cv2.recoverPose,
    without its distance limit). Returns (R, unit t, cheirality-consistent inlier mask) or None."""
    try:
        R1, R2, t = cv2.decomposeEssentialMat(E)
    except cv2.error:
        return None
    t = t.reshape(3)
    idx = np.flatnonzero(mask)
    if len(idx) == 0:
        return None
    # The four decompositions are told apart on an evenly spaced subset (the vote is rarely close), then the
    # winner's cheirality mask is computed on every inlier.
    sub = idx if len(idx) <= 200 else idx[np.linspace(0, len(idx) - 1, 200).astype(int)]
    best, best_n = None, 0
    for R in (R1, R2):
        for tt in (t, -t):
            n = int(_cheirality(R, tt, x0[sub], x1[sub]).sum())
            if n > best_n:
                best, best_n = (R, tt), n
    if best is None:
        return None
    R, tt = best
    front = _cheirality(R, tt, x0[idx], x1[idx])
    m = np.zeros(len(x0), bool)
    m[idx[front]] = True
    return R, tt / np.linalg.norm(tt), m


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _tangent_basis(t: np.ndarray) -> np.ndarray:
    a = np.array([1.0, 0.0, 0.0]) if abs(t[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    b1 = _cross(t, a)
    b1 /= np.linalg.norm(b1)
    b2 = _cross(t, b1)
    return np.column_stack((b1, b2))


def _sampson_h(E: np.ndarray, h0: np.ndarray, h1: np.ndarray) -> np.ndarray:
    """Sampson distances for homogeneous points (precomputed, for the refinement's inner loop)."""
    Ex0 = h0 @ E.T
    Etx1 = h1 @ E
    num = np.einsum("ij,ij->i", h1, Ex0)
    den = Ex0[:, 0] ** 2 + Ex0[:, 1] ** 2 + Etx1[:, 0] ** 2 + Etx1[:, 1] ** 2
    return num / np.sqrt(np.maximum(den, 1e-30))


def _sampson_batch(Es: np.ndarray, h0: np.ndarray, h1: np.ndarray) -> np.ndarray:
    """Sampson distances [K,N] of N homogeneous correspondences under K essential matrices [K,3,3]."""
    Ex0 = h0 @ Es.transpose(0, 2, 1)  # [K,N,3]
    Etx1 = h1 @ Es
    num = np.sum(Ex0 * h1, axis=2)
    den = Ex0[..., 0] ** 2 + Ex0[..., 1] ** 2 + Etx1[..., 0] ** 2 + Etx1[..., 1] ** 2
    return num / np.sqrt(np.maximum(den, 1e-30))


def _huber_cost(a: np.ndarray, k: float) -> float:
    return float(np.sum(np.where(a <= k, 0.5 * a * a, k * (a - 0.5 * k))))


def refine_pose_weighted(
    R: np.ndarray, t: np.ndarray, x0: np.ndarray, x1: np.ndarray, weights: np.ndarray, scale_px: float,
    huber_px: float = 1.0, max_iters: int = 8,
) -> tuple[np.ndarray, np.ndarray]:
    """IRLS (Gauss-Newton) on the Sampson error over (R, unit t), weights = confidence x Huber.

    t stays on the unit sphere (2 dof in its tangent plane); each iteration re-linearises at the new pose.
    """
    t = t / np.linalg.norm(t)
    sw = np.sqrt(np.clip(np.asarray(weights, np.float64), 1e-3, None)) * scale_px
    h0 = np.column_stack((x0, np.ones(len(x0))))
    h1 = np.column_stack((x1, np.ones(len(x1))))
    eps = 1e-7
    eye5 = np.eye(5)

    def resid(Rp, tp):
        return sw * _sampson_h(_skew(tp) @ Rp, h0, h1)

    def step(Rc, tc, B, p):
        dR, _ = cv2.Rodrigues(p[:3].reshape(3, 1))
        tn = tc + B @ p[3:]
        return dR @ Rc, tn / np.linalg.norm(tn)

    r = resid(R, t)
    cost = _huber_cost(np.abs(r), huber_px)
    # Forward-difference Jacobian, all 5 perturbations in one batched Sampson evaluation.
    dRs = [cv2.Rodrigues(eps * eye5[k, :3].reshape(3, 1))[0] for k in range(3)]
    for _ in range(max_iters):
        B = _tangent_basis(t)
        Es = np.empty((5, 3, 3))
        for k in range(3):
            Es[k] = _skew(t) @ (dRs[k] @ R)
        for k in range(2):
            tn = t + eps * B[:, k]
            Es[3 + k] = _skew(tn / np.linalg.norm(tn)) @ R
        J = ((sw * _sampson_batch(Es, h0, h1)) - r).T / eps  # [N,5]
        a = np.abs(r)
        wh = np.where(a <= huber_px, 1.0, huber_px / np.maximum(a, 1e-12))
        A = J.T @ (wh[:, None] * J)
        try:
            delta = -np.linalg.solve(A + 1e-9 * np.trace(A) * eye5, J.T @ (wh * r))
        except np.linalg.LinAlgError:
            break
        R_new, t_new = step(R, t, B, delta)
        r_new = resid(R_new, t_new)
        cost_new = _huber_cost(np.abs(r_new), huber_px)
        if cost_new >= cost:
            break
        converged = cost - cost_new < 1e-6 * cost
        R, t, r, cost = R_new, t_new, r_new, cost_new
        if converged:
            break
    return R, t


def _cheirality(R: np.ndarray, t: np.ndarray, x0: np.ndarray, x1: np.ndarray) -> np.ndarray:
    """Points triangulated in front of both cameras (midpoint method, no distance limit)."""
    f0 = np.column_stack((x0, np.ones(len(x0))))
    f1 = np.column_stack((x1, np.ones(len(x1))))
    a = f0 @ R.T  # camera-0 rays in camera-1 frame: lambda0 * a + t = lambda1 * f1
    # Solve [a, -f1] [l0, l1]^T = -t per point (least squares, 2x2 normal equations).
    aa = np.einsum("ij,ij->i", a, a)
    bb = np.einsum("ij,ij->i", f1, f1)
    ab = np.einsum("ij,ij->i", a, f1)
    at = a @ t
    bt = f1 @ t
    det = aa * bb - ab * ab
    det = np.where(np.abs(det) < 1e-15, 1e-15, det)
    l0 = (-at * bb + ab * bt) / det
    l1 = (aa * bt - ab * at) / det
    return (l0 > 0) & (l1 > 0)


def estimate_relative_pose(
    kpts0: np.ndarray,
    kpts1: np.ndarray,
    confidence: np.ndarray | None,
    intr0: Intrinsics,
    intr1: Intrinsics,
    config: TwoViewConfig | None = None,
    refine: bool | None = None,
    select_model: bool = True,
) -> TwoViewResult:
    """Relative pose of camera 1 w.r.t. camera 0 from pixel matches, weighted by match confidence.

    ``refine`` overrides ``config.refine``: VO skips the weighted refinement on plain tracking frames (their
    metric pose comes from PnP) and refines only the relative poses that become keyframe edges.
    ``select_model=False`` skips the homography / GRIC comparison (no planar model, rotation only from the
    parallax test): for depth runs' tracking frames, whose pose PnP fixes anyway.
    """
    cfg = config or TwoViewConfig()
    do_refine = cfg.refine if refine is None else bool(refine)
    n = len(kpts0)
    empty = np.zeros(n, bool)
    if n < max(cfg.min_matches, 6):
        return TwoViewResult(False, inliers=empty, reason=f"{n} matches < {cfg.min_matches}")
    conf = np.ones(n) if confidence is None else np.asarray(confidence, np.float64).reshape(-1)
    x0_all = normalize_points(kpts0, intr0)
    x1_all = normalize_points(kpts1, intr1)
    finite = np.all(np.isfinite(x0_all), axis=1) & np.all(np.isfinite(x1_all), axis=1) & np.isfinite(conf)
    # PROSAC needs matches ordered by decreasing quality.
    order = np.argsort(-np.where(finite, conf, -np.inf), kind="stable")[: int(finite.sum())]
    x0, x1, w = x0_all[order], x1_all[order], conf[order]
    if len(order) < max(cfg.min_matches, 6):
        return TwoViewResult(False, inliers=empty, reason="too few finite matches")
    if _minor_spread(x0) * intr0.fx < cfg.min_spread_px or _minor_spread(x1) * intr1.fx < cfg.min_spread_px:
        return TwoViewResult(False, inliers=empty, reason="matches are (nearly) collinear")
    focal = 0.25 * (intr0.fx + intr0.fy + intr1.fx + intr1.fy)
    thr = cfg.threshold_px / focal

    def scatter(mask_sorted: np.ndarray) -> np.ndarray:
        out = np.zeros(n, bool)
        out[order[mask_sorted]] = True
        return out

    found = _find_essential(x0, x1, thr, cfg)
    sigma = cfg.gric_sigma_px / focal
    rec = None
    if found is not None:
        E, inl = found
        rec = _recover_pose(E, x0, x1, inl)
    if rec is None or int(rec[2].sum()) < cfg.min_inliers:
        # No cheirality-consistent motion: a static camera or pure rotation makes E degenerate.
        rot = _rotation_only(x0, x1, thr, sigma, cfg)
        if rot is not None:
            R, inl, par, gh = rot
            return TwoViewResult(True, R, np.zeros(3), scatter(inl), "rotation", par, gric_h=gh,
                                 reason="essential matrix degenerate; the motion is a rotation")
        why = "essential matrix estimation failed" if found is None else "too few cheirality-consistent inliers"
        return TwoViewResult(False, inliers=empty, reason=why)
    R, t, inl = rec
    if do_refine and inl.sum() >= 8:
        relaxed = np.abs(sampson_errors(essential_from_pose(R, t), x0, x1)) < 2 * thr
        # Matches are sorted by confidence: the most confident ones carry the refinement (bounded cost).
        relaxed[np.flatnonzero(relaxed)[cfg.refine_max_points:]] = False
        R, t = refine_pose_weighted(R, t, x0[relaxed], x1[relaxed], w[relaxed], focal, cfg.huber_px, cfg.refine_iters)
        inl = (np.abs(sampson_errors(essential_from_pose(R, t), x0, x1)) < thr) & _cheirality(R, t, x0, x1)
        if int(inl.sum()) < cfg.min_inliers:
            return TwoViewResult(False, inliers=empty, reason="refinement lost the inliers")
    E = essential_from_pose(R, t)
    e_err = np.abs(sampson_errors(E, x0, x1))
    # GRIC on the essential inliers: is a homography (rotation or plane) the better explanation?
    H = _homography(x0[inl], x1[inl], thr, iters=300) if select_model else None
    gric_e = gric(e_err[inl], sigma, d=3, k=5) if select_model else float("nan")
    gric_h = gric(homography_errors(H, x0[inl], x1[inl]), sigma, d=2, k=8) if H is not None else float("inf")
    rms = float(np.sqrt(np.mean(e_err[inl] ** 2)) * focal)
    par = float(np.median(compensated_parallax_deg(R, x0[inl], x1[inl])))
    if par < cfg.rotation_parallax_deg:
        if H is not None and gric_h < gric_e:
            R = rotation_from_homography(H)
        # Cheirality means nothing without translation: the inliers are the matches the rotation explains.
        inl = compensated_parallax_deg(R, x0, x1) < np.degrees(2.0 * thr)
        return TwoViewResult(True, R, np.zeros(3), scatter(inl), "rotation", par, rms, gric_h, gric_e,
                             "parallax too small for translation")
    model = "essential"
    if gric_h < gric_e:
        # Planar scene: the 5-point solution is ambiguous in noise; prefer a homography decomposition that
        # keeps the points in front of the plane's visible side, when it explains the matches as well.
        model = "planar"
        cand = _planar_pose(H, x0[inl], x1[inl])
        if cand is not None:
            Rp, tp = cand
            ep = np.abs(sampson_errors(essential_from_pose(Rp, tp), x0[inl], x1[inl]))
            if np.sqrt(np.mean(ep**2)) * focal < 1.5 * max(rms, 0.3 * cfg.threshold_px):
                R, t = Rp, tp
                par = float(np.median(compensated_parallax_deg(R, x0[inl], x1[inl])))
    return TwoViewResult(True, R, t / np.linalg.norm(t), scatter(inl), model, par, rms, gric_h, gric_e)


def _planar_pose(H: np.ndarray, x0: np.ndarray, x1: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """(R, unit t) from a homography decomposition with all points on the plane's visible side, else None."""
    try:
        n, Rs, ts, normals = cv2.decomposeHomographyMat(H, np.eye(3))
        keep = cv2.filterHomographyDecompByVisibleRefpoints(
            Rs, normals, x0.reshape(-1, 1, 2).astype(np.float32), x1.reshape(-1, 1, 2).astype(np.float32)
        )
    except cv2.error:
        return None
    if keep is None or len(keep) == 0:
        return None
    best, best_cost = None, np.inf
    for i in np.ravel(keep):
        t = np.asarray(ts[i], np.float64).reshape(3)
        if np.linalg.norm(t) < 1e-9:
            continue
        t = t / np.linalg.norm(t)
        R = np.asarray(Rs[i], np.float64)
        if _cheirality(R, t, x0, x1).mean() < 0.9:
            continue
        cost = float(np.mean(sampson_errors(essential_from_pose(R, t), x0, x1) ** 2))
        if cost < best_cost:
            best, best_cost = (R, t), cost
    return best


def _minor_spread(x: np.ndarray) -> float:
    """Standard deviation of 2-D points along their minor principal axis (0 for collinear points)."""
    c = x - x.mean(axis=0)
    return float(np.sqrt(max(np.linalg.eigvalsh(c.T @ c / len(x))[0], 0.0)))


def _homography(x0: np.ndarray, x1: np.ndarray, thr: float, iters: int) -> np.ndarray | None:
    if len(x0) < 4:
        return None
    try:
        H, _ = cv2.findHomography(x0, x1, cv2.USAC_MAGSAC, 2.0 * thr, maxIters=iters, confidence=0.999)
    except cv2.error:
        return None
    return H if H is not None and np.all(np.isfinite(H)) else None


def _rotation_only(x0, x1, thr, sigma, cfg: TwoViewConfig):
    """(R, inliers, parallax, GRIC) when a homography that is a rotation explains the matches, else None."""
    H = _homography(x0, x1, thr, iters=1000)
    if H is None:
        return None
    R = rotation_from_homography(H)
    # Inliers of the rotation itself (x1 ~ R x0), not of the general homography.
    inl = compensated_parallax_deg(R, x0, x1) < np.degrees(2.0 * thr)
    if inl.sum() < cfg.min_inliers:
        return None
    par = float(np.median(compensated_parallax_deg(R, x0[inl], x1[inl])))
    if par >= cfg.rotation_parallax_deg:
        return None
    return R, inl, par, gric(homography_errors(H, x0, x1), sigma, d=2, k=8)
