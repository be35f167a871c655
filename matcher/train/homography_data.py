"""Homography pairs from real photographs: a random crop as image A, the photo warped by a random homography as B.

B is rendered from the full photo (not from A), so content outside A's view is real image content rather than black
borders. Samples are a pure function of (seed, index), which makes data order reproducible and resume exact.
"""

from __future__ import annotations

import csv
import hashlib
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch

from matcher.errors import MatcherError
from matcher.train.augment import PhotometricConfig, photometric
from matcher.train.supervision import token_centers_np, warp_homography

IMAGE_EXT = {".jpg", ".jpeg", ".png", ".bmp", ".ppm", ".pgm", ".tif", ".tiff"}


@dataclass
class HomographyConfig:
    """Random homography range (TRAINING_NOTES: rotation ±25°, scale 0.7–1.4, perspective)."""

    max_rotation_deg: float = 25.0
    scale_range: tuple[float, float] = (0.7, 1.4)
    max_translation: float = 0.15  # fraction of image size
    max_perspective: float = 0.1  # corner jitter, fraction of image size
    crop_fraction: tuple[float, float] = (0.45, 1.0)  # crop width of A relative to the photo
    photometric: PhotometricConfig = field(default_factory=PhotometricConfig)


def list_photos(root: str | Path) -> list[tuple[Path, str]]:
    """(path, stable id) of every training photo under ``root``: ``files.csv`` rows of kind ``image`` if present,
    else every image file found recursively. The id (sha256 or relative path) decides the hold-out split."""
    root = Path(root)
    if not root.is_dir():
        raise MatcherError(f"{root}: photo directory not found; pass data.photos_root pointing at real photographs")
    out: list[tuple[Path, str]] = []
    index = root / "files.csv"
    if index.is_file():
        with open(index, newline="") as f:
            for row in csv.DictReader(f):
                if row.get("kind") != "image":
                    continue
                p = root / row["set"] / row["file"]
                if p.suffix.lower() in IMAGE_EXT and p.is_file():
                    out.append((p, row.get("sha256") or str(p.relative_to(root))))
    else:
        for p in sorted(root.rglob("*")):
            if p.suffix.lower() in IMAGE_EXT:
                out.append((p, str(p.relative_to(root))))
    if not out:
        raise MatcherError(f"{root}: no images found; expected files.csv or image files")
    return sorted(out, key=lambda t: str(t[0]))


def split_photos(photos: list[tuple[Path, str]], val_fraction: float = 0.05) -> tuple[list[Path], list[Path]]:
    """Deterministic hold-out by hash of the photo id: about ``val_fraction`` of the photos go to validation."""
    train, val = [], []
    for p, pid in photos:
        h = int(hashlib.sha256(pid.encode()).hexdigest()[:8], 16) / 0xFFFFFFFF
        (val if h < val_fraction else train).append(p)
    return train, val


class PhotoCache:
    """Grayscale photos decoded once and downscaled to at most ``max_side`` pixels (decoding 3-MP JPEGs per step
    would cost more than the step)."""

    def __init__(self, max_side: int) -> None:
        self.max_side = max_side
        self._cache: dict[Path, np.ndarray] = {}

    def get(self, path: Path) -> np.ndarray:
        img = self._cache.get(path)
        if img is None:
            img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
            if img is None:
                raise MatcherError(f"{path}: cannot decode image; remove it or fix the photo directory")
            s = self.max_side / max(img.shape)
            if s < 1.0:
                img = cv2.resize(img, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
            self._cache[path] = img
        return img


def random_homography(rng: np.random.Generator, hw: tuple[int, int], cfg: HomographyConfig) -> np.ndarray:
    """H (image A → image B pixels) from a rotation/scale/translation about the centre plus corner jitter."""
    h, w = hw
    c = np.array([(w - 1) / 2, (h - 1) / 2])
    corners = np.array([[0, 0], [w - 1, 0], [w - 1, h - 1], [0, h - 1]], dtype=np.float64)
    th = np.deg2rad(rng.uniform(-cfg.max_rotation_deg, cfg.max_rotation_deg))
    s = float(np.exp(rng.uniform(np.log(cfg.scale_range[0]), np.log(cfg.scale_range[1]))))
    R = s * np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    t = rng.uniform(-cfg.max_translation, cfg.max_translation, 2) * np.array([w, h])
    dst = (corners - c) @ R.T + c + t
    dst += rng.uniform(-cfg.max_perspective, cfg.max_perspective, (4, 2)) * np.array([w, h])
    return cv2.getPerspectiveTransform(corners.astype(np.float32), dst.astype(np.float32)).astype(np.float64)


def make_pair(
    photo: np.ndarray, rng: np.random.Generator, hw: tuple[int, int], cfg: HomographyConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(image A, image B, H_AB) from one photo."""
    h, w = hw
    ph, pw = photo.shape
    aspect = w / h
    frac = rng.uniform(*cfg.crop_fraction)
    cw = min(pw, ph * aspect) * frac
    ch = cw / aspect
    x0 = rng.uniform(0, max(pw - cw, 0))
    y0 = rng.uniform(0, max(ph - ch, 0))
    sx, sy = w / cw, h / ch
    # photo → A: p_A = (p − origin + 0.5)·s − 0.5 (pixel-centre convention)
    A0 = np.array([[sx, 0, (0.5 - x0) * sx - 0.5], [0, sy, (0.5 - y0) * sy - 0.5], [0, 0, 1]], dtype=np.float64)
    H = random_homography(rng, hw, cfg)
    interp = cv2.INTER_AREA if sx < 1 else cv2.INTER_LINEAR
    img0 = cv2.warpPerspective(photo, A0, (w, h), flags=interp, borderMode=cv2.BORDER_REFLECT)
    img1 = cv2.warpPerspective(photo, H @ A0, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    return img0, img1, H


def to_tensor(img: np.ndarray) -> torch.Tensor:
    """uint8 [H,W] → float [1,H,W] in [0,1]."""
    return torch.from_numpy(img).float().div_(255.0)[None]


def warp_sample(img0: np.ndarray, img1: np.ndarray, w01: np.ndarray, v01: np.ndarray, w10: np.ndarray,
                v10: np.ndarray, source: str, F01: np.ndarray | None = None, band_px: float = 0.0) -> dict:
    """The training sample every pair source yields: both images and the token-centre warps A→B and B→A.

    ``F01`` (3x3, network-input pixels, ``x1ᵀ F01 x0 = 0``) and ``band_px`` > 0: the pair's true geometry where its
    labels are sparse; the matching loss then leaves entries of unlabelled tokens within ``band_px`` of their
    epipolar lines out of the negatives (``matcher.train.losses.epipolar_unknowns``). Without them (the default)
    every unlabelled entry is a negative.
    """
    return {
        "F01": torch.from_numpy(np.zeros((3, 3)) if F01 is None else np.asarray(F01, np.float64)).float(),
        "epipolar_band": torch.tensor(0.0 if F01 is None else float(band_px)),
        "image0": to_tensor(img0),
        "image1": to_tensor(img1),
        "w01": torch.from_numpy(w01).float(),
        "valid01": torch.from_numpy(v01),
        "w10": torch.from_numpy(w10).float(),
        "valid10": torch.from_numpy(v10),
        "source": source,
    }


class HomographyPairs:
    """Indexable source of homography training pairs; ``sample(index)`` is deterministic in (seed, index)."""

    name = "homography"

    def __init__(
        self,
        photos: list[Path],
        hw: tuple[int, int],
        seed: int = 0,
        cfg: HomographyConfig | None = None,
        augment: bool = True,
        cache: PhotoCache | None = None,
    ) -> None:
        if not photos:
            raise MatcherError("homography pairs: no photos given; check data.photos_root")
        if hw[0] % 8 or hw[1] % 8:
            raise MatcherError(f"image size {hw[1]}x{hw[0]}: must be a multiple of 8")
        self.photos = photos
        self.hw = hw
        self.seed = seed
        self.cfg = cfg or HomographyConfig()
        self.augment = augment
        self.cache = cache or PhotoCache(2 * max(hw))

    def __len__(self) -> int:
        return len(self.photos)

    def sample(self, index: int) -> dict:
        rng = np.random.default_rng([self.seed, 7, index])
        photo = self.cache.get(self.photos[int(rng.integers(len(self.photos)))])
        img0, img1, H = make_pair(photo, rng, self.hw, self.cfg)
        if self.augment:
            img0 = photometric(img0, rng, self.cfg.photometric)
            img1 = photometric(img1, rng, self.cfg.photometric)
        if rng.random() < 0.5:  # either image may be the warped one
            img0, img1, H = img1, img0, np.linalg.inv(H)
        return pair_sample(img0, img1, H, source=self.name)


def pair_sample(img0: np.ndarray, img1: np.ndarray, H: np.ndarray, source: str = "homography") -> dict:
    """Training sample dict for an image pair related by ``H`` (A → B)."""
    hw0, hw1 = img0.shape[:2], img1.shape[:2]
    c0 = token_centers_np((hw0[0] // 8, hw0[1] // 8))
    c1 = token_centers_np((hw1[0] // 8, hw1[1] // 8))
    w01, v01 = warp_homography(c0, H, hw1)
    w10, v10 = warp_homography(c1, np.linalg.inv(H), hw0)
    return warp_sample(img0, img1, w01, v01, w10, v10, source)
