"""Decode image payloads from logs (raw ``sensor_msgs/Image`` / ``foxglove.RawImage`` buffers and compressed
JPEG / PNG / WebP / ``compressedDepth``) into dm-vo's conventions: colour -> uint8 gray [H,W] or BGR [H,W,3];
depth -> float32 metres (0 = invalid). Anything that cannot be decoded raises a one-line ``DmVoError``.
"""

from __future__ import annotations

import struct

import cv2
import numpy as np

from dm_vo.errors import DmVoError
from dm_vo.frame_checks import check_image_pixels


def _cv(name: str, fallback: str) -> int:
    return int(getattr(cv2, name, getattr(cv2, fallback)))


# encoding -> (numpy dtype, channels, layout). Layout says how to reach gray/BGR.
RAW_ENCODINGS: dict[str, tuple[str, int, str]] = {
    "mono8": ("u1", 1, "gray"), "8uc1": ("u1", 1, "gray"),
    "mono16": ("u2", 1, "gray"), "16uc1": ("u2", 1, "gray"),
    "32fc1": ("f4", 1, "gray"),
    "rgb8": ("u1", 3, "rgb"), "bgr8": ("u1", 3, "bgr"), "8uc3": ("u1", 3, "bgr"),
    "rgba8": ("u1", 4, "rgba"), "bgra8": ("u1", 4, "bgra"), "8uc4": ("u1", 4, "bgra"),
    "rgb16": ("u2", 3, "rgb"), "bgr16": ("u2", 3, "bgr"), "rgba16": ("u2", 4, "rgba"), "bgra16": ("u2", 4, "bgra"),
    "bayer_rggb8": ("u1", 1, "bayer_rggb"), "bayer_bggr8": ("u1", 1, "bayer_bggr"),
    "bayer_gbrg8": ("u1", 1, "bayer_gbrg"), "bayer_grbg8": ("u1", 1, "bayer_grbg"),
    "bayer_rggb16": ("u2", 1, "bayer_rggb"), "bayer_bggr16": ("u2", 1, "bayer_bggr"),
    "bayer_gbrg16": ("u2", 1, "bayer_gbrg"), "bayer_grbg16": ("u2", 1, "bayer_grbg"),
    "uyvy": ("u1", 2, "uyvy"), "yuv422": ("u1", 2, "uyvy"),
    "yuyv": ("u1", 2, "yuyv"), "yuv422_yuy2": ("u1", 2, "yuyv"),
}

# OpenCV names Bayer patterns by the second row (cv_bridge's mapping); OpenCV >= 4.x also has explicit aliases.
_BAYER = {
    "bayer_rggb": _cv("COLOR_BayerRGGB2BGR", "COLOR_BayerBG2BGR"),
    "bayer_bggr": _cv("COLOR_BayerBGGR2BGR", "COLOR_BayerRG2BGR"),
    "bayer_gbrg": _cv("COLOR_BayerGBRG2BGR", "COLOR_BayerGR2BGR"),
    "bayer_grbg": _cv("COLOR_BayerGRBG2BGR", "COLOR_BayerGB2BGR"),
}
_TO_BGR = {
    "rgb": cv2.COLOR_RGB2BGR, "rgba": cv2.COLOR_RGBA2BGR, "bgra": cv2.COLOR_BGRA2BGR,
    "uyvy": cv2.COLOR_YUV2BGR_UYVY, "yuyv": cv2.COLOR_YUV2BGR_YUYV,
}
SUPPORTED = ", ".join(sorted(RAW_ENCODINGS))


def raw_to_array(data: bytes, width: int, height: int, encoding: str, step: int = 0, bigendian: bool = False,
                 what: str = "image") -> tuple[np.ndarray, str]:
    """Raw pixel buffer -> (array [H,W] or [H,W,C] in the encoding's dtype and channel order, layout)."""
    enc = (encoding or "").strip().lower()
    if enc not in RAW_ENCODINGS:
        raise DmVoError(f"{what}: unknown image encoding {encoding!r}; supported: {SUPPORTED}")
    dtype, ch, layout = RAW_ENCODINGS[enc]
    width, height = int(width), int(height)
    if width <= 0 or height <= 0:
        raise DmVoError(f"{what}: image size {width}x{height} is empty; the message is corrupt")
    check_image_pixels(width, height, what)
    item = np.dtype(dtype).itemsize
    row = width * ch * item
    step = int(step) or row
    if step < row:
        raise DmVoError(f"{what}: row step {step} is smaller than width*bytes-per-pixel {row}; the message is corrupt")
    if isinstance(data, (list, tuple)):
        data = bytes(data)
    buf = np.frombuffer(data, dtype=np.uint8) if not isinstance(data, np.ndarray) else data.reshape(-1).view(np.uint8)
    need = step * (height - 1) + row
    if buf.size < need:
        raise DmVoError(
            f"{what}: {buf.size} bytes of pixel data, expected {step * height} for {width}x{height} {enc}; the message is "
            "corrupt or truncated"
        )
    rows = buf[: step * height]
    if rows.size < step * height:  # the last row may come without its padding
        rows = np.concatenate([rows, np.zeros(step * height - rows.size, np.uint8)])
    arr = rows.reshape(height, step)[:, :row].copy().view(np.dtype(dtype).newbyteorder(">" if bigendian else "<"))
    arr = arr.astype(np.dtype(dtype).newbyteorder("="), copy=False)
    arr = arr.reshape(height, width, ch) if ch > 1 else arr.reshape(height, width)
    return arr, layout


def to_image_u8(arr: np.ndarray, layout: str, what: str = "image") -> np.ndarray:
    """Array in some layout -> uint8 gray [H,W] or BGR [H,W,3]. 16-bit data is scaled by 1/257 (full range)."""
    code = _BAYER[layout] if layout.startswith("bayer_") else _TO_BGR.get(layout)
    try:
        out = arr if code is None else cv2.cvtColor(arr, code)
    except cv2.error:  # e.g. an odd width for 4:2:2 YUV, a Bayer image too small to demosaic
        h, w = arr.shape[:2]
        raise DmVoError(f"{what}: cannot convert {w}x{h} {layout} pixels to colour; the message is corrupt") from None
    if out.dtype == np.uint16:
        out = (out.astype(np.float32) / 257.0 + 0.5).astype(np.uint8)
    elif out.dtype != np.uint8:
        if np.issubdtype(out.dtype, np.floating):
            raise DmVoError(f"{what}: float image used as colour input; pick a colour topic (--topic), not a depth one")
        raise DmVoError(f"{what}: cannot use {out.dtype} pixels as a colour image")
    if out.ndim == 3 and out.shape[2] == 1:
        out = out[:, :, 0]
    return np.ascontiguousarray(out)


def decode_raw_image(data: bytes, width: int, height: int, encoding: str, step: int = 0, bigendian: bool = False,
                     what: str = "image") -> np.ndarray:
    """Raw buffer -> uint8 gray or BGR."""
    arr, layout = raw_to_array(data, width, height, encoding, step, bigendian, what)
    return to_image_u8(arr, layout, what)


_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}  # JPEG start-of-frame markers


def jpeg_size(f) -> tuple[int, int] | None:
    """(width, height) from the start-of-frame segment of the JPEG open in binary file ``f``; None if broken."""
    f.seek(2)
    while True:
        b = f.read(1)
        while b == b"\xff":
            b = f.read(1)
        if not b:
            return None
        marker = b[0]
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
            continue
        if marker == 0xD9:
            return None
        raw = f.read(2)
        if len(raw) < 2:
            return None
        (seglen,) = struct.unpack(">H", raw)
        if marker in _SOF:
            raw = f.read(5)
            if len(raw) < 5:
                return None
            h, w = struct.unpack(">xHH", raw)
            return (w, h) if w and h else None
        f.seek(seglen - 2, 1)
        b = f.read(1)
        if not b:
            return None
        f.seek(-1, 1)
        if b != b"\xff":
            return None


def compressed_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) from a PNG or JPEG header in ``data``; None for other formats or a broken header."""
    if data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) >= 24 and data[12:16] == b"IHDR":
        w, h = struct.unpack(">II", data[16:24])
        return int(w), int(h)
    if data[:2] == b"\xff\xd8":
        import io

        return jpeg_size(io.BytesIO(data))
    return None


def _imdecode(data: bytes, what: str) -> np.ndarray:
    if len(data) == 0:
        raise DmVoError(f"{what}: empty compressed image; the message is corrupt")
    size = compressed_size(data)
    if size is not None:
        check_image_pixels(*size, what)  # from the header, before decoding
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None or img.size == 0:
        raise DmVoError(f"{what}: cannot decode the compressed image ({len(data)} bytes); the message is corrupt")
    return img


def decode_compressed_image(data: bytes, fmt: str = "", what: str = "image") -> np.ndarray:
    """JPEG / PNG / WebP bytes -> uint8 gray or BGR (alpha dropped, 16-bit scaled to 8)."""
    if "compresseddepth" in (fmt or "").lower():
        raise DmVoError(f"{what}: a compressedDepth image is not a colour image; pick the colour topic with --topic")
    img = _imdecode(bytes(data), what)
    if img.ndim == 3 and img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2BGR)
    return to_image_u8(img, "gray" if img.ndim == 2 else "bgr", what)


def _depth_from_array(arr: np.ndarray, what: str, mm_scale: float = 0.001) -> np.ndarray:
    if arr.ndim != 2:
        raise DmVoError(f"{what}: depth must have one channel, got {arr.shape[2]}; pick a 16UC1 or 32FC1 depth topic")
    if arr.dtype == np.uint16:
        d = arr.astype(np.float32) * np.float32(mm_scale)
    elif np.issubdtype(arr.dtype, np.floating):
        d = arr.astype(np.float32)
    else:
        raise DmVoError(f"{what}: depth must be 16UC1 (mm) or 32FC1 (m), got {arr.dtype}; check the depth topic")
    d[~np.isfinite(d) | (d < 0)] = 0.0
    return d


def decode_raw_depth(data: bytes, width: int, height: int, encoding: str, step: int = 0, bigendian: bool = False,
                     what: str = "depth") -> np.ndarray:
    """16UC1 / mono16 (millimetres) or 32FC1 (metres) raw buffer -> float32 metres, 0 where invalid."""
    enc = (encoding or "").strip().lower()
    if enc not in ("16uc1", "mono16", "32fc1"):
        raise DmVoError(f"{what}: depth encoding {encoding!r} is not supported; use 16UC1 (mm) or 32FC1 (m)")
    arr, _ = raw_to_array(data, width, height, enc, step, bigendian, what)
    return _depth_from_array(arr, what)


def decode_compressed_depth(data: bytes, fmt: str = "", what: str = "depth") -> np.ndarray:
    """16-bit PNG (mm) or ROS ``compressedDepth`` (12-byte header, then PNG) -> float32 metres."""
    data = bytes(data)
    f = (fmt or "").lower()
    if "compresseddepth" in f:
        if len(data) < 12:
            raise DmVoError(f"{what}: compressedDepth message shorter than its 12-byte header; the message is corrupt")
        _, quant_a, quant_b = struct.unpack("<iff", data[:12])
        img = _imdecode(data[12:], what)
        if f.startswith("32fc1"):
            inv = img.astype(np.float32)
            with np.errstate(divide="ignore", invalid="ignore"):
                d = np.where(inv > 0, quant_a / (inv - quant_b), 0.0).astype(np.float32)
            d[~np.isfinite(d) | (d < 0)] = 0.0
            return d
        return _depth_from_array(img, what)
    return _depth_from_array(_imdecode(data, what), what)
