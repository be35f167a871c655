"""Real multi-view training pairs with teacher pseudo-ground-truth (XFeat + LighterGlue, verified by a fundamental
matrix), for ``matcher.train.realmv_data.TeacherPairs``.

Candidate pairs are every pair of images inside each multi-view set under the photos root (``mv_*``: each directory
that holds images is a set; ``mv_demo_pairs`` pairs by name stem) and every rectified stereo pair (``stereo_*``:
``image_0/X`` with ``image_1/X``). Evaluation sets (``scannet_pairs``, ``tum_*``, ``kapture``) are never read.

Each image is read as grayscale and downscaled so its long side is at most ``--max-side``. A cheap XFeat mutual-
nearest-neighbour match + F check first rejects pairs without overlap (LighterGlue costs seconds per pair on a CPU);
the survivors are matched with LighterGlue (its F, USAC_MAGSAC 1 px / 0.9999, must have ``min_lg_inliers``), densified
with the XFeat MNN matches and SIFT (ratio 0.8) matches that agree with the teacher's F, and kept when the final F
on the union has at least ``--min-inliers`` inliers.

Usage::

    python -m apps.build_teacher_pairs --photos ../shared/data/photos --out work_data/teacher [--max-side 640]

Output: ``<out>/pairs/NNNNN.npz`` (points0, points1 in resized pixels, image0/image1 relative to the photos root,
size0/size1 as (W, H), inliers, F, source per point: 0 LighterGlue, 1 XFeat MNN, 2 SIFT) and ``<out>/index.json``; the directory is replaced
atomically.
"""

from __future__ import annotations

import argparse
import itertools
import json
import re
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from dm_vo.atomic import atomic_dir, atomic_path
from dm_vo.errors import DmVoError

IMAGE_EXT = {".jpg", ".jpeg", ".png", ".bmp", ".ppm", ".pgm", ".tif", ".tiff"}
EXCLUDED = ("scannet_pairs", "tum_", "kapture")  # evaluation sets: never training material
FORMAT = "dm-vo-teacher-pairs-1"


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


def _is_image(p: Path) -> bool:
    return p.is_file() and p.suffix.lower() in IMAGE_EXT


def _stem_key(stem: str) -> str:
    """``sacre_coeur1``/``sacre_coeur_A`` → ``sacre_coeur``, ``DSC_0410`` → ``DSC``, ``toronto_B`` → ``toronto``."""
    m = re.match(r"^(.*?)_?([0-9]+|[A-Za-z])$", stem)
    return m.group(1) if m and m.group(1) else stem


def candidate_pairs(root: Path) -> list[tuple[str, str, str]]:
    """(set name, image0, image1) with paths relative to ``root``, sorted; only ``mv_*`` and ``stereo_*`` sets."""
    out: list[tuple[str, str, str]] = []
    for top in sorted(p for p in root.iterdir() if p.is_dir()):
        name = top.name
        if name.startswith(EXCLUDED):
            continue
        if name.startswith("stereo_"):
            left, right = top / "image_0", top / "image_1"
            if not (left.is_dir() and right.is_dir()):
                continue
            for a in sorted(p for p in left.iterdir() if _is_image(p)):
                b = right / a.name
                if _is_image(b):
                    out.append((name, str(a.relative_to(root)), str(b.relative_to(root))))
        elif name.startswith("mv_"):
            dirs = sorted({p.parent for p in top.rglob("*") if _is_image(p)})
            for d in dirs:
                imgs = sorted(str(p.relative_to(root)) for p in d.iterdir() if _is_image(p))
                rel = d.relative_to(root)
                set_name = str(rel.parent if rel.name == "images" and rel.parent != Path(".") else rel)
                if name == "mv_demo_pairs":
                    groups: dict[str, list[str]] = {}
                    for f in imgs:
                        groups.setdefault(_stem_key(Path(f).stem), []).append(f)
                    for key in sorted(groups):
                        for a, b in itertools.combinations(groups[key], 2):
                            out.append((f"{set_name}/{key}", a, b))
                else:
                    for a, b in itertools.combinations(imgs, 2):
                        out.append((set_name, a, b))
    return out


def load_resized(path: Path, max_side: int) -> np.ndarray:
    """Grayscale image, downscaled (INTER_AREA) so the long side is at most ``max_side``; never upscaled."""
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise DmVoError(f"{path}: cannot decode image; remove it or fix the photos directory")
    s = max_side / max(img.shape)
    if s < 1.0:
        img = cv2.resize(img, (round(img.shape[1] * s), round(img.shape[0] * s)), interpolation=cv2.INTER_AREA)
    return img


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


def build(photos: Path, out: Path, cfg: BuildConfig, sets: list[str] | None = None, limit: int | None = None,
          log=print) -> dict:
    """Run the teacher over every candidate pair and write the pair directory atomically; returns the index."""
    from tqdm import tqdm

    photos = Path(photos)
    if not photos.is_dir():
        raise DmVoError(f"{photos}: photos directory not found; pass --photos pointing at ../shared/data/photos")
    cands = candidate_pairs(photos)
    if sets:
        cands = [c for c in cands if any(c[0] == s or c[0].startswith(s.rstrip("/") + "/") for s in sets)]
    if limit is not None:
        cands = cands[:limit]
    if not cands:
        raise DmVoError(f"{photos}: no candidate multi-view or stereo pairs (mv_*/, stereo_*/); check --photos/--sets")
    cv2.setRNGSeed(0)
    teacher = Teacher(cfg)
    images: dict[str, np.ndarray] = {}
    recs = []
    stats: dict[str, dict] = {}
    t0 = time.time()
    with atomic_dir(out, command="build_teacher_pairs") as tmp:
        (tmp / "pairs").mkdir()
        for set_name, a, b in tqdm(cands, desc="teacher pairs", unit="pair"):
            r = process_pair(teacher, photos, a, b, images, cfg)
            st = stats.setdefault(set_name, {"considered": 0, "prefilter_rejected": 0, "kept": 0, "inliers": []})
            st["considered"] += 1
            st["prefilter_rejected"] += r["stage"] == "prefilter"
            if not r["kept"]:
                continue
            fname = f"pairs/{len(recs):05d}.npz"
            np.savez_compressed(
                tmp / fname, points0=r["points0"], points1=r["points1"], image0=np.array(a), image1=np.array(b),
                size0=np.array(r["size0"], np.int32), size1=np.array(r["size1"], np.int32),
                inliers=np.array(r["inliers"], np.int32), F=r["F"].astype(np.float64), source=r["source"],
                set=np.array(set_name),
            )
            st["kept"] += 1
            st["inliers"].append(r["inliers"])
            recs.append({"file": fname, "set": set_name, "image0": a, "image1": b, "size0": r["size0"],
                         "size1": r["size1"], "inliers": r["inliers"], "lg": r["n_lg"], "mnn": r["n_mnn"],
                         "sift": r["n_sift"]})
        for st in stats.values():
            st["median_inliers"] = float(np.median(st["inliers"])) if st["inliers"] else 0.0
            del st["inliers"]
        index = {"format": FORMAT, "photos_root": str(photos), "photos_root_abs": str(photos.resolve()),
                 "config": cfg.__dict__, "pairs": recs, "sets": stats,
                 "considered": len(cands), "kept": len(recs), "seconds": round(time.time() - t0, 1)}
        (tmp / "index.json").write_text(json.dumps(index, indent=1))
    return index


def report(teacher_root: Path, photos: Path, out: Path, n_viz: int = 3, n_stats: int = 200,
           size: tuple[int, int] = (320, 240), seed: int = 0, n_lines: int = 16) -> dict:
    """Valid-token statistics of ``TeacherPairs`` samples and ``n_viz`` side-by-side pictures (lines join a subset
    of valid token warps A→B), so the pseudo warp can be checked by eye."""
    from matcher.train.realmv_data import TeacherPairs, read_teacher_index, resolve_photos_root
    from matcher.train.supervision import token_centers_np

    recs, idx = read_teacher_index(teacher_root)
    if not recs:
        raise DmVoError(f"{teacher_root}: the index holds no pairs; rebuild with a lower --min-inliers")
    hw = (size[1], size[0])
    src = TeacherPairs(recs, resolve_photos_root(idx, recs, [str(photos)]), hw, seed, augment=False)
    c = token_centers_np((hw[0] // 8, hw[1] // 8))
    fr01, fr10 = [], []
    corr, corr_shuffled = [], []
    for k in range(n_stats):
        s = src.sample(k)
        fr01.append(float(s["valid01"].float().mean()))
        fr10.append(float(s["valid10"].float().mean()))
        v = s["valid01"].numpy()
        if v.sum() >= 20:  # image A at valid tokens against image B at their warp (slightly blurred)
            a = cv2.GaussianBlur(s["image0"][0].numpy(), (0, 0), 1.5)
            b = cv2.GaussianBlur(s["image1"][0].numpy(), (0, 0), 1.5)
            pa, pb = c[v].astype(np.float32), s["w01"].numpy()[v].astype(np.float32)
            ia = cv2.remap(a, pa[:, :1], pa[:, 1:], cv2.INTER_LINEAR).ravel()
            ib = cv2.remap(b, pb[:, :1], pb[:, 1:], cv2.INTER_LINEAR).ravel()
            corr.append(float(np.corrcoef(ia, ib)[0, 1]))
            corr_shuffled.append(float(np.corrcoef(ia, np.roll(ib, len(ib) // 2))[0, 1]))
    rng = np.random.default_rng(seed)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for k in range(n_viz):
        s = src.sample(1000 + k)
        a = (s["image0"][0].numpy() * 255).astype(np.uint8)
        b = (s["image1"][0].numpy() * 255).astype(np.uint8)
        canvas = cv2.cvtColor(np.concatenate([a, b], 1), cv2.COLOR_GRAY2BGR)
        canvas = cv2.resize(canvas, None, fx=2, fy=2, interpolation=cv2.INTER_NEAREST)
        v = np.flatnonzero(s["valid01"].numpy())
        pick = rng.choice(v, size=min(n_lines, len(v)), replace=False) if len(v) else v
        w01 = s["w01"].numpy()
        for j, i in enumerate(pick):
            col = tuple(int(x) for x in cv2.applyColorMap(np.uint8([[j * 255 // max(1, len(pick))]]), cv2.COLORMAP_HSV)[0, 0])
            pa = (2 * c[i] + 0.5).astype(int)
            pb = (2 * (w01[i] + np.array([hw[1], 0])) + 0.5).astype(int)
            cv2.circle(canvas, tuple(int(x) for x in pa), 6, col, 2, cv2.LINE_AA)
            cv2.circle(canvas, tuple(int(x) for x in pb), 6, col, 2, cv2.LINE_AA)
            cv2.line(canvas, tuple(int(x) for x in pa), tuple(int(x) for x in pb), col, 1, cv2.LINE_AA)
            for q in (pa, pb):
                cv2.putText(canvas, str(j), (int(q[0]) + 7, int(q[1]) - 7), cv2.FONT_HERSHEY_SIMPLEX, 0.5, col, 1,
                            cv2.LINE_AA)
        cv2.putText(canvas, f"sample {1000 + k}: {float(s['valid01'].float().mean()):.0%} of A tokens valid",
                    (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 255, 255), 1, cv2.LINE_AA)
        p = out / f"sample_{1000 + k}.png"
        with atomic_path(p) as tmp:
            ok, buf = cv2.imencode(".png", canvas)
            tmp.write_bytes(buf.tobytes())
        written.append(str(p))
    stats = {"samples": n_stats, "valid01_mean": float(np.mean(fr01)), "valid01_median": float(np.median(fr01)),
             "valid10_mean": float(np.mean(fr10)), "valid01_p10": float(np.percentile(fr01, 10)),
             "valid01_p90": float(np.percentile(fr01, 90)),
             "intensity_corr_median": float(np.median(corr)) if corr else float("nan"),
             "intensity_corr_shuffled_median": float(np.median(corr_shuffled)) if corr else float("nan"),
             "pictures": written}
    with atomic_path(out / "stats.json") as tmp:
        tmp.write_text(json.dumps(stats, indent=1))
    return stats


def main(argv: list[str] | None = None) -> int:
    from apps.user_errors import OneLineArgumentParser  # usage errors on one line

    ap = OneLineArgumentParser(prog="build_teacher_pairs", description=__doc__.split("\n\n")[0])
    ap.add_argument("--photos", default="../shared/data/photos", help="photos root (../shared/data/photos)")
    ap.add_argument("--out", default="work_data/teacher",
                    help="output directory; an earlier build_teacher_pairs result there is replaced atomically")
    ap.add_argument("--overwrite", action="store_true", help="replace --out even if this script did not write it")
    ap.add_argument("--max-side", type=int, default=640)
    ap.add_argument("--top-k", type=int, default=4096, help="XFeat keypoints per image")
    ap.add_argument("--lg-top-k", type=int, default=1024, help="strongest keypoints given to LighterGlue")
    ap.add_argument("--min-inliers", type=int, default=150)
    ap.add_argument("--prefilter-min", type=int, default=40, help="XFeat-MNN F inliers needed to run LighterGlue")
    ap.add_argument("--no-sift", action="store_true", help="do not densify with SIFT matches")
    ap.add_argument("--sets", nargs="*", help="only these sets (name or prefix, e.g. stereo_eth3d_twoview)")
    ap.add_argument("--limit", type=int, help="only the first N candidate pairs (smoke tests)")
    ap.add_argument("--device", default="cpu", help="torch device for XFeat/LighterGlue (cpu, cuda)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--viz", metavar="DIR", help="also write sample pictures and valid-token statistics to DIR")
    ap.add_argument("--viz-only", action="store_true", help="skip building; only --viz from the existing --out")
    args = ap.parse_args(argv)
    from apps.user_errors import report_user_errors

    return report_user_errors("build_teacher_pairs", lambda: _run(args))


def _run(args: argparse.Namespace) -> int:
    import torch

    torch.set_num_threads(max(1, args.threads))
    cfg = BuildConfig(max_side=args.max_side, top_k=args.top_k, lg_top_k=args.lg_top_k,
                      min_inliers=args.min_inliers, prefilter_min=args.prefilter_min, sift=not args.no_sift,
                      device=args.device)
    if not args.viz_only:
        from dm_vo.output_guard import check_output

        check_output(args.out, "build_teacher_pairs", inputs=[args.photos], overwrite=args.overwrite)
    idx = None if args.viz_only else build(Path(args.photos), Path(args.out), cfg, args.sets, args.limit)
    stats = report(Path(args.out), Path(args.photos), Path(args.viz)) if args.viz else None
    if stats:
        print(f"valid tokens per sample (A→B): mean {stats['valid01_mean']:.1%}, median {stats['valid01_median']:.1%}, "
              f"p10 {stats['valid01_p10']:.1%}, p90 {stats['valid01_p90']:.1%}; intensity corr A(token)~B(warp) median "
              f"{stats['intensity_corr_median']:.3f} (shuffled {stats['intensity_corr_shuffled_median']:.3f}); "
              f"pictures in {args.viz}")
    if idx is None:
        return 0
    for name, st in idx["sets"].items():
        print(f"{name:40s} considered {st['considered']:4d}  prefilter-rejected {st['prefilter_rejected']:4d}  "
              f"kept {st['kept']:4d}  median inliers {st['median_inliers']:.0f}")
    print(f"kept {idx['kept']} of {idx['considered']} pairs in {idx['seconds']:.0f} s → {args.out}/index.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
