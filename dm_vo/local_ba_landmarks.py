"""Landmarks of the local bundle adjustment: projection into keyframes and the initial world point of each track
(from depth or two-view triangulation with the current poses, whichever most of the track's observations agree
with)."""

from __future__ import annotations

import numpy as np

from dm_vo.geometry.transforms import invert_pose
from dm_vo.geometry.triangulate import triangulate
from dm_vo.types import Intrinsics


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


def init_landmarks(poses: dict[int, np.ndarray], img: np.ndarray, xn: np.ndarray, uvu: np.ndarray, z: np.ndarray,
                   trk: np.ndarray, n: int, intr: dict[int, Intrinsics], init_gate_px: float,
                   min_tri_angle_deg: float, z_start: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """World points [n,3] and a validity mask. Candidates per track: the back-projected depth of its first, second
    and last observation with depth, and triangulations (current poses) of its first with its last, first with
    second and second-last with last observation; the candidate that reprojects within ``init_gate_px`` in the
    most observations wins (a wrong match then cannot place the landmark; depth first on a tie). ``z_start``
    (per observation, 0 where none): the depth candidates the points start from instead of ``z``'s, while the
    validity still comes from ``z`` and the triangulations (a depth that only places a point does not make it
    a landmark)."""
    rank = {k: r for r, k in enumerate(sorted(set(img.tolist())))}
    age = np.array([rank[int(i)] for i in img])
    by_age = np.lexsort((age, trk))  # per track, oldest keyframe first
    p0, p1, pm, p2 = _picks(trk[by_age], (0, 1, -2, -1))
    tri = [_triangulate(poses, img, xn, trk, by_age[u], by_age[v], n, intr, init_gate_px, min_tri_angle_deg)
           for u, v in ((p0, p2), (p0, p1), (pm, p2))]

    def inliers(X: np.ndarray, ok: np.ndarray) -> np.ndarray:
        err = np.linalg.norm(project(poses, X[trk], img, intr) - uvu, axis=1)
        return np.bincount(trk[ok[trk] & (err <= init_gate_px)], minlength=n)

    def best(cands: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
        """Per track, the candidate point (X, its inlier counts) with the most inliers; the earlier on a tie."""
        best_X, best_n = np.zeros((n, 3)), np.zeros(n, np.int64)
        for X, inl in cands:
            better = inl > best_n
            best_X[better], best_n[better] = X[better], inl[better]
        return best_X, best_n

    def scored(z_depth: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        return [(X, inliers(X, ok)) for X, ok in _depth_candidates(poses, img, xn, z_depth, trk, n, by_age)]

    tri_scored = [(X, inliers(X, ok)) for X, ok in tri]
    X, n_valid = best(scored(z) + tri_scored)
    if z_start is not None:
        X, _ = best(scored(z_start) + tri_scored)
    return X, n_valid >= 2


def _depth_candidates(poses: dict[int, np.ndarray], img: np.ndarray, xn: np.ndarray, z: np.ndarray, trk: np.ndarray,
                      n: int, by_age: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """The world points of each track's first, second and last observation with depth ``z`` > 0, back-projected
    with its keyframe's pose, and which tracks each candidate places."""
    cands = []
    d = by_age[z[by_age] > 0]
    for pick in _picks(trk[d], (0, 1, -1)):
        o = d[pick]
        X = np.zeros((n, 3))
        for i in np.unique(img[o]):
            s = o[img[o] == i]
            T = poses[int(i)]
            X[trk[s]] = np.column_stack((xn[s] * z[s, None], z[s])) @ T[:3, :3].T + T[:3, 3]
        ok = np.zeros(n, bool)
        ok[trk[o]] = True
        cands.append((X, ok))
    return cands


def _picks(sorted_trk: np.ndarray, ranks: tuple[int, ...]) -> list[np.ndarray]:
    """For rows grouped by track (``sorted_trk``), the row of each given rank within every track (negative
    ranks count from the end; clipped to the track)."""
    if len(sorted_trk) == 0:
        return [np.zeros(0, np.int64) for _ in ranks]
    _, start, count = np.unique(sorted_trk, return_index=True, return_counts=True)
    return [start + (np.minimum(r, count - 1) if r >= 0 else np.maximum(count + r, 0)) for r in ranks]


def _triangulate(poses: dict[int, np.ndarray], img: np.ndarray, xn: np.ndarray, trk: np.ndarray, o0: np.ndarray,
                 o1: np.ndarray, n: int, intr: dict[int, Intrinsics], init_gate_px: float,
                 min_tri_angle_deg: float) -> tuple[np.ndarray, np.ndarray]:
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
        Xa, v = triangulate(T_ba[:3, :3], T_ba[:3, 3], xn[o0[s]], xn[o1[s]], min_tri_angle_deg,
                            max_reproj=init_gate_px / intr[int(a)].fx)
        t = trk[o0[s]][v]
        X[t] = Xa[v] @ Ta[:3, :3].T + Ta[:3, 3]
        ok[t] = True
    return X, ok
