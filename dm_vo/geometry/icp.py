"""Point-to-plane ICP between two depth images (projective association, coarse to fine; no I/O).

Depth does not blur with fast motion the way colour does, so two RGB-D keyframes can be aligned by their surfaces
where their keypoints are few or poorly placed. ``DepthCloud`` turns a depth image into metric points and normals
on a pyramid, rectified onto a pinhole grid (distorted cameras such as TUM's associate correctly); ``align``
refines the pose of one cloud in the other by Gauss-Newton on point-to-plane distances, robustly weighted, and
returns the information matrix of the result in GTSAM's ``Pose3`` tangent (rotation, translation; right
perturbation) so it can enter a factor graph.

The information is the Gauss-Newton Hessian scaled by the a-posteriori variance of the residuals (the depth noise
model only sets relative weights) and capped at ``effective_points`` independent points: neighbouring pixels'
depth errors are correlated, so hundreds of thousands of residuals are not that many measurements.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from dm_vo.geometry.two_view import normalize_points
from dm_vo.types import Intrinsics


@dataclass
class ICPConfig:
    levels: int = 3  # pyramid levels (each halves the grid)
    step: int = 2  # grid step of the finest level, in depth pixels
    iterations: tuple[int, ...] = (8, 5, 4)  # Gauss-Newton iterations per level, finest first
    max_points: int = 20000  # a source cloud's points per level in ``align`` (a regular subsample beyond)
    max_dist: float = 0.05  # associations off the plane by more than this (metres) are rejected at the coarsest
    min_dist: float = 0.01  # level, the gate halving per finer level down to this
    max_normal_deg: float = 30.0  # ... and pairs whose normals differ more
    sigma0: float = 0.0005  # depth noise at zero range (metres) ...
    sigma_z2: float = 0.003  # ... plus this x z^2: relative weights of the residuals
    huber_k: float = 2.0  # Huber kernel on the weighted residual
    effective_points: float = 500.0  # the information counts at most this many independent points
    # ... and residuals at least this fraction of the noise model's variance: exact (rendered, unquantised) depth
    # fits to 1e-11 of it, an information of 1e17 next to the weak directions' 1 that no solver can invert
    # (quantised 16-bit millimetre depth: 1e-4 to 2e-3)
    min_variance_factor: float = 1e-4
    # Degenerate geometry (a wall, a corridor) leaves directions the surfaces hardly constrain, where the minimum
    # is decided by depth quantisation and edges rather than by the motion: the information keeps only the
    # directions within this ratio of the best-constrained one (eigenvalues, rotation scaled by the median depth)
    max_condition: float = 100.0
    max_jump: float = 0.05  # a depth discontinuity (relative jump to a neighbour) has no normal
    # Normals of noisy depth (a depth camera's, not a renderer's) come from the depth smoothed by a bilateral filter,
    # which keeps edges but rounds corners: only where the depth's noise measure at 1 m (mean |second difference|
    # / z^2: rendered 0.05-0.2 mm, TUM's Kinect 1.5 mm) reaches smooth_above_m
    smooth_above_m: float = 0.0005
    normal_smooth_px: float = 2.0  # spatial sigma in depth pixels (0: never smoothed)
    normal_smooth_m: float = 0.03  # depth sigma (metres)


@dataclass
class ICPResult:
    T_ab: np.ndarray  # [4,4] pose of the source camera b in the target camera a (X_a = T_ab X_b)
    information: np.ndarray  # [6,6] on (rotation, translation), right perturbation of T_ab (weak directions ~0)
    inliers: int  # associated points at the finest level
    inlier_fraction: float  # ... of the source points that project into the target
    rms: float  # point-to-plane RMS of the inliers (metres)
    converged: bool


@dataclass
class _Level:
    points: np.ndarray  # [M,3] valid points with a normal, camera frame
    normals: np.ndarray  # [M,3]
    # The same points scattered onto the level's pinhole grid (projective lookup; None in a source-only cloud)
    grid_v: np.ndarray | None  # [h,w,3]
    grid_n: np.ndarray | None  # [h,w,3]
    grid_ok: np.ndarray | None  # [h,w] bool
    K: tuple[float, float, float, float] | None  # fx, fy, cx, cy of the grid


class DepthCloud:
    """A depth image ([H,W] metres, 0 = invalid; any resolution) as points and normals on a pyramid. ``grid``:
    also the projective lookup grids a target needs (a cloud that is only ever a source skips them)."""

    def __init__(self, depth: np.ndarray, intr: Intrinsics, cfg: ICPConfig | None = None,
                 depth_range: tuple[float, float] = (0.05, 50.0), grid: bool = True):
        self.cfg = cfg or ICPConfig()
        self.has_grid = bool(grid)
        depth = np.asarray(depth, np.float64)
        h, w = depth.shape[:2]
        sx, sy = w / intr.width, h / intr.height
        lo, hi = depth_range
        depth = np.where(np.isfinite(depth) & (depth > lo) & (depth < hi), depth, 0.0)
        smooth = depth
        self.noise_1m = depth_noise(depth)
        if self.cfg.normal_smooth_px > 0 and self.noise_1m >= self.cfg.smooth_above_m:
            d = int(2 * np.ceil(2 * self.cfg.normal_smooth_px) + 1)
            smooth = cv2.bilateralFilter(depth.astype(np.float32), d, self.cfg.normal_smooth_m,
                                         self.cfg.normal_smooth_px).astype(np.float64)
            smooth[depth == 0] = 0.0
        self.levels: list[_Level] = []
        for lev in range(self.cfg.levels):
            step = self.cfg.step * 2 ** lev
            if h // step < 8 or w // step < 8:
                break
            self.levels.append(self._level(depth, smooth, intr, step, sx, sy))

    def _level(self, depth, smooth, intr, step, sx, sy) -> _Level:
        cfg = self.cfg
        vv, uu = np.mgrid[step // 2: depth.shape[0]: step, step // 2: depth.shape[1]: step]
        z = depth[vv, uu]
        px = np.column_stack((((uu + 0.5) / sx - 0.5).ravel(), ((vv + 0.5) / sy - 0.5).ravel()))
        xn = normalize_points(px, intr).reshape(*z.shape, 2)
        V = np.dstack((xn[..., 0] * z, xn[..., 1] * z, z))
        ok = z > 0
        zs = smooth[vv, uu]
        Vs = np.dstack((xn[..., 0] * zs, xn[..., 1] * zs, zs))
        dx, dy = np.zeros_like(V), np.zeros_like(V)
        dx[:, 1:-1] = Vs[:, 2:] - Vs[:, :-2]
        dy[1:-1] = Vs[2:] - Vs[:-2]
        nb = np.zeros_like(ok)
        zc = z[1:-1, 1:-1]
        jump = cfg.max_jump * zc
        nb[1:-1, 1:-1] = ((z[2:, 1:-1] > 0) & (z[:-2, 1:-1] > 0) & (z[1:-1, 2:] > 0) & (z[1:-1, :-2] > 0)
                          & (np.abs(z[2:, 1:-1] - z[:-2, 1:-1]) <= jump) & (np.abs(z[1:-1, 2:] - z[1:-1, :-2]) <= jump))
        n = np.cross(dx, dy)
        norm = np.linalg.norm(n, axis=-1)
        ok &= nb & (norm > 0)
        n = n / np.maximum(norm, 1e-12)[..., None]
        n *= -np.sign(np.sum(n * V, axis=-1, keepdims=True))  # towards the camera
        pts, nrm = V[ok], n[ok]
        f32 = np.float32  # halves what a window of keyframes keeps (about 5 MB a 640x480 keyframe)
        if not self.has_grid:
            return _Level(pts.astype(f32), nrm.astype(f32), None, None, None, None)
        # The level's pinhole grid: image pixels per cell = step / s (the nominal focal length, no distortion).
        cell_x, cell_y = step / sx, step / sy
        K = (intr.fx / cell_x, intr.fy / cell_y, (intr.cx + 0.5) / cell_x - 0.5, (intr.cy + 0.5) / cell_y - 0.5)
        gh, gw = z.shape
        grid_v, grid_n = np.zeros((gh, gw, 3)), np.zeros((gh, gw, 3))
        grid_ok = np.zeros((gh, gw), bool)
        u, v, inside = _project(pts, K, gw, gh)
        order = np.argsort(-pts[inside, 2], kind="stable")  # far first: the nearest point of a cell is written last
        idx = np.flatnonzero(inside)[order]
        grid_v[v[idx], u[idx]] = pts[idx]
        grid_n[v[idx], u[idx]] = nrm[idx]
        grid_ok[v[idx], u[idx]] = True
        return _Level(pts.astype(f32), nrm.astype(f32), grid_v.astype(f32), grid_n.astype(f32), grid_ok, K)


def depth_noise(depth: np.ndarray) -> float:
    """A depth image's noise at 1 m (metres): the mean |second difference| along rows over z^2, discontinuities
    left out. Only a measure for telling noisy sensors from exact depth, not a calibrated sigma."""
    c, lft, rgt = depth[:, 1:-1], depth[:, :-2], depth[:, 2:]
    e = np.abs(lft - 2.0 * c + rgt)
    ok = (c > 0) & (lft > 0) & (rgt > 0) & (e < 0.05 * c)
    return float(np.mean(e[ok] / c[ok] ** 2)) if ok.any() else 0.0


def _project(p: np.ndarray, K, w: int, h: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    z = p[:, 2]
    front = z > 1e-6
    zs = np.where(front, z, 1.0)
    u = np.rint(K[0] * p[:, 0] / zs + K[2]).astype(np.int64)
    v = np.rint(K[1] * p[:, 1] / zs + K[3]).astype(np.int64)
    inside = front & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    return np.where(inside, u, 0), np.where(inside, v, 0), inside


def _subsample(n: int, m: int) -> np.ndarray:
    return np.arange(n) if n <= m else np.linspace(0, n - 1, m).astype(np.int64)


def _exp(xi: np.ndarray) -> np.ndarray:
    """SE(3) exponential of (rotation, translation) (first order in the translation's coupling is enough for the
    small Gauss-Newton steps it is used for)."""
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.asarray(xi[:3], np.float64).reshape(3, 1))[0]
    T[:3, 3] = xi[3:]
    return T


def align(target: DepthCloud, source: DepthCloud, T_ab: np.ndarray,
          iterations: tuple[int, ...] | None = None) -> ICPResult:
    """Refine ``T_ab`` (source camera b in target camera a) by point-to-plane ICP, coarse to fine, over the
    levels both clouds have; ``iterations`` per level, finest first (None: the target's ``cfg.iterations``)."""
    if not target.has_grid:
        raise ValueError("align: the target cloud was built without its lookup grids (grid=False)")
    cfg = target.cfg
    iterations = tuple(iterations or cfg.iterations)
    T = np.asarray(T_ab, np.float64).copy()
    cos_max = np.cos(np.radians(cfg.max_normal_deg))
    n_levels = min(len(target.levels), len(source.levels))
    if n_levels == 0:
        return ICPResult(T, np.zeros((6, 6)), 0, 0.0, float("inf"), False)
    converged = False
    for lev in reversed(range(n_levels)):
        tl, sl = target.levels[lev], source.levels[lev]
        sel = _subsample(len(sl.points), source.cfg.max_points)  # (the source's own setting)
        P, Nb = sl.points[sel], sl.normals[sel]
        iters = iterations[min(lev, len(iterations) - 1)]
        # The gate follows the target's whole pyramid: a source with fewer levels starts at a finer gate.
        gate = max(cfg.max_dist / 2 ** (len(target.levels) - 1 - lev), cfg.min_dist)
        for _ in range(iters):
            H, g, stats = _normal_equations(tl, P, Nb, T, gate, cfg, cos_max)
            if stats[0] < 6 or not np.all(np.isfinite(H)) or not np.all(np.isfinite(g)):
                return ICPResult(T, np.zeros((6, 6)), stats[0], stats[1], stats[2], False)
            xi = _constrained_step(H, g, stats[3], cfg.max_condition)
            T = T @ _exp(xi)
            converged = float(np.linalg.norm(xi[:3])) < 1e-6 and float(np.linalg.norm(xi[3:])) < 1e-6
            if converged and lev == 0:
                break
    # The loop ends on the finest level: its points and gate give the information at the final pose.
    H, _, stats = _normal_equations(tl, P, Nb, T, gate, cfg, cos_max, information=True)
    return ICPResult(T, H, stats[0], stats[1], stats[2], converged)


def _normal_equations(tl: _Level, P: np.ndarray, Nb: np.ndarray, T: np.ndarray, gate: float, cfg: ICPConfig,
                      cos_max: float, information: bool = False):
    """Gauss-Newton system of the point-to-plane residuals at ``T`` (right perturbation), and (inliers, inlier
    fraction, RMS). With ``information`` the Hessian is returned scaled to an information matrix."""
    R, t = T[:3, :3], T[:3, 3]
    pa = P @ R.T + t
    gh, gw = tl.grid_ok.shape
    u, v, inside = _project(pa, tl.K, gw, gh)
    m = inside & tl.grid_ok[v, u]
    n_in = int(np.count_nonzero(inside))
    q, na = tl.grid_v[v[m], u[m]], tl.grid_n[v[m], u[m]]
    pm, nbm, Pm = pa[m], Nb[m] @ R.T, P[m]
    d = pm - q
    r = np.einsum("ij,ij->i", d, na)
    # The nearest grid point lies up to a cell away along the surface: the distance gate allows for that spacing.
    reach = gate + 1.5 * q[:, 2] / tl.K[0]
    keep = ((np.abs(r) <= gate) & (np.einsum("ij,ij->i", d, d) <= reach ** 2)
            & (np.einsum("ij,ij->i", na, nbm) >= cos_max))
    q, na, pm, Pm, r = q[keep], na[keep], pm[keep], Pm[keep], r[keep]
    sigma = cfg.sigma0 + cfg.sigma_z2 * q[:, 2] ** 2
    a = np.abs(r) / sigma
    w = np.where(a <= cfg.huber_k, 1.0, cfg.huber_k / np.maximum(a, 1e-12)) / sigma ** 2
    mb = na @ R  # the target normal in the source camera: d r / d (R v) = n . R v
    J = np.hstack((np.cross(Pm, mb), mb))
    Jw = J * w[:, None]
    H, g = Jw.T @ J, Jw.T @ r
    n = len(r)
    rms = float(np.sqrt(np.mean(r ** 2))) if n else float("inf")
    stats = (n, n / max(n_in, 1), rms, float(np.median(q[:, 2])) if n else 1.0)
    if information and n > 6:
        s2 = float(np.sum(w * r ** 2)) / (n - 6)  # a-posteriori variance factor of the noise model
        H = H / max(s2, cfg.min_variance_factor) * min(1.0, cfg.effective_points / n)
        Si, w, V, strong = _eigen(H, stats[3], cfg.max_condition)
        w = np.where(strong, w, 1.0)  # a weak direction keeps a 1 m (scaled) sigma: the matrix stays invertible
        H = Si @ (V * w) @ V.T @ Si
    return H, g, stats


def _eigen(H: np.ndarray, depth: float, max_condition: float) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                                         np.ndarray]:
    """Eigen-decomposition of ``H`` with rotations measured as the displacement they cause at ``depth`` (so
    rotations and translations compare): (Si, w, V, strong) with H = Si V diag(w) V^T Si, ``strong`` the
    eigenvalues within ``max_condition`` of the largest."""
    S = np.diag([1.0 / depth] * 3 + [1.0] * 3)
    Hs = S @ H @ S
    w, V = np.linalg.eigh((Hs + Hs.T) / 2)
    strong = w >= max(float(w.max()), 0.0) / max_condition
    return np.linalg.inv(S), w, V, strong & (w > 0)


def _constrained_step(H: np.ndarray, g: np.ndarray, depth: float, max_condition: float) -> np.ndarray:
    """The Gauss-Newton step restricted to the well-constrained directions (the others keep their start value:
    "solution remapping" for degenerate geometry). In the scaled eigenbasis the directions are independent."""
    Si, w, V, strong = _eigen(H, depth, max_condition)
    S = np.linalg.inv(Si)
    inv = np.divide(1.0, w, out=np.zeros_like(w), where=strong)
    return -(S @ (V @ (inv * (V.T @ (S @ g)))))
