"""Run the teacher over every candidate pair of a photos root and write the pair directory atomically.

Output: ``<out>/pairs/NNNNN.npz`` (points0, points1 in resized pixels, image0/image1 relative to the photos root,
size0/size1 as (W, H), inliers, F, source per point: 0 LighterGlue, 1 XFeat MNN, 2 SIFT) and ``<out>/index.json``
(format ``matcher.train.realmv_data.FORMAT``); the directory is replaced atomically.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import cv2
import numpy as np

from dm_vo.atomic import atomic_dir
from dm_vo.errors import DmVoError
from dm_vo.teacher_pairs.candidates import candidate_pairs
from dm_vo.teacher_pairs.teacher import BuildConfig, Teacher, process_pair


def build(photos: Path, out: Path, cfg: BuildConfig, sets: list[str] | None = None, limit: int | None = None,
          teacher: Teacher | None = None) -> dict:
    """Run the teacher (default ``Teacher(cfg)``) over every candidate pair and write the pair directory
    atomically; returns the index."""
    from tqdm import tqdm

    from matcher.train.realmv_data import FORMAT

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
    teacher = Teacher(cfg) if teacher is None else teacher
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
