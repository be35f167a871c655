"""The teacher of one candidate pair: XFeat mutual-NN prefilter, LighterGlue matches verified by a fundamental
matrix, densified with XFeat mutual-NN and SIFT matches that agree with it (``process_pair``).

A cheap XFeat mutual-nearest-neighbour match + F check first rejects pairs without overlap (LighterGlue costs
seconds per pair on a CPU); the survivors are matched with LighterGlue (its F, USAC_MAGSAC 1 px / 0.9999, must have
``min_lg_inliers``), densified with the XFeat MNN matches and SIFT (ratio 0.8) matches that agree with the
teacher's F, and kept when the final F on the union has at least ``min_inliers`` inliers.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from dm_vo.teacher_pairs.candidates import load_resized


@dataclass
class BuildConfig:
    """Teacher and verification settings (the CLI flags)."""

    max_side: int = 640
    top_k: int = 4096  # XFeat keypoints per image
    lg_top_k: int = 1024  # strongest keypoints given to LighterGlue (its cost grows ~quadratically)
    min_lg_inliers: int = 60  # LighterGlue inliers that must confirm the geometry
    lg_min_conf: float = 0.1
    prefilter_min: int = 40  # XFeat-MNN F inliers below which LighterGlue is skipped (no overlap)
    min_inliers: int = 150
    ransac_px: float = 1.0
    ransac_conf: float = 0.9999
    sift: bool = True
    sift_ratio: float = 0.8
    dedup_px: float = 2.0  # SIFT matches this close (in A) to a teacher match are dropped
    device: str = "cpu"


def verify_f(p0: np.ndarray, p1: np.ndarray, cfg: BuildConfig) -> tuple[np.ndarray | None, np.ndarray]:
    """F and the inlier mask (USAC_MAGSAC); (None, all False) when fewer than 8 matches or no model."""
    mask = np.zeros(len(p0), bool)
    if len(p0) < 8:
        return None, mask
    F, m = cv2.findFundamentalMat(p0.astype(np.float64), p1.astype(np.float64), cv2.USAC_MAGSAC, cfg.ransac_px,
                                  cfg.ransac_conf, 10000)
    if F is None or m is None or F.shape != (3, 3):
        return None, mask
    return F, m.ravel().astype(bool)


def sampson_px(F: np.ndarray, p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
    """Sampson distance (pixels) of correspondences to F."""
    x0 = np.concatenate([p0, np.ones((len(p0), 1))], 1)
    x1 = np.concatenate([p1, np.ones((len(p1), 1))], 1)
    Fx0 = x0 @ F.T
    Ftx1 = x1 @ F
    num = np.sum(x1 * Fx0, 1) ** 2
    den = Fx0[:, 0] ** 2 + Fx0[:, 1] ** 2 + Ftx1[:, 0] ** 2 + Ftx1[:, 1] ** 2
    return np.sqrt(num / np.maximum(den, 1e-12))


class Teacher:
    """XFeat features per image (cached), MNN prefilter, LighterGlue matches and SIFT densification."""

    def __init__(self, cfg: BuildConfig) -> None:
        from dm_vo.matchers.xfeat import XFeatMatcher

        self.cfg = cfg
        self.xf = XFeatMatcher(top_k=cfg.top_k, min_conf=cfg.lg_min_conf, device=cfg.device)
        self.torch = self.xf._torch
        self._feats: dict[str, object] = {}
        self._sift_feats: dict[str, object] = {}
        self._sift = None
        if cfg.sift:
            from dm_vo.matchers.sift import SiftMatcher

            self._sift = SiftMatcher(n_features=4000, ratio=cfg.sift_ratio, mutual=False)

    def features(self, key: str, img: np.ndarray):
        f = self._feats.get(key)
        if f is None:
            with self.torch.inference_mode():
                f = self.xf.extract(img)
            self._feats[key] = f
        return f

    def mnn(self, f0, f1) -> tuple[np.ndarray, np.ndarray]:
        """XFeat mutual nearest neighbours (cosine ≥ 0.82): cheap overlap test."""
        with self.torch.inference_mode():
            i0, i1 = self.xf._xfeat.match(f0.descriptors, f1.descriptors, min_cossim=0.82)
        i0, i1 = i0.cpu().numpy(), i1.cpu().numpy()
        return f0.kpts[i0], f1.kpts[i1]

    def lighterglue(self, f0, f1) -> tuple[np.ndarray, np.ndarray]:
        """LighterGlue matches between the ``lg_top_k`` strongest keypoints of each image."""
        from dm_vo.matchers.xfeat import XFeatFeatures

        def top(f):
            k = min(len(f), self.cfg.lg_top_k)
            idx = np.argsort(-f.scores, kind="stable")[:k]
            it = self.torch.from_numpy(idx).to(f.keypoints_t.device)
            return XFeatFeatures(f.kpts[idx], f.scores[idx], f.descriptors[it], f.keypoints_t[it], f.image_size)

        m = self.xf.match_features(top(f0), top(f1))
        return m.kpts0.astype(np.float64), m.kpts1.astype(np.float64)

    def sift_matches(self, k0: str, img0: np.ndarray, k1: str, img1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """SIFT ratio-test matches (no mutual check), with each image's features extracted once."""
        feats = []
        for key, img in ((k0, img0), (k1, img1)):
            f = self._sift_feats.get(key)
            if f is None:
                f = self._sift_feats[key] = self._sift.extract(img)
            feats.append(f)
        m = self._sift.match_features(*feats)
        return m.kpts0.astype(np.float64), m.kpts1.astype(np.float64)


def _dedup(base0: np.ndarray, add0: np.ndarray, add1: np.ndarray, px: float) -> tuple[np.ndarray, np.ndarray]:
    """Drop added matches whose A point lies within ``px`` of a base match (and duplicates among themselves)."""
    if len(add0) == 0:
        return add0, add1
    from scipy.spatial import cKDTree

    keep = np.ones(len(add0), bool)
    if len(base0):
        d, _ = cKDTree(base0).query(add0, k=1)
        keep &= d > px
    q = np.round(add0 / max(px, 1e-6)).astype(np.int64)
    _, first = np.unique(q, axis=0, return_index=True)
    uniq = np.zeros(len(add0), bool)
    uniq[first] = True
    keep &= uniq
    return add0[keep], add1[keep]


SOURCE_LG, SOURCE_MNN, SOURCE_SIFT = 0, 1, 2


def process_pair(teacher: Teacher, root: Path, rel0: str, rel1: str, images: dict, cfg: BuildConfig) -> dict:
    """Teacher matches of one pair, verified by F; returns the record (``kept`` False when rejected).

    LighterGlue matches fix the epipolar geometry; XFeat mutual-NN matches (all ``top_k`` keypoints) and SIFT
    matches that agree with it densify the set, and one final F check runs on the union.
    """
    for rel in (rel0, rel1):
        if rel not in images:
            images[rel] = load_resized(root / rel, cfg.max_side)
    img0, img1 = images[rel0], images[rel1]
    f0, f1 = teacher.features(rel0, img0), teacher.features(rel1, img1)
    rec = {"image0": rel0, "image1": rel1, "size0": [img0.shape[1], img0.shape[0]],
           "size1": [img1.shape[1], img1.shape[0]], "kept": False, "stage": "prefilter"}
    m0, m1 = teacher.mnn(f0, f1)
    _, mm = verify_f(m0, m1, cfg)
    rec["mnn_inliers"] = int(mm.sum())
    if mm.sum() < cfg.prefilter_min:
        return rec
    rec["stage"] = "teacher"
    q0, q1 = teacher.lighterglue(f0, f1)
    F, inl = verify_f(q0, q1, cfg)
    rec["lg_matches"] = len(q0)
    rec["lg_inliers"] = int(inl.sum())
    if F is None or inl.sum() < cfg.min_lg_inliers:
        return rec
    p0, p1 = q0[inl], q1[inl]
    src = np.full(len(p0), SOURCE_LG, np.int8)
    extra = [(m0, m1, SOURCE_MNN)]
    if cfg.sift:
        extra.append((*teacher.sift_matches(rel0, img0, rel1, img1), SOURCE_SIFT))
    for e0, e1, tag in extra:
        e0, e1 = _dedup(p0, e0.astype(np.float64), e1.astype(np.float64), cfg.dedup_px)
        if len(e0):
            ok = sampson_px(F, e0, e1) <= cfg.ransac_px
            p0, p1 = np.concatenate([p0, e0[ok]]), np.concatenate([p1, e1[ok]])
            src = np.concatenate([src, np.full(int(ok.sum()), tag, np.int8)])
    F2, inl2 = verify_f(p0, p1, cfg)
    if F2 is not None and inl2[src == SOURCE_LG].mean() >= 0.9:
        F, p0, p1, src = F2, p0[inl2], p1[inl2], src[inl2]
    else:  # the union moved the model away from the teacher's: keep the teacher's own inliers only
        keep = src == SOURCE_LG
        p0, p1, src = p0[keep], p1[keep], src[keep]
    rec["inliers"] = len(p0)
    if len(p0) < cfg.min_inliers:
        rec["stage"] = "inliers"
        return rec
    rec.update(stage="kept", kept=True, points0=p0.astype(np.float32), points1=p1.astype(np.float32), F=F,
               source=src, n_lg=int((src == SOURCE_LG).sum()), n_mnn=int((src == SOURCE_MNN).sum()),
               n_sift=int((src == SOURCE_SIFT).sum()))
    return rec
