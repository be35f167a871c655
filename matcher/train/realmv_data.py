"""Real multi-view pairs supervised by a teacher's verified matches (``apps/build_teacher_pairs.py`` output).

The teacher gives sparse correspondences (XFeat + LighterGlue, SIFT; all agreeing with one fundamental matrix) between
two real photos with 3-D parallax. Training needs the warp of every token centre, so the matches are interpolated
piecewise-affinely over a Delaunay triangulation: a token is labelled only inside a triangle that is small in BOTH
images (a large triangle may span a depth discontinuity), keeps its orientation (a flip is a fold), lands inside the
other image, and maps back to itself through the other image's triangulation (forward–backward check). Everything
else is invalid (no coarse positive), as depth holes are for RGB-D pairs.

Layout read here (nothing else: ``matcher`` knows nothing of dm_vo)::

    <teacher_root>/index.json        {"format", "photos_root", "photos_root_abs", "pairs": [{file, set, image0, ...}]}
    <teacher_root>/pairs/NNNNN.npz   points0, points1 (resized pixels), size0, size1 (W, H), ...

Samples are a pure function of (seed, index).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from matcher.errors import MatcherError
from matcher.train.augment import PhotometricConfig, photometric
from matcher.train.homography_data import warp_sample
from matcher.train.supervision import STRIDE, inside_image, token_centers_np

FORMAT = "dm-vo-teacher-pairs-1"


@dataclass
class TeacherConfig:
    """Crop/scale range and the validity rules of the pseudo warp (pixels at training size)."""

    crop_fraction: tuple[float, float] = (0.6, 1.0)  # crop width relative to the largest crop of the training aspect
    crop_tries: int = 4  # random crop pairs tried; the one keeping most matches in both images wins
    max_edge: float = 24.0  # longest triangle edge, in both images
    fb_tol: float = 2.0  # forward–backward (A→B→A) consistency
    min_area: float = 0.5  # triangles thinner than this (px²) in either image are degenerate
    # > 0, for pairs that hold a fundamental matrix ``F``: a warped token centre farther than this from its epipolar
    # line (Sampson distance, stored-image pixels) is invalid. On for SfM pairs (``data.sfm``), whose F is the true
    # geometry; off for the XFeat teacher, whose F is its own RANSAC fit
    epipolar_px: float = 0.0
    # > 0, for pairs with a true ``F``: the matching loss does not count an entry (i, j) of two unlabelled tokens
    # as a negative when j's centre lies within this many network-input pixels of i's epipolar line — sparse labels
    # leave most tokens unlabelled, and their true matches lie on those lines
    epipolar_ignore_px: float = 0.0
    photometric: PhotometricConfig = field(default_factory=lambda: PhotometricConfig(strength=0.7))


@dataclass
class TeacherRecord:
    """One kept pair: npz file, set name, image paths relative to the photos root, stored (W, H) sizes."""

    file: Path
    set: str
    image0: str
    image1: str
    size0: tuple[int, int]
    size1: tuple[int, int]
    inliers: int


def read_teacher_index(root: str | Path) -> tuple[list[TeacherRecord], dict]:
    """Records of ``<root>/index.json`` and the raw index (for its photos root)."""
    root = Path(root)
    p = root / "index.json"
    if not p.is_file():
        raise MatcherError(f"{p}: teacher index not found; build it with python -m apps.build_teacher_pairs")
    try:
        idx = json.loads(p.read_text())
    except (OSError, ValueError) as e:
        raise MatcherError(f"{p}: cannot read teacher index ({e}); rebuild it") from e
    if idx.get("format") != FORMAT:
        raise MatcherError(f"{p}: not a teacher-pair index (format {idx.get('format')!r}); rebuild it")
    recs = [
        TeacherRecord(root / r["file"], r["set"], r["image0"], r["image1"], tuple(r["size0"]), tuple(r["size1"]),
                      int(r.get("inliers", 0)))
        for r in idx.get("pairs", [])
    ]
    return recs, idx


def resolve_photos_root(idx: dict, records: list[TeacherRecord], candidates: list[str | None]) -> Path:
    """First of ``candidates`` (then the index's own roots) that holds the first record's image."""
    options = [c for c in candidates if c] + [idx.get("photos_root"), idx.get("photos_root_abs")]
    for c in options:
        if c and records and (Path(c) / records[0].image0).is_file():
            return Path(c)
    raise MatcherError(f"teacher pairs: none of {', '.join(str(o) for o in options if o)} holds "
                       f"{records[0].image0 if records else 'the images'}; set data.photos_root to the photos used to "
                       "build the index")


def split_by_set(records: list[TeacherRecord], val_sets: list[str]) -> tuple[list[TeacherRecord], list[TeacherRecord]]:
    """Hold out whole sets (a name or a prefix ending at '/'): no scene is both trained on and validated on."""

    def held(s: str) -> bool:
        return any(s == v or s.startswith(v.rstrip("/") + "/") for v in val_sets)

    return [r for r in records if not held(r.set)], [r for r in records if held(r.set)]


# ---- piecewise-affine pseudo warp -------------------------------------------------------------------------------


def _triangle_props(tri_idx: np.ndarray, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Longest edge and signed area of each triangle (vertex indices ``[T,3]``) over ``pts``."""
    a, b, c = pts[tri_idx[:, 0]], pts[tri_idx[:, 1]], pts[tri_idx[:, 2]]
    edges = np.stack([np.linalg.norm(b - a, axis=1), np.linalg.norm(c - b, axis=1), np.linalg.norm(a - c, axis=1)], 1)
    ab, ac = b - a, c - a
    area = 0.5 * (ab[:, 0] * ac[:, 1] - ab[:, 1] * ac[:, 0])
    return edges.max(1), area


def _locate(query: np.ndarray, pts: np.ndarray, tris: np.ndarray, cell: float) -> tuple[np.ndarray, np.ndarray]:
    """Index of the first triangle (of ``tris``, each with a bounding box ≤ ``cell``) containing each query, −1 if
    none, and the barycentric coordinates. Triangles are bucketed on a ``cell`` grid, so each one touches at most
    2×2 buckets; this avoids scipy's point location, whose per-simplex LAPACK calls crawl under CPU contention."""
    n = len(query)
    hit = np.full(n, -1, np.int64)
    bary = np.zeros((n, 3))
    if len(tris) == 0 or n == 0:
        return hit, bary
    a, b, c = pts[tris[:, 0]], pts[tris[:, 1]], pts[tris[:, 2]]
    lo = np.floor(np.minimum(np.minimum(a, b), c) / cell).astype(np.int64)
    hi = np.floor(np.maximum(np.maximum(a, b), c) / cell).astype(np.int64)
    base = lo.min(0) - 1
    span = np.maximum(hi.max(0), np.floor(query.max(0) / cell).astype(np.int64)) - base + 2
    tid, cid = [], []
    for dx in (0, 1):
        for dy in (0, 1):
            cx, cy = lo[:, 0] + dx, lo[:, 1] + dy
            ok = (cx <= hi[:, 0]) & (cy <= hi[:, 1])
            tid.append(np.flatnonzero(ok))
            cid.append((cy[ok] - base[1]) * span[0] + (cx[ok] - base[0]))
    tid, cid = np.concatenate(tid), np.concatenate(cid)
    order = np.lexsort((tid, cid))
    tid, cid = tid[order], cid[order]
    qc = np.floor(query / cell).astype(np.int64) - base
    qok = (qc >= 0).all(1) & (qc < span).all(1)
    qid = np.where(qok, qc[:, 1] * span[0] + qc[:, 0], -1)
    start = np.searchsorted(cid, qid, "left")
    count = np.where(qok, np.searchsorted(cid, qid, "right") - start, 0)
    m = int(count.max()) if n else 0
    if m == 0:
        return hit, bary
    k = np.arange(m)
    cand_ok = k[None, :] < count[:, None]
    cand = tid[np.minimum(start[:, None] + k[None, :], len(tid) - 1)]  # [n,m]
    e1, e2 = (b - a)[cand], (c - a)[cand]
    d = query[:, None, :] - a[cand]
    det = e1[..., 0] * e2[..., 1] - e1[..., 1] * e2[..., 0]
    det = np.where(np.abs(det) > 1e-12, det, 1e-12)
    l1 = (d[..., 0] * e2[..., 1] - d[..., 1] * e2[..., 0]) / det
    l2 = (e1[..., 0] * d[..., 1] - e1[..., 1] * d[..., 0]) / det
    l0 = 1.0 - l1 - l2
    inside = cand_ok & (l0 >= -1e-9) & (l1 >= -1e-9) & (l2 >= -1e-9)
    any_in = inside.any(1)
    first = np.argmax(inside, 1)
    r = np.flatnonzero(any_in)
    hit[r] = cand[r, first[r]]
    bary[r] = np.stack([l0[r, first[r]], l1[r, first[r]], l2[r, first[r]]], 1)
    return hit, bary


def piecewise_warp(
    src: np.ndarray, dst: np.ndarray, query: np.ndarray, hw_dst: tuple[int, int] | None, max_edge: float,
    min_area: float = 0.5,
) -> tuple[np.ndarray, np.ndarray]:
    """Warp ``query`` points by the piecewise-affine map of the Delaunay triangulation of ``src`` onto ``dst``.

    Valid where the query lies in a triangle whose edges are all ≤ ``max_edge`` in both images, whose orientation
    is the same in both (no fold) and whose area is not degenerate, and (if ``hw_dst`` is given) where the warped
    point lies inside the destination image. Queries in no such triangle (outside the convex hull, or in a large
    triangle) are invalid.
    """
    from scipy.spatial import Delaunay, QhullError

    n = len(query)
    out = np.zeros((n, 2), np.float64)
    valid = np.zeros(n, bool)
    if len(src) < 3:
        return out, valid
    try:
        tri = Delaunay(src)
    except (QhullError, ValueError):  # all points collinear or duplicated
        return out, valid
    simp = tri.simplices
    e_src, a_src = _triangle_props(simp, src)
    e_dst, a_dst = _triangle_props(simp, dst)
    good = (e_src <= max_edge) & (e_dst <= max_edge) & (np.abs(a_src) >= min_area) & (np.abs(a_dst) >= min_area)
    good &= np.sign(a_src) == np.sign(a_dst)
    tris = simp[good]
    hit, bary = _locate(query, src, tris, float(max_edge))
    ok = hit >= 0
    out[ok] = np.einsum("nk,nkd->nd", bary[ok], dst[tris[hit[ok]]])
    valid[ok] = True
    if hw_dst is not None:
        valid &= inside_image(out, hw_dst)
    return out, valid


def teacher_warps(
    q0: np.ndarray, q1: np.ndarray, hw0: tuple[int, int], hw1: tuple[int, int], cfg: TeacherConfig,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Token-centre warps (w01, v01, w10, v10) from matched points ``q0`` ↔ ``q1`` in network-input pixels."""
    c0 = token_centers_np((hw0[0] // STRIDE, hw0[1] // STRIDE))
    c1 = token_centers_np((hw1[0] // STRIDE, hw1[1] // STRIDE))
    w01, v01 = piecewise_warp(q0, q1, c0, hw1, cfg.max_edge, cfg.min_area)
    w10, v10 = piecewise_warp(q1, q0, c1, hw0, cfg.max_edge, cfg.min_area)
    # forward–backward: a token must return to itself through the other image's triangulation
    back0, bv0 = piecewise_warp(q1, q0, w01, None, cfg.max_edge, cfg.min_area)
    v01 &= bv0 & (np.linalg.norm(back0 - c0, axis=1) <= cfg.fb_tol)
    back1, bv1 = piecewise_warp(q0, q1, w10, None, cfg.max_edge, cfg.min_area)
    v10 &= bv1 & (np.linalg.norm(back1 - c1, axis=1) <= cfg.fb_tol)
    return w01, v01, w10, v10


# ---- crops ------------------------------------------------------------------------------------------------------


def _random_crop(rng: np.random.Generator, size: tuple[int, int], pts: np.ndarray, out_hw: tuple[int, int],
                 frac_range: tuple[float, float]) -> tuple[int, int, int, int]:
    """(x0, y0, cw, ch) of a crop with the training aspect, centred near the matches, inside the image."""
    iw, ih = size
    aspect = out_hw[1] / out_hw[0]
    full = min(iw, ih * aspect)
    cw = full * rng.uniform(*frac_range)
    ch = cw / aspect
    centre = np.median(pts, 0) if len(pts) else np.array([iw / 2, ih / 2])
    centre = centre + rng.uniform(-0.25, 0.25, 2) * np.array([cw, ch])
    cw_i, ch_i = max(8, int(round(cw))), max(8, int(round(ch)))
    cw_i, ch_i = min(cw_i, iw), min(ch_i, ih)
    x0 = int(np.clip(round(centre[0] - cw_i / 2), 0, iw - cw_i))
    y0 = int(np.clip(round(centre[1] - ch_i / 2), 0, ih - ch_i))
    return x0, y0, cw_i, ch_i


def _crop_points(pts: np.ndarray, crop: tuple[int, int, int, int], out_hw: tuple[int, int]) -> np.ndarray:
    """Stored-image pixels → crop-and-resize pixels (pixel-centre convention)."""
    x0, y0, cw, ch = crop
    s = np.array([out_hw[1] / cw, out_hw[0] / ch])
    return (pts - np.array([x0, y0]) + 0.5) * s - 0.5


def _uncrop_points(pts: np.ndarray, crop: tuple[int, int, int, int], out_hw: tuple[int, int]) -> np.ndarray:
    """Crop-and-resize pixels → stored-image pixels (the inverse of ``_crop_points``)."""
    x0, y0, cw, ch = crop
    s = np.array([out_hw[1] / cw, out_hw[0] / ch])
    return (pts + 0.5) / s - 0.5 + np.array([x0, y0])


def crop_fundamental(F: np.ndarray, crop0: tuple[int, int, int, int], crop1: tuple[int, int, int, int],
                     out_hw: tuple[int, int]) -> np.ndarray:
    """``F`` of stored-image pixels → the same geometry between the two crop-and-resize images (``x1ᵀ F x0``)."""

    def uncrop(crop: tuple[int, int, int, int]) -> np.ndarray:  # homogeneous form of ``_uncrop_points``
        x0, y0, cw, ch = crop
        sx, sy = cw / out_hw[1], ch / out_hw[0]
        return np.array([[sx, 0.0, 0.5 * sx - 0.5 + x0], [0.0, sy, 0.5 * sy - 0.5 + y0], [0.0, 0.0, 1.0]])

    Fc = uncrop(crop1).T @ F @ uncrop(crop0)
    return Fc / max(np.abs(Fc).max(), 1e-300)


def sampson_px(F: np.ndarray, x0: np.ndarray, x1: np.ndarray) -> np.ndarray:
    """Sampson distance [N] (pixels) of correspondences ``x0`` [N,2] ↔ ``x1`` [N,2] under ``x1ᵀ F x0 = 0``."""
    a = np.c_[x0, np.ones(len(x0))]
    b = np.c_[x1, np.ones(len(x1))]
    Fa, Ftb = a @ F.T, b @ F
    num = np.sum(b * Fa, 1) ** 2
    den = Fa[:, 0] ** 2 + Fa[:, 1] ** 2 + Ftb[:, 0] ** 2 + Ftb[:, 1] ** 2
    return np.sqrt(num / np.maximum(den, 1e-18))


def _crop_image(img: np.ndarray, crop: tuple[int, int, int, int], out_hw: tuple[int, int]) -> np.ndarray:
    x0, y0, cw, ch = crop
    sub = img[y0 : y0 + ch, x0 : x0 + cw]
    interp = cv2.INTER_AREA if cw > out_hw[1] else cv2.INTER_LINEAR
    return cv2.resize(sub, (out_hw[1], out_hw[0]), interpolation=interp)


def _inside(pts: np.ndarray, crop: tuple[int, int, int, int]) -> np.ndarray:
    x0, y0, cw, ch = crop
    return (pts[:, 0] >= x0) & (pts[:, 0] < x0 + cw) & (pts[:, 1] >= y0) & (pts[:, 1] < y0 + ch)


class TeacherPairs:
    """Indexable source of real multi-view pairs with teacher pseudo warps; ``sample(index)`` is deterministic."""

    name = "realmv"

    def __init__(self, records: list[TeacherRecord], photos_root: str | Path, hw: tuple[int, int], seed: int = 0,
                 cfg: TeacherConfig | None = None, augment: bool = True, name: str = "realmv") -> None:
        if not records:
            raise MatcherError(f"{name}: no teacher pairs; check data.teacher_root and data.teacher_val_sets")
        if hw[0] % 8 or hw[1] % 8:
            raise MatcherError(f"image size {hw[1]}x{hw[0]}: must be a multiple of 8")
        self.records = records
        self.photos_root = Path(photos_root)
        self.hw = hw
        self.seed = seed
        self.cfg = cfg or TeacherConfig()
        self.augment = augment
        self.name = name
        self._images: dict[tuple[str, tuple[int, int]], np.ndarray] = {}
        self._points: dict[Path, tuple[np.ndarray, np.ndarray, np.ndarray | None]] = {}

    def __len__(self) -> int:
        return len(self.records)

    def image(self, rel: str, size: tuple[int, int]) -> np.ndarray:
        """Grayscale photo at the size the teacher saw it (same decode + INTER_AREA as the builder)."""
        key = (rel, tuple(size))
        img = self._images.get(key)
        if img is None:
            p = self.photos_root / rel
            img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
            if img is None:
                raise MatcherError(f"{p}: cannot decode image; check data.photos_root")
            if (img.shape[1], img.shape[0]) != tuple(size):
                img = cv2.resize(img, tuple(size), interpolation=cv2.INTER_AREA)
            self._images[key] = img
        return img

    def points(self, rec: TeacherRecord) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """(points0 [N,2], points1 [N,2], F [3,3] with x1ᵀ F x0 = 0, or None where the teacher knows no geometry)."""
        pts = self._points.get(rec.file)
        if pts is None:
            try:
                with np.load(rec.file, allow_pickle=False) as z:
                    F = z["F"].astype(np.float64) if "F" in z.files else None
                    pts = (z["points0"].astype(np.float64), z["points1"].astype(np.float64), F)
            except (OSError, KeyError, ValueError) as e:
                raise MatcherError(f"{rec.file}: cannot read teacher pair ({e}); rebuild the teacher index") from e
            if pts[0].shape != pts[1].shape or pts[0].ndim != 2 or pts[0].shape[1] != 2:
                raise MatcherError(f"{rec.file}: points0/points1 must both be [N,2]; rebuild the teacher index")
            if F is not None and F.shape != (3, 3):
                raise MatcherError(f"{rec.file}: F must be 3x3; rebuild the teacher index")
            self._points[rec.file] = pts
        return pts

    def sample(self, index: int) -> dict:
        rng = np.random.default_rng([self.seed, 13, index])
        rec = self.records[int(rng.integers(len(self.records)))]
        p0, p1, F = self.points(rec)
        rel0, rel1, size0, size1 = rec.image0, rec.image1, rec.size0, rec.size1
        if rng.random() < 0.5:
            p0, p1, rel0, rel1, size0, size1 = p1, p0, rel1, rel0, size1, size0
            F = None if F is None else F.T
        best, best_score = None, -1.0
        for _ in range(max(1, self.cfg.crop_tries)):
            ca = _random_crop(rng, size0, p0, self.hw, self.cfg.crop_fraction)
            cb = _random_crop(rng, size1, p1, self.hw, self.cfg.crop_fraction)
            score = float((_inside(p0, ca) & _inside(p1, cb)).mean()) if len(p0) else 0.0
            if score > best_score:
                best, best_score = (ca, cb), score
        ca, cb = best
        img0 = _crop_image(self.image(rel0, size0), ca, self.hw)
        img1 = _crop_image(self.image(rel1, size1), cb, self.hw)
        q0, q1 = _crop_points(p0, ca, self.hw), _crop_points(p1, cb, self.hw)
        w01, v01, w10, v10 = teacher_warps(q0, q1, self.hw, self.hw, self.cfg)
        if F is not None and self.cfg.epipolar_px > 0:
            c = token_centers_np((self.hw[0] // STRIDE, self.hw[1] // STRIDE))
            tol = self.cfg.epipolar_px
            v01 &= sampson_px(F, _uncrop_points(c, ca, self.hw), _uncrop_points(w01, cb, self.hw)) <= tol
            v10 &= sampson_px(F.T, _uncrop_points(c, cb, self.hw), _uncrop_points(w10, ca, self.hw)) <= tol
        if self.augment:
            img0 = photometric(img0, rng, self.cfg.photometric)
            img1 = photometric(img1, rng, self.cfg.photometric)
        Fc = crop_fundamental(F, ca, cb, self.hw) if F is not None and self.cfg.epipolar_ignore_px > 0 else None
        return warp_sample(img0, img1, w01, v01, w10, v10, self.name, Fc, self.cfg.epipolar_ignore_px)
