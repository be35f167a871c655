"""Textures for synthetic scenes: real photographs when available, procedural patterns otherwise.

Every texture is a uint8 BGR mip pyramid (level 0 at most ``max_size`` pixels on its long side) so the renderer
can sample near the pixel footprint and avoid aliasing shimmer. Photos are picked by seed, loaded once per process
and cached; nothing here depends on the photos being present.
"""

from __future__ import annotations

import functools
import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

PHOTO_SUFFIXES = (".jpg", ".png")
# Sub-trees of the photo collection that are not colour photographs.
_SKIP_PARTS = {"depth", "disp", "disparity", "mask", "masks"}


@dataclass(frozen=True)
class Texture:
    """A mip pyramid of one image; ``levels[0]`` is the full-resolution texture."""

    name: str
    levels: tuple[np.ndarray, ...]

    @property
    def width(self) -> int:
        return int(self.levels[0].shape[1])

    @property
    def height(self) -> int:
        return int(self.levels[0].shape[0])


def build_pyramid(img: np.ndarray, min_size: int = 8) -> tuple[np.ndarray, ...]:
    levels = [np.ascontiguousarray(img)]
    while min(levels[-1].shape[:2]) >= 2 * min_size:
        levels.append(cv2.pyrDown(levels[-1]))
    for lv in levels:
        lv.flags.writeable = False  # textures are cached and shared between scenes
    return tuple(levels)


def default_photo_dir() -> Path | None:
    """``$DMVO_PHOTOS``, else ``$DMVO_DATA/photos``, else ``../shared/data/photos`` beside the checkout."""
    env = os.environ.get("DMVO_PHOTOS")
    if env:
        return Path(env)
    data = os.environ.get("DMVO_DATA")
    if data:
        return Path(data) / "photos"
    return Path(__file__).resolve().parents[3] / "shared" / "data" / "photos"


@functools.lru_cache(maxsize=8)
def list_photos(photo_dir: str) -> tuple[str, ...]:
    """Sorted photo paths under ``photo_dir`` (only ``.jpg``/``.png``, depth maps and masks skipped)."""
    root = Path(photo_dir)
    if not root.is_dir():
        return ()
    out = []
    for p in root.rglob("*"):
        if p.suffix not in PHOTO_SUFFIXES or not p.is_file():
            continue
        parts = {q.lower() for q in p.relative_to(root).parts[:-1]}
        if parts & _SKIP_PARTS or "depth" in p.name.lower():
            continue
        out.append(str(p))
    return tuple(sorted(out))


@functools.lru_cache(maxsize=256)
def load_photo(path: str, max_size: int = 512) -> Texture | None:
    """Load a photo as a texture pyramid, downscaled to ``max_size`` on its long side (cached)."""
    img = cv2.imread(path, cv2.IMREAD_COLOR)
    if img is None or min(img.shape[:2]) < 32:
        return None
    s = max_size / max(img.shape[:2])
    if s < 1:
        img = cv2.resize(img, (max(1, round(img.shape[1] * s)), max(1, round(img.shape[0] * s))), interpolation=cv2.INTER_AREA)
    return Texture(Path(path).name, build_pyramid(img))


@functools.lru_cache(maxsize=1)
def _matplotlib_samples() -> tuple[Texture, ...]:
    """The sample photographs that ship with matplotlib (used when no photo collection is present)."""
    try:
        import matplotlib

        d = Path(matplotlib.get_data_path()) / "sample_data"
    except Exception:  # pragma: no cover - matplotlib missing
        return ()
    out = []
    for name in ("grace_hopper.jpg",):
        t = load_photo(str(d / name)) if (d / name).is_file() else None
        if t is not None:
            out.append(t)
    return tuple(out)


def _noise(rng: np.random.Generator, size: int, cells: int) -> np.ndarray:
    """Smooth value noise in [0, 1]: random ``cells`` x ``cells`` grid upsampled bicubically."""
    g = rng.random((cells, cells)).astype(np.float32)
    return np.clip(cv2.resize(g, (size, size), interpolation=cv2.INTER_CUBIC), 0, 1)


def procedural_texture(rng: np.random.Generator, size: int = 512) -> Texture:
    """A richly structured random texture (multi-scale noise, shapes, stripes), deterministic for ``rng``."""
    return _procedural_texture(int(rng.integers(2**62)), int(size))


@functools.lru_cache(maxsize=64)
def _procedural_texture(seed: int, size: int) -> Texture:
    """Cached by seed: regenerating a scene (same seed) reuses its textures."""
    rng = np.random.default_rng(seed)
    kind = int(rng.integers(4))
    base = rng.uniform(40, 215, size=3)
    tint = rng.uniform(-80, 80, size=3)
    n = sum(_noise(rng, size, c) * w for c, w in ((4, 0.5), (16, 0.3), (64, 0.2)))
    img = base[None, None, :] + (n[..., None] - 0.5) * tint[None, None, :] * 2
    img = np.clip(img, 0, 255).astype(np.uint8)
    if kind == 0:  # random shapes
        for _ in range(int(rng.integers(60, 140))):
            col = tuple(int(c) for c in rng.integers(0, 256, 3))
            x, y = (int(v) for v in rng.integers(0, size, 2))
            r = int(rng.integers(4, size // 10))
            if rng.random() < 0.5:
                cv2.circle(img, (x, y), r, col, -1, lineType=cv2.LINE_AA)
            else:
                cv2.rectangle(img, (x - r, y - r // 2), (x + r, y + r // 2), col, -1, lineType=cv2.LINE_AA)
    elif kind == 1:  # stripes / wood-like grain
        yy, xx = np.mgrid[0:size, 0:size].astype(np.float32)
        ang = rng.uniform(0, np.pi)
        freq = rng.uniform(0.05, 0.3)
        warp = _noise(rng, size, 8) * rng.uniform(5, 30)
        s = 0.5 + 0.5 * np.sin((xx * np.cos(ang) + yy * np.sin(ang)) * freq + warp)
        col2 = rng.uniform(0, 255, size=3)
        img = np.clip(img * (1 - 0.6 * s[..., None]) + col2 * 0.6 * s[..., None], 0, 255).astype(np.uint8)
    elif kind == 2:  # tiles with jittered colours
        cells = int(rng.integers(4, 12))
        step = size // cells
        for i in range(cells + 1):
            for j in range(cells + 1):
                col = np.clip(base + rng.normal(0, 45, 3), 0, 255)
                cv2.rectangle(img, (i * step + 2, j * step + 2), ((i + 1) * step - 2, (j + 1) * step - 2),
                              tuple(int(c) for c in col), -1)
        img = np.clip(img.astype(np.float32) + (n[..., None] - 0.5) * 60, 0, 255).astype(np.uint8)
    else:  # blobs and lines
        for _ in range(int(rng.integers(30, 80))):
            col = tuple(int(c) for c in rng.integers(0, 256, 3))
            p1 = tuple(int(v) for v in rng.integers(0, size, 2))
            p2 = tuple(int(v) for v in rng.integers(0, size, 2))
            cv2.line(img, p1, p2, col, int(rng.integers(1, 6)), lineType=cv2.LINE_AA)
        for _ in range(int(rng.integers(10, 30))):
            col = tuple(int(c) for c in rng.integers(0, 256, 3))
            c = tuple(int(v) for v in rng.integers(0, size, 2))
            axes = tuple(int(v) for v in rng.integers(5, size // 6, 2))
            cv2.ellipse(img, c, axes, float(rng.uniform(0, 180)), 0, 360, col, -1, lineType=cv2.LINE_AA)
    _add_detail(rng, img)
    return Texture(f"procedural-{kind}", build_pyramid(img))


def _add_detail(rng: np.random.Generator, img: np.ndarray) -> None:
    """Small distinctive marks (dots, strokes, glyphs) and fine grain in place, so every patch is matchable."""
    size = img.shape[0]
    for _ in range(int(rng.integers(150, 300))):
        col = tuple(int(c) for c in rng.integers(0, 256, 3))
        x, y = (int(v) for v in rng.integers(0, size, 2))
        k = rng.random()
        if k < 0.4:
            cv2.circle(img, (x, y), int(rng.integers(2, 9)), col, -1, lineType=cv2.LINE_AA)
        elif k < 0.75:
            dx, dy = (int(v) for v in rng.integers(-14, 15, 2))
            cv2.line(img, (x, y), (x + dx, y + dy), col, int(rng.integers(1, 3)), lineType=cv2.LINE_AA)
        else:
            ch = chr(int(rng.integers(33, 127)))
            cv2.putText(img, ch, (x, y), cv2.FONT_HERSHEY_SIMPLEX, float(rng.uniform(0.4, 1.0)), col,
                        int(rng.integers(1, 3)), cv2.LINE_AA)
    grain = (_noise(rng, size, size // 4) - 0.5) * 40
    img[:] = np.clip(img.astype(np.float32) + grain[..., None], 0, 255).astype(np.uint8)


def pick_textures(rng: np.random.Generator, count: int, source: str = "auto", photo_dir: str | os.PathLike | None = None,
                  max_size: int = 512) -> list[Texture]:
    """``count`` textures chosen by ``rng``.

    ``source``: ``"photos"`` (photos when present, else procedural), ``"procedural"``, or ``"auto"`` (photos when
    present, mixed with some procedural ones; matplotlib's sample photos plus procedural ones otherwise).
    """
    if source not in ("auto", "photos", "procedural"):
        raise ValueError(f"unknown texture source {source!r}")
    pdir = Path(photo_dir) if photo_dir is not None else default_photo_dir()
    photos = list_photos(str(pdir)) if (pdir is not None and source != "procedural") else ()
    out: list[Texture] = []
    samples = list(_matplotlib_samples()) if (not photos and source == "auto") else []
    tries = 0
    while len(out) < count:
        tries += 1
        use_photo = bool(photos) and (source == "photos" or rng.random() < 0.8) and tries < 10 * count
        if use_photo:
            t = load_photo(photos[int(rng.integers(len(photos)))], max_size)
            if t is not None:
                out.append(t)
            continue
        if samples and rng.random() < 0.15:
            out.append(samples[int(rng.integers(len(samples)))])
            continue
        out.append(procedural_texture(rng, max_size))
    return out
