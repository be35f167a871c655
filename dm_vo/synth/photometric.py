"""Camera effects applied to rendered images: exposure changes, motion blur, sensor noise, JPEG compression.

Each effect is a pure function of its inputs and an explicit ``rng`` so sequences stay deterministic per seed.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import numpy as np


@dataclass
class PhotometricConfig:
    exposure: float = 0.25  # peak relative gain change over a sequence (0 = constant exposure)
    exposure_steps: int = 1  # sudden auto-exposure jumps per sequence (smoothed over a few frames)
    noise_sigma: float = 2.0  # Gaussian read noise, grey levels
    shot_noise: float = 0.02  # signal-dependent noise: sigma = shot_noise * sqrt(255 * value)
    motion_blur: float = 0.5  # shutter time as a fraction of the frame interval (0 = no blur)
    blur_samples: int = 5
    vignetting: float = 0.15  # brightness fall-off at the image corners
    jpeg_quality: int | None = None  # recompress the image (None = leave it; writers compress on their own)


def exposure_curve(rng: np.random.Generator, n: int, cfg: PhotometricConfig) -> np.ndarray:
    """Per-frame exposure gain: a slow drift plus a few smoothed auto-exposure steps."""
    if n <= 0:
        return np.zeros(0)
    if cfg.exposure <= 0:
        return np.ones(n)
    t = np.linspace(0, 1, n)
    k = np.arange(1, 4)
    amp = rng.normal(size=3) / k
    ph = rng.uniform(0, 2 * np.pi, 3)
    drift = np.sum(amp[None] * np.sin(2 * np.pi * k[None] * t[:, None] / 2 + ph[None]), axis=1)
    drift /= max(np.abs(drift).max(), 1e-9)
    log_gain = 0.5 * cfg.exposure * drift
    for _ in range(cfg.exposure_steps):
        s = int(rng.integers(0, n))
        step = np.zeros(n)
        step[s:] = rng.uniform(-1, 1) * 0.5 * cfg.exposure
        kernel = np.ones(5) / 5
        log_gain += np.convolve(np.pad(step, 2, mode="edge"), kernel, mode="valid")
    return np.exp(log_gain)


def motion_blur(image: np.ndarray, flow: np.ndarray, samples: int = 7) -> np.ndarray:
    """Average ``image`` along the per-pixel flow [H,W,2] (pixels moved during the shutter), centred on each pixel."""
    peak = float(np.abs(flow).max()) if flow.size else 0.0
    if samples <= 1 or peak < 0.25:
        return image
    samples = int(min(samples, max(2, np.ceil(peak) + 1)))  # about one sample per pixel of motion
    u, v = _grid(image.shape[0], image.shape[1])
    acc = np.zeros(image.shape, dtype=np.uint16)
    for a in np.linspace(-0.5, 0.5, samples, dtype=np.float32):
        cv2.add(acc, cv2.remap(image, u + a * flow[..., 0], v + a * flow[..., 1], cv2.INTER_LINEAR,
                               borderMode=cv2.BORDER_REPLICATE), dst=acc, dtype=cv2.CV_16U)
    return ((acc.astype(np.float32) + samples / 2) / samples).astype(np.uint8)


@functools.lru_cache(maxsize=4)
def _grid(H: int, W: int) -> tuple[np.ndarray, np.ndarray]:
    u, v = np.meshgrid(np.arange(W, dtype=np.float32), np.arange(H, dtype=np.float32))
    u.flags.writeable = False
    v.flags.writeable = False
    return u, v


def vignette(shape: tuple[int, int], strength: float) -> np.ndarray:
    H, W = shape
    y, x = np.mgrid[0:H, 0:W].astype(np.float32)
    r2 = ((x - (W - 1) / 2) / (W / 2)) ** 2 + ((y - (H - 1) / 2) / (H / 2)) ** 2
    return (1.0 - strength * r2 / 2.0).astype(np.float32)


def apply_sensor(image: np.ndarray, gain: float, rng: np.random.Generator, cfg: PhotometricConfig,
                 vig: np.ndarray | None = None) -> np.ndarray:
    """Exposure gain, vignetting, shot + read noise and optional JPEG on a uint8 BGR image."""
    img = image.astype(np.float32) * np.float32(gain)
    if vig is not None:
        img *= vig[..., None]
    if cfg.shot_noise > 0 or cfg.noise_sigma > 0:
        sigma = np.sqrt(np.float32(cfg.noise_sigma) ** 2
                        + (np.float32(cfg.shot_noise) ** 2) * 255.0 * np.clip(img, 0, 255))
        img += sigma * rng.standard_normal(img.shape, dtype=np.float32)
    out = np.clip(img + 0.5, 0, 255).astype(np.uint8)
    if cfg.jpeg_quality is not None:
        out = jpeg_roundtrip(out, cfg.jpeg_quality)
    return out


def jpeg_roundtrip(image: np.ndarray, quality: int) -> np.ndarray:
    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:  # pragma: no cover - OpenCV always encodes uint8 BGR
        raise RuntimeError("JPEG encoding failed")
    return cv2.imdecode(buf, cv2.IMREAD_COLOR)
