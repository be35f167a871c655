"""Candidate teacher pairs under a photos root, and the images read for them.

Candidate pairs are every pair of images inside each multi-view set (``mv_*``: each directory that holds images is
a set; ``mv_demo_pairs`` pairs by name stem) and every rectified stereo pair (``stereo_*``: ``image_0/X`` with
``image_1/X``). Evaluation sets (``scannet_pairs``, ``tum_*``, ``kapture``) are never read.
"""

from __future__ import annotations

import itertools
import re
from pathlib import Path

import cv2
import numpy as np

from dm_vo.errors import DmVoError

IMAGE_EXT = {".jpg", ".jpeg", ".png", ".bmp", ".ppm", ".pgm", ".tif", ".tiff"}
EXCLUDED = ("scannet_pairs", "tum_", "kapture")  # evaluation sets: never training material


def _is_image(p: Path) -> bool:
    return p.is_file() and p.suffix.lower() in IMAGE_EXT


def _stem_key(stem: str) -> str:
    """``sacre_coeur1``/``sacre_coeur_A`` → ``sacre_coeur``, ``DSC_0410`` → ``DSC``, ``toronto_B`` → ``toronto``."""
    m = re.match(r"^(.*?)_?([0-9]+|[A-Za-z])$", stem)
    return m.group(1) if m and m.group(1) else stem


def image_sets(root: Path, top: Path) -> list[tuple[str, Path, list[str]]]:
    """(set name, folder, images relative to ``root``) of each folder under ``top`` that holds images, sorted; a
    folder named ``images`` takes its parent's name (``mv_llff_fern/images`` is set ``mv_llff_fern``)."""
    out = []
    for d in sorted({p.parent for p in top.rglob("*") if _is_image(p)}):
        imgs = sorted(str(p.relative_to(root)) for p in d.iterdir() if _is_image(p))
        rel = d.relative_to(root)
        out.append((str(rel.parent if rel.name == "images" and rel.parent != Path(".") else rel), d, imgs))
    return out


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
            for set_name, _, imgs in image_sets(root, top):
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
