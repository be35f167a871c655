"""Photometric augmentation of grayscale uint8 training images (deterministic given a numpy Generator)."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass
class PhotometricConfig:
    """Strength of each photometric effect; ``strength`` scales them all (0 disables augmentation)."""

    strength: float = 1.0
    brightness: float = 40.0  # ± grey levels
    contrast: float = 0.35  # ± fraction
    gamma: float = 0.4  # log-uniform ± range
    noise_std: float = 8.0  # max Gaussian noise sigma
    p_blur: float = 0.3
    p_motion_blur: float = 0.2
    p_shade: float = 0.3  # smooth illumination gradient
    p_jpeg: float = 0.3


def photometric(img: np.ndarray, rng: np.random.Generator, cfg: PhotometricConfig = PhotometricConfig()) -> np.ndarray:
    """Brightness/contrast/gamma, illumination gradient, blur, motion blur, noise and JPEG artefacts."""
    s = cfg.strength
    if s <= 0:
        return img
    x = img.astype(np.float32)
    if rng.random() < cfg.p_blur * s:
        k = int(rng.choice([3, 5]))
        x = cv2.GaussianBlur(x, (k, k), 0)
    if rng.random() < cfg.p_motion_blur * s:
        k = int(rng.integers(3, 8))
        ker = np.zeros((k, k), np.float32)
        ker[k // 2, :] = 1.0 / k
        rot = cv2.getRotationMatrix2D(((k - 1) / 2, (k - 1) / 2), float(rng.uniform(0, 180)), 1.0)
        ker = cv2.warpAffine(ker, rot, (k, k))
        ker /= max(ker.sum(), 1e-6)
        x = cv2.filter2D(x, -1, ker)
    c = 1.0 + rng.uniform(-cfg.contrast, cfg.contrast) * s
    b = rng.uniform(-cfg.brightness, cfg.brightness) * s
    x = (x - 128.0) * c + 128.0 + b
    if rng.random() < cfg.p_shade * s:
        h, w = x.shape
        gx, gy = rng.uniform(-1, 1, 2) * 60.0 * s
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        x = x + gx * (xx / w - 0.5) + gy * (yy / h - 0.5)
    x = np.clip(x, 0, 255)
    g = float(np.exp(rng.uniform(-cfg.gamma, cfg.gamma) * s))
    x = 255.0 * (x / 255.0) ** g
    sigma = rng.uniform(0, cfg.noise_std * s)
    if sigma > 0.5:
        x = x + rng.normal(0, sigma, x.shape).astype(np.float32)
    out = np.clip(x, 0, 255).astype(np.uint8)
    if rng.random() < cfg.p_jpeg * s:
        q = int(rng.integers(30, 90))
        ok, buf = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, q])
        if ok:
            out = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)
    return out
