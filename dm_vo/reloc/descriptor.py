"""Global image descriptor for keyframe retrieval, stored per keyframe in ``map.db``.

No trained network: a GIST/HOG-style spatial pyramid of gradient-orientation histograms (1x1, 2x2, 4x4 cells,
8 signed orientations, magnitude-weighted) concatenated with a zero-mean, unit-variance "small blurry image"
(Klein & Murray 2008, Glocker et al. 2013 use the same for keyframe relocalization). Each block is
power-normalised (signed square root, as in RootSIFT / VLAD) and L2-normalised, then the whole vector is
L2-normalised, so the dot product of two descriptors is their cosine similarity. It works with any matcher and
costs ~1 ms on a CPU.

A textureless (blank) image gives the zero vector, i.e. similarity 0 to every keyframe.
"""

from __future__ import annotations

import cv2
import numpy as np

DESCRIPTOR_KIND = "hogpyr-tiny-v1"
"""Stored in map.db meta 'descriptor_kind'; retrieval refuses maps whose descriptors are of another kind."""

_WORK_SIZE = (128, 96)  # (W, H) the image is resized to; fixed so descriptors are comparable across sizes
_TINY_SIZE = (16, 12)
_N_BINS = 8
_LEVELS = (1, 2, 4)
_TINY_WEIGHT = 0.7  # relative weight of the tiny-image block vs the orientation pyramid
_EPS = 1e-6

DESCRIPTOR_DIM = _N_BINS * sum(n * n for n in _LEVELS) + _TINY_SIZE[0] * _TINY_SIZE[1]


def _to_gray(image: np.ndarray) -> np.ndarray:
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.shape[2] == 3 else image[..., 0]
    return image


def _l2(v: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v / n if n > _EPS else np.zeros_like(v)


def _power_l2(v: np.ndarray) -> np.ndarray:
    return _l2(np.sign(v) * np.sqrt(np.abs(v)))


def _orientation_pyramid(gray: np.ndarray) -> np.ndarray:
    gx = cv2.Sobel(gray, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(gray, cv2.CV_32F, 0, 1, ksize=3)
    mag, ang = cv2.cartToPolar(gx, gy)  # ang in [0, 2pi)
    # Soft assignment to the two nearest orientation bins, so small rotations change the histogram smoothly.
    pos = ang * (_N_BINS / (2 * np.pi))
    b0 = np.floor(pos).astype(np.int32) % _N_BINS
    w1 = pos - np.floor(pos)
    b1 = (b0 + 1) % _N_BINS
    h, w = gray.shape
    channels = np.zeros((_N_BINS, h, w), np.float32)
    rows, cols = np.indices((h, w))
    np.add.at(channels, (b0, rows, cols), mag * (1.0 - w1))
    np.add.at(channels, (b1, rows, cols), mag * w1)
    # Finest grid by area pooling, coarser levels by summing cells.
    n_max = max(_LEVELS)
    fine = np.stack([cv2.resize(c, (n_max, n_max), interpolation=cv2.INTER_AREA) for c in channels], -1)
    blocks = []
    for n in _LEVELS:
        f = n_max // n
        grid = fine.reshape(n, f, n, f, _N_BINS).sum(axis=(1, 3))
        blocks.append(_power_l2(grid.reshape(-1)))
    return _l2(np.concatenate(blocks))


def _tiny_image(gray: np.ndarray) -> np.ndarray:
    tiny = cv2.resize(cv2.GaussianBlur(gray, (0, 0), 2.0), _TINY_SIZE, interpolation=cv2.INTER_AREA)
    tiny = tiny.astype(np.float32).reshape(-1)
    tiny -= tiny.mean()
    sd = float(tiny.std())
    if sd < 1.0:  # < 1 grey level of contrast: a blank image has no appearance to compare
        return np.zeros_like(tiny)
    return _l2(tiny)


def global_descriptor(image: np.ndarray) -> np.ndarray:
    """Global descriptor of ``image`` (uint8 gray or BGR, any size): float32 [DESCRIPTOR_DIM], L2-normalised
    (or all zeros for a textureless image)."""
    gray = _to_gray(np.asarray(image))
    if gray.dtype != np.uint8:
        gray = np.clip(gray, 0, 255).astype(np.uint8)
    gray = cv2.resize(gray, _WORK_SIZE, interpolation=cv2.INTER_AREA).astype(np.float32)
    pyr = _orientation_pyramid(gray)
    tiny = _tiny_image(gray)
    if not np.any(pyr) and not np.any(tiny):
        return np.zeros(DESCRIPTOR_DIM, np.float32)
    return _l2(np.concatenate([pyr, _TINY_WEIGHT * tiny])).astype(np.float32)


def is_blank(image: np.ndarray, min_std: float) -> bool:
    """Whether ``image`` has too little texture to retrieve or match anything (grey-level std below ``min_std``,
    or almost no local gradient: a smooth ramp or two flat halves are still featureless)."""
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    small = cv2.resize(gray, (160, 120), interpolation=cv2.INTER_AREA).astype(np.float32)
    lap = cv2.Laplacian(small, cv2.CV_32F)
    return float(small.std()) < min_std or float(np.abs(lap).mean()) < 0.05 * min_std
