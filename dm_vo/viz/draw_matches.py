"""Side-by-side match drawing, lines coloured by confidence (turbo colormap: blue = low, red = high)."""

from __future__ import annotations

import os

import cv2
import numpy as np

from dm_vo.atomic import write_bytes_atomic
from dm_vo.errors import DmVoError


def _bgr(image: np.ndarray) -> np.ndarray:
    if image.ndim == 2:
        return cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    if image.shape[2] == 4:
        return cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
    return image.copy()


def confidence_colors(confidence: np.ndarray) -> np.ndarray:
    """BGR uint8 colours [K,3] for confidences in [0,1]."""
    c = np.clip(np.asarray(confidence, dtype=np.float64), 0.0, 1.0)
    lut = cv2.applyColorMap(np.arange(256, dtype=np.uint8)[:, None], cv2.COLORMAP_TURBO)[:, 0]
    return lut[np.round(c * 255).astype(int)]


def draw_matches(
    image0: np.ndarray,
    image1: np.ndarray,
    kpts0: np.ndarray,
    kpts1: np.ndarray,
    confidence: np.ndarray,
    max_matches: int = 2000,
    text: str | None = None,
    thickness: int = 1,
) -> np.ndarray:
    """Draw image0 | image1 side by side (tops aligned) with a line per match; highest-confidence on top.

    Keypoints are in each image's own pixels. At most ``max_matches`` lines (the most confident) are drawn.
    """
    a, b = _bgr(image0), _bgr(image1)
    h = max(a.shape[0], b.shape[0])
    canvas = np.zeros((h, a.shape[1] + b.shape[1], 3), np.uint8)
    canvas[: a.shape[0], : a.shape[1]] = a
    canvas[: b.shape[0], a.shape[1] :] = b
    conf = np.asarray(confidence, dtype=np.float64).reshape(-1)
    order = np.argsort(conf, kind="stable")[-max_matches:] if max_matches > 0 else np.zeros(0, int)
    colors = confidence_colors(conf)
    shift = 4  # sub-pixel drawing
    for k in order:
        p0 = np.round(np.asarray(kpts0[k], dtype=np.float64) * (1 << shift)).astype(int)
        p1 = np.round((np.asarray(kpts1[k], dtype=np.float64) + (a.shape[1], 0)) * (1 << shift)).astype(int)
        col = tuple(int(v) for v in colors[k])
        cv2.line(canvas, tuple(p0), tuple(p1), col, thickness, cv2.LINE_AA, shift)
        cv2.circle(canvas, tuple(p0), 2 << shift, col, -1, cv2.LINE_AA, shift)
        cv2.circle(canvas, tuple(p1), 2 << shift, col, -1, cv2.LINE_AA, shift)
    if text:
        scale = max(0.4, h / 900)
        cv2.putText(canvas, text, (8, int(24 * scale + 4)), cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(canvas, text, (8, int(24 * scale + 4)), cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), 1,
                    cv2.LINE_AA)
    return canvas


def save_image(path: str | os.PathLike, image: np.ndarray) -> None:
    """Write an image atomically; the format follows the extension (.png, .jpg, ...)."""
    ext = os.path.splitext(str(path))[1].lower() or ".png"
    try:
        ok, buf = cv2.imencode(ext, image)
    except cv2.error:
        ok = False
    if not ok:
        raise DmVoError(f"{path}: cannot encode an image with extension '{ext}'; use .png or .jpg")
    write_bytes_atomic(path, buf.tobytes())
