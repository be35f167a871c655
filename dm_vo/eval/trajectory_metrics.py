"""Trajectory error metrics with evo semantics: association, Umeyama alignment, APE (ATE) and RPE.

Written from the published definitions (Sturm et al. 2012 for ATE/RPE, Umeyama 1991 for alignment) and checked
against evo 1.38.1's reported values; evo itself is not used. Semantics matched on purpose:
- association: for every pose of the SHORTER trajectory, the nearest stamp of the longer one (est stamps shifted
  by ``offset``), kept when |dt| <= max_diff (0.01 s); several short poses may pick the same long pose;
- alignment: Umeyama on positions, est -> ref, SE(3) / Sim(3) / scale only, optionally on the first n poses;
- APE translation part: ||p_est - p_ref|| after alignment; rotation angle: angle of est^-1 ref;
- RPE: E = (Q_i^-1 Q_j)^-1 (P_i^-1 P_j); pairs chosen on the ESTIMATE: every ``delta`` frames, or by path length
  in metres (consecutive mode: pose 0, then each index where the path accumulated since the last one reaches
  delta);
  ``all_pairs`` uses every start index;
- statistics: rmse, mean, median, std (population), min, max, sse.
No file I/O here.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dm_vo.errors import DmVoError
from dm_vo.geometry.transforms import invert_pose, rotation_angle
from dm_vo.trajectory_io import Trajectory

POSE_RELATIONS = ("trans", "angle_deg", "angle_rad", "full", "rot_part")
ALIGN_MODES = ("none", "se3", "sim3", "scale")
DELTA_UNITS = ("frames", "m", "deg", "rad")


@dataclass
class ErrorResult:
    """Errors per pose (APE) or per pair (RPE) with their statistics and what produced them."""

    errors: np.ndarray
    stats: dict
    timestamps: np.ndarray  # the reference stamps the errors belong to (RPE: stamp of the second pose)
    ref: Trajectory
    est: Trajectory  # associated and aligned estimate
    alignment: np.ndarray  # 4x4 Sim(3) applied to the estimate (identity when not aligned)
    scale: float
    info: dict = field(default_factory=dict)
    pairs: list[tuple[int, int]] | None = None


def statistics(errors: np.ndarray) -> dict:
    e = np.asarray(errors, dtype=np.float64)
    if e.size == 0:
        raise DmVoError("no errors to summarise: the trajectories have no associated poses; check the inputs")
    sq = e * e
    return {
        "rmse": float(np.sqrt(np.mean(sq))),
        "mean": float(np.mean(e)),
        "median": float(np.median(e)),
        "std": float(np.std(e)),
        "min": float(np.min(e)),
        "max": float(np.max(e)),
        "sse": float(np.sum(sq)),
    }


def associate(ref: Trajectory, est: Trajectory, max_diff: float = 0.01,
              offset: float = 0.0) -> tuple[Trajectory, Trajectory]:
    """Match timestamps (evo semantics, see module doc). ``offset`` is added to the estimate's stamps."""
    ref_longer = len(ref) >= len(est)
    if ref_longer:
        short_t, long_t = est.timestamps + offset, ref.timestamps
    else:
        short_t, long_t = ref.timestamps, est.timestamps + offset
    if len(long_t) == 0 or len(short_t) == 0:
        raise DmVoError("trajectory: empty trajectory; nothing to associate")
    order = np.argsort(long_t, kind="stable")
    sorted_t = long_t[order]
    pos = np.searchsorted(sorted_t, short_t)
    lo = np.clip(pos - 1, 0, len(sorted_t) - 1)
    hi = np.clip(pos, 0, len(sorted_t) - 1)
    d_lo = np.abs(sorted_t[lo] - short_t)
    d_hi = np.abs(sorted_t[hi] - short_t)
    # argmin over |diff| picks the first minimum in the original order on ties; emulate that.
    pick_sorted = np.where(d_hi < d_lo, hi, np.where(d_lo < d_hi, lo, np.minimum(lo, hi)))
    idx_long = order[pick_sorted]
    tie = d_hi == d_lo
    idx_long[tie] = np.minimum(order[lo[tie]], order[hi[tie]])
    diff = np.abs(long_t[idx_long] - short_t)
    keep = diff <= max_diff
    idx_short = np.nonzero(keep)[0]
    idx_long = idx_long[keep]
    if idx_short.size == 0:
        raise DmVoError(f"trajectory: no matching timestamps within {max_diff} s (offset {offset} s); check that "
                        "both files use the same clock, or raise --max-diff / set --offset")
    if ref_longer:
        i_ref, i_est = idx_long, idx_short
    else:
        i_ref, i_est = idx_short, idx_long
    return (Trajectory(ref.timestamps[i_ref], ref.poses[i_ref]),
            Trajectory(est.timestamps[i_est], est.poses[i_est]))


def umeyama(x: np.ndarray, y: np.ndarray, with_scale: bool = False) -> tuple[np.ndarray, np.ndarray, float]:
    """Least-squares R, t, c with y ~ c R x + t for point sets x, y of shape [N,3] (Umeyama 1991)."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    if x.shape != y.shape or x.ndim != 2 or x.shape[0] < 2:
        raise DmVoError("alignment: need at least 2 matching positions of the same shape; check the association")
    if not (np.isfinite(x).all() and np.isfinite(y).all()):
        raise DmVoError("alignment: positions hold NaN or inf; drop those poses (evaluate_ape/rpe do) and retry")
    n, m = x.shape
    mx, my = x.mean(axis=0), y.mean(axis=0)
    xc, yc = x - mx, y - my
    var_x = float(np.sum(xc * xc)) / n
    cov = (yc.T @ xc) / n
    U, d, Vt = np.linalg.svd(cov)
    if np.count_nonzero(d > np.finfo(d.dtype).eps) < m - 1:
        raise DmVoError("alignment: positions are degenerate (all on a point or line); use --align none")
    S = np.eye(m)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0.0:
        S[m - 1, m - 1] = -1.0
    R = U @ S @ Vt
    c = float(np.trace(np.diag(d) @ S) / var_x) if with_scale else 1.0
    t = my - c * (R @ mx)
    return R, t, c


def apply_sim3(traj: Trajectory, R: np.ndarray, t: np.ndarray, s: float) -> Trajectory:
    """Left-multiply every pose by the similarity (s, R, t): p -> s R p + t, orientation -> R orientation."""
    poses = traj.poses.copy()
    poses[:, :3, 3] = (s * (R @ traj.poses[:, :3, 3].T)).T + t
    poses[:, :3, :3] = R[None] @ traj.poses[:, :3, :3]
    return Trajectory(traj.timestamps.copy(), poses)


def align(est: Trajectory, ref: Trajectory, mode: str = "se3", n: int = -1) -> tuple[Trajectory, np.ndarray, float]:
    """Align ``est`` onto ``ref`` (same length, associated). Returns (aligned est, 4x4 Sim(3), scale).

    mode: none | se3 | sim3 | scale (scale only, as evo's correct_only_scale). n: use the first n poses (-1 all).
    """
    if mode not in ALIGN_MODES:
        raise DmVoError(f"alignment: unknown mode '{mode}'; use one of {', '.join(ALIGN_MODES)}")
    if len(est) != len(ref):
        raise DmVoError(f"alignment: {len(est)} estimated vs {len(ref)} reference poses; associate them first")
    if mode == "none":
        return est, np.eye(4), 1.0
    k = len(est) if n is None or n < 0 else min(int(n), len(est))
    R, t, s = umeyama(est.positions[:k], ref.positions[:k], with_scale=mode in ("sim3", "scale"))
    if mode == "scale":
        R, t = np.eye(3), np.zeros(3)
    elif mode == "se3":
        s = 1.0
    T = np.eye(4)
    T[:3, :3] = s * R
    T[:3, 3] = t
    return apply_sim3(est, R, t, s), T, s


def _relation_errors(E: np.ndarray, relation: str) -> np.ndarray:
    if relation == "trans":
        return np.linalg.norm(E[:, :3, 3], axis=1)
    if relation == "angle_rad":
        return np.abs(rotation_angle(E[:, :3, :3]))
    if relation == "angle_deg":
        return np.rad2deg(np.abs(rotation_angle(E[:, :3, :3])))
    if relation == "full":
        return np.linalg.norm((E - np.eye(4)[None]).reshape(len(E), -1), axis=1)
    if relation == "rot_part":
        return np.linalg.norm((E[:, :3, :3] - np.eye(3)[None]).reshape(len(E), -1), axis=1)
    raise DmVoError(f"pose relation '{relation}' unknown; use one of {', '.join(POSE_RELATIONS)}")


def ape_errors(ref: Trajectory, est: Trajectory, relation: str = "trans") -> np.ndarray:
    """Absolute pose errors of associated, aligned trajectories."""
    if relation == "trans":
        return np.linalg.norm(est.positions - ref.positions, axis=1)
    E = invert_pose(est.poses) @ ref.poses
    return _relation_errors(E, relation)


def rpe_pairs(poses: np.ndarray, delta: float, unit: str = "frames", all_pairs: bool = False,
              rel_tol: float = 0.1) -> list[tuple[int, int]]:
    """Index pairs for RPE chosen on ``poses`` (evo: the estimate)."""
    n = len(poses)
    if delta <= 0:
        raise DmVoError(f"RPE: delta must be positive, got {delta}")
    if unit == "frames":
        if float(delta) != int(delta):
            raise DmVoError(f"RPE: delta {delta} must be an integer number of frames")
        d = int(delta)
        if all_pairs:
            pairs = [(i, i + d) for i in range(n - d)]
        else:
            ids = list(range(0, n, d))
            pairs = list(zip(ids, ids[1:]))
    elif unit == "m":
        p = poses[:, :3, 3]
        steps = np.r_[0.0, np.linalg.norm(np.diff(p, axis=0), axis=1)]
        if all_pairs:
            cum = np.cumsum(steps)
            tol = delta * rel_tol
            pairs = []
            for i in range(n - 1):
                rest = cum[i + 1:] - cum[i]
                k = int(np.argmin(np.abs(rest - delta)))
                if abs(rest[k] - delta) <= tol:
                    pairs.append((i, i + 1 + k))
        else:
            ids, acc = [0], 0.0  # evo >= 1.3x starts the first pair at pose 0
            for i in range(n):
                acc += steps[i]
                if acc >= delta:
                    ids.append(i)
                    acc = 0.0
            pairs = list(zip(ids, ids[1:]))
    elif unit in ("deg", "rad"):
        dl = np.deg2rad(delta) if unit == "deg" else float(delta)
        if not (0.0 <= dl <= np.pi):
            raise DmVoError(f"RPE: delta angle must be within [0, 180] deg, got {delta} {unit}")
        rel = invert_pose(poses[:-1]) @ poses[1:]
        steps = rotation_angle(rel[:, :3, :3]) if len(rel) else np.zeros(0)
        if all_pairs:
            tol = dl * rel_tol
            pairs = []
            for i in range(n - 1):
                Rij = np.swapaxes(poses[i, :3, :3], 0, 1)[None] @ poses[i + 1:, :3, :3]
                ang = rotation_angle(Rij)
                pairs.extend((i, i + 1 + int(k)) for k in np.nonzero((ang >= dl - tol) & (ang <= dl + tol))[0])
        else:
            pairs, acc, start = [], 0.0, 0
            for i, s in enumerate(steps):
                acc += s
                if acc >= dl:
                    pairs.append((start, i + 1))
                    acc, start = 0.0, i + 1
    else:
        raise DmVoError(f"RPE: unknown delta unit '{unit}'; use one of {', '.join(DELTA_UNITS)}")
    if not pairs:
        raise DmVoError(f"RPE: delta = {delta} ({unit}) gives no pose pairs; use a smaller delta")
    return pairs


def rpe_errors(ref: Trajectory, est: Trajectory, pairs: list[tuple[int, int]], relation: str = "trans") -> np.ndarray:
    i = np.array([p[0] for p in pairs])
    j = np.array([p[1] for p in pairs])
    Q = invert_pose(ref.poses[i]) @ ref.poses[j]
    P = invert_pose(est.poses[i]) @ est.poses[j]
    return _relation_errors(invert_pose(Q) @ P, relation)


def _finite(traj: Trajectory) -> np.ndarray:
    """Mask of the poses whose stamp and matrix are all finite (a NaN pose is a gap, e.g. a lost frame)."""
    return np.isfinite(traj.timestamps) & np.isfinite(traj.poses.reshape(len(traj), -1)).all(axis=1)


def drop_nonfinite(ref: Trajectory, est: Trajectory, sync: bool) -> tuple[Trajectory, Trajectory, dict]:
    """Both trajectories without poses holding NaN/inf (paired when not synced), and how many were dropped."""
    fr, fe = _finite(ref), _finite(est)
    dropped = {"ref": int((~fr).sum()), "est": int((~fe).sum())}
    if not sync and len(ref) == len(est):
        fr = fe = fr & fe
    ref = Trajectory(ref.timestamps[fr], ref.poses[fr])
    est = Trajectory(est.timestamps[fe], est.poses[fe])
    if len(ref) == 0 or len(est) == 0:
        which = "reference" if len(ref) == 0 else "estimated"
        raise DmVoError(f"trajectory: every {which} pose holds NaN or inf; check the file")
    return ref, est, dropped


def _prepare(ref: Trajectory, est: Trajectory, sync: bool, max_diff: float, offset: float,
             align_mode: str, n_align: int) -> tuple[Trajectory, Trajectory, np.ndarray, float, dict]:
    if not sync and len(ref) != len(est):
        raise DmVoError(f"trajectory: {len(ref)} reference vs {len(est)} estimated poses and no timestamps to "
                        "associate them (KITTI); pass files of equal length")
    ref, est, dropped = drop_nonfinite(ref, est, sync)
    if sync:
        ref, est = associate(ref, est, max_diff, offset)
    est, T, s = align(est, ref, align_mode, n_align)
    return ref, est, T, s, dropped


def evaluate_ape(ref: Trajectory, est: Trajectory, align_mode: str = "se3", relation: str = "trans",
                 sync: bool = True, max_diff: float = 0.01, offset: float = 0.0, n_align: int = -1) -> ErrorResult:
    """Associate, align and compute APE (ATE) with statistics."""
    ref_a, est_a, T, s, dropped = _prepare(ref, est, sync, max_diff, offset, align_mode, n_align)
    e = ape_errors(ref_a, est_a, relation)
    return ErrorResult(e, statistics(e), ref_a.timestamps, ref_a, est_a, T, s,
                       {"metric": "ape", "align": align_mode, "relation": relation, "pairs": len(e),
                        "max_diff": max_diff, "offset": offset, "synced": sync, "dropped_nonfinite": dropped})


def evaluate_rpe(ref: Trajectory, est: Trajectory, delta: float = 1, delta_unit: str = "frames",
                 align_mode: str = "none", relation: str = "trans", all_pairs: bool = False, sync: bool = True,
                 max_diff: float = 0.01, offset: float = 0.0, rel_tol: float = 0.1,
                 n_align: int = -1) -> ErrorResult:
    """Associate, optionally align, and compute RPE over pairs chosen on the estimate."""
    ref_a, est_a, T, s, dropped = _prepare(ref, est, sync, max_diff, offset, align_mode, n_align)
    pairs = rpe_pairs(est_a.poses, delta, delta_unit, all_pairs, rel_tol)
    e = rpe_errors(ref_a, est_a, pairs, relation)
    stamps = ref_a.timestamps[[j for _, j in pairs]]
    return ErrorResult(e, statistics(e), stamps, ref_a, est_a, T, s,
                       {"metric": "rpe", "align": align_mode, "relation": relation, "delta": delta,
                        "delta_unit": delta_unit, "all_pairs": all_pairs, "pairs": len(e),
                        "max_diff": max_diff, "offset": offset, "synced": sync, "dropped_nonfinite": dropped},
                       pairs)
