"""Multi-view tracks from pairwise matches, for detector-free and detector-based matchers alike (pure, no I/O).

A detector-free matcher (DeepMatcher) gives new keypoints for every pair, so the same scene point has slightly
different coordinates in each pair it is matched in. As in detector-free SfM, every matched keypoint is snapped to
a fine grid cell of its image (``cell_px``); cells of one image whose keypoints lie within ``merge_px`` of each
other (the same point, moved across a cell border in another pair) are one observation, at the mean position of
their keypoints. Observations joined by a match are merged with union-find, and each set is a track. SIFT / ORB /
XFeat keypoints are persistent per image, so they fall into the same cell of every pair and the same code serves them.

A track must not hold two observations of one image (a wrong match would join two scene points): a match whose
union would do that is refused, so the wrong match is split off and both tracks stay as they were. Matches are
merged best-supported first (the smaller number of matches at either endpoint; ties in the order given), so the
refused one is the wrong match, not the correct one that met it second. A wrong match to a point no other match
sees cannot be detected here; the bundle adjustment's robust kernel and reprojection gates handle it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree


@dataclass
class Tracks:
    """Observations of multi-view tracks: one row per (track, image). ``track`` ids are 0..num_tracks-1."""

    image: np.ndarray  # int64 [M] image (keyframe) id
    uv: np.ndarray  # float64 [M,2] pixel position (mean of the keypoints snapped to the cell)
    track: np.ndarray  # int64 [M]
    num_tracks: int
    refused: int = 0  # matches not merged: they would have put two observations of one image into one track

    def __len__(self) -> int:
        return int(self.num_tracks)

    def views(self) -> np.ndarray:
        """Number of images per track [num_tracks]."""
        return np.bincount(self.track, minlength=self.num_tracks)


def _empty() -> Tracks:
    return Tracks(np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros(0, np.int64), 0)


def build_tracks(
    pairs: list[tuple[int, int, np.ndarray, np.ndarray]],
    cell_px: float = 2.0,
    merge_px: float | None = None,
    min_views: int = 2,
) -> Tracks:
    """Tracks from ``pairs`` of (image a, image b, keypoints in a [K,2], keypoints in b [K,2]).

    ``merge_px`` (default ``1.5 * cell_px``): cells of one image whose keypoints lie within this distance are one
    observation. Tracks seen in fewer than ``min_views`` images are left out.
    """
    merge = 1.5 * cell_px if merge_px is None else float(merge_px)
    img_l, uv_l = [], []
    for a, b, ka, kb in pairs:
        ka = np.asarray(ka, np.float64).reshape(-1, 2)
        kb = np.asarray(kb, np.float64).reshape(-1, 2)
        if len(ka) != len(kb):
            raise ValueError(f"pair ({a}, {b}): {len(ka)} keypoints in a but {len(kb)} in b")
        if a == b or len(ka) == 0:
            continue
        img_l += [np.full(len(ka), a, np.int64), np.full(len(kb), b, np.int64)]
        uv_l += [ka, kb]
    if not img_l:
        return _empty()
    # Per pair an a-block then a b-block of keypoints: match k of a pair joins row k of both blocks.
    sizes = [len(x) for x in img_l]
    img = np.concatenate(img_l)
    uv = np.concatenate(uv_l)
    starts = np.cumsum([0] + sizes)
    ia = np.concatenate([np.arange(starts[i], starts[i + 1]) for i in range(0, len(sizes), 2)])
    ib = np.concatenate([np.arange(starts[i], starts[i + 1]) for i in range(1, len(sizes), 2)])
    cells = np.floor(uv / cell_px).astype(np.int64)
    nodes, node_of = np.unique(np.column_stack((img, cells)), axis=0, return_inverse=True)
    node_of = node_of.reshape(-1)
    n_nodes = len(nodes)
    cnt = np.bincount(node_of, minlength=n_nodes).astype(np.float64)
    pos = np.column_stack([np.bincount(node_of, uv[:, d], n_nodes) for d in range(2)]) / cnt[:, None]
    node_img = nodes[:, 0]
    # Cells of one image whose keypoints lie within merge_px are one observation: the same point, moved across a cell
    # border in another pair (a detector-free matcher's keypoints move by a fraction of a pixel from pair to pair).
    # The image id offsets x so that cells of different images are never near.
    far = 4.0 * (float(np.abs(pos).max()) + merge + 1.0)
    near = cKDTree(np.column_stack((pos[:, 0] + far * node_img, pos[:, 1]))).query_pairs(merge, output_type="ndarray")
    adj = coo_matrix((np.ones(len(near)), (near[:, 0], near[:, 1])), shape=(n_nodes, n_nodes))
    n_obs, obs_of_node = connected_components(adj, directed=False)
    obs_img = np.zeros(n_obs, np.int64)
    obs_img[obs_of_node] = node_img
    w = np.bincount(obs_of_node, cnt, n_obs)
    obs_uv = np.column_stack([np.bincount(obs_of_node, pos[:, d] * cnt, n_obs) for d in range(2)]) / w[:, None]
    o = obs_of_node[node_of]
    oa, ob = o[ia], o[ib]
    # Best-supported matches first: an observation that many matches share is a real point; a wrong match usually
    # has an endpoint no other match sees, so it comes last and is the one refused.
    deg = np.bincount(np.concatenate((oa, ob)), minlength=n_obs)
    order = np.argsort(-np.minimum(deg[oa], deg[ob]), kind="stable")
    root, refused = _greedy_union(oa[order].tolist(), ob[order].tolist(), obs_img.tolist(), n_obs)
    roots, track_of = np.unique(root, return_inverse=True)
    views = np.bincount(track_of, minlength=len(roots))
    keep_t = views >= min_views
    new_id = np.cumsum(keep_t) - 1
    keep = keep_t[track_of]
    return Tracks(obs_img[keep], obs_uv[keep], new_id[track_of[keep]].astype(np.int64), int(keep_t.sum()), refused)


def select_tracks(tracks: Tracks, max_tracks: int, images: list[int], quota: int = 0) -> np.ndarray:
    """Ids of the tracks a bounded solve keeps: the ``max_tracks`` longest (ties in id order), then, for each of
    ``images`` these leave with fewer than ``quota`` observations, its own longest other tracks up to ``quota``.

    Longest-first alone starves a new keyframe in a wide window: its tracks are still short while older keyframes
    share long ones, so it would get too few observations to be refined. The top-up adds at most ``quota`` tracks
    per image beyond ``max_tracks``. Returns int64 [<= max_tracks + quota * len(images)], the longest first, then
    the top-ups image by image."""
    views = tracks.views()
    keep = np.argsort(-views, kind="stable")[: max(int(max_tracks), 0)]
    if quota <= 0 or len(keep) == tracks.num_tracks:
        return keep.astype(np.int64)
    chosen = np.zeros(tracks.num_tracks, bool)
    chosen[keep] = True
    extra: list[np.ndarray] = []
    for i in images:
        own = tracks.track[tracks.image == i]
        need = quota - int(np.count_nonzero(chosen[own]))
        if need <= 0:
            continue
        cand = own[~chosen[own]]
        cand = cand[np.argsort(-views[cand], kind="stable")][:need]
        chosen[cand] = True
        extra.append(cand)
    return np.concatenate([keep, *extra]).astype(np.int64)


def _greedy_union(a: list[int], b: list[int], img: list[int], n: int) -> tuple[np.ndarray, int]:
    """Union-find over observations joined by matches (a[k], b[k]), in order; a match that would put two
    observations of one image into one track is refused. Returns every observation's root and the refusals."""
    parent = list(range(n))
    members: list[dict[int, int] | None] = [{img[i]: i} for i in range(n)]  # per root: image -> observation

    def find(x: int) -> int:
        r = x
        while parent[r] != r:
            r = parent[r]
        while parent[x] != r:
            parent[x], x = r, parent[x]
        return r

    refused = 0
    for x, y in zip(a, b):
        rx, ry = find(x), find(y)
        if rx == ry:
            continue
        mx, my = members[rx], members[ry]
        if len(mx) < len(my):
            rx, ry, mx, my = ry, rx, my, mx
        if any(mx.get(k, v) != v for k, v in my.items()):
            refused += 1
            continue
        mx.update(my)
        parent[ry] = rx
        members[ry] = None
    return np.array([find(i) for i in range(n)], np.int64), refused
