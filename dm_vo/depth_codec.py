"""Depth maps as 16-bit PNG of millimetres: the encoding of map.db and of the in-memory keyframe store."""

from __future__ import annotations

import cv2
import numpy as np

from dm_vo.errors import DmVoError


def encode_depth_png(depth_m: np.ndarray, where: str = "depth map") -> bytes:
    """float metres -> uint16 PNG bytes (millimetres, rounded; NaN -> 0, clipped to 65.535 m)."""
    mm = np.clip(np.nan_to_num(depth_m) * 1000.0 + 0.5, 0, 65535).astype(np.uint16)
    ok, buf = cv2.imencode(".png", mm)
    if not ok:
        raise DmVoError(f"{where}: could not encode a depth map as PNG")
    return buf.tobytes()


def decode_depth_png(data: bytes, where: str = "depth map") -> np.ndarray:
    """uint16 PNG (millimetres) -> float32 metres; DmVoError when the bytes are not such a PNG."""
    mm = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED) if isinstance(data, bytes) and data else None
    if mm is None or mm.ndim != 2 or mm.dtype != np.uint16:
        raise DmVoError(f"{where}: a depth map is not a 16-bit single-channel PNG; the data is corrupt, rebuild it")
    return mm.astype(np.float32) / 1000.0
