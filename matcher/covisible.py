"""Co-visible re-matching (ours, inference only; issue #20): match two images whole, then crop each to the box that
holds its confident matches and match the two crops again, each resampled to the image's full network size.

At a wide baseline the part of the scene both images see often fills only some of one image (a zoom, a sideways
step), so the first pass spends most tokens on content without a partner. Cropping both images to their co-visible
boxes gives that part more tokens and brings the two scales closer (the idea of overlap estimation before matching,
as in OETR / MESA, here read off the first pass's own matches). The second pass's matches replace the first's.

numpy + OpenCV (points mapped back with ``matcher.geometry.rescale_points``); ``matcher.api.MatcherModel.match``
and the pair evaluation run the passes. Coordinates: points in pixel-centre convention (pixel i is centred at i);
boxes in the continuous image plane where pixel i spans [i, i+1], so a crop of box (x, y, w, h) resampled to
(W, H) maps a point p to (p + 0.5 - x) * W / w - 0.5.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import cv2
import numpy as np

from matcher.geometry import rescale_points

MIN_MATCHES = 30  # fewer first-pass matches say too little about the overlap: keep the first pass
MIN_SIDE_FRACTION = 0.25  # a box is never narrower than this share of the image width


@dataclass(frozen=True)
class Box:
    """Axis-aligned crop in the continuous image plane: left x, top y, width w, height h (pixels)."""

    x: float
    y: float
    w: float
    h: float


def covisible_box(points: np.ndarray, width: int, height: int, aspect: float, quantile: float,
                  margin: float) -> Box:
    """Box holding ``points`` [K,2] between their ``quantile`` and 100 - ``quantile`` percentiles, widened by
    ``margin`` (a fraction of its size) and grown to ``aspect`` (W / H of the network input), then cut to the image
    side by side: a box as wide as the image but shorter is stretched vertically in the crop rather than losing
    matched content."""
    lo = np.percentile(points, quantile, axis=0)
    hi = np.percentile(points, 100.0 - quantile, axis=0)
    cx, cy = (lo + hi) / 2.0  # placed from pixel-centre coordinates: half a pixel only moves the crop, as measured
    bw, bh = (hi - lo) * (1.0 + margin)
    if bw < bh * aspect:
        bw = bh * aspect
    else:
        bh = bw / aspect
    bw, bh = min(bw, width), min(bh, height)
    if bw < MIN_SIDE_FRACTION * width:
        bw, bh = MIN_SIDE_FRACTION * width, MIN_SIDE_FRACTION * width / aspect
    cx = min(max(cx, bw / 2.0), width - bw / 2.0)
    cy = min(max(cy, bh / 2.0), height - bh / 2.0)
    return Box(cx - bw / 2.0, cy - bh / 2.0, bw, bh)


def covisible_boxes(kpts0: np.ndarray, kpts1: np.ndarray, score: np.ndarray, shape0: tuple[int, int],
                    shape1: tuple[int, int], net0: tuple[int, int], net1: tuple[int, int], quantile: float,
                    margin: float, min_gain: float) -> tuple[Box, Box] | None:
    """The two crops for the second pass, or None when it would add too little.

    kpts0/kpts1 [K,2] and score [K] are the first pass's matches in original pixels; shape = (W, H) of each image;
    net = its network input (W, H), whose aspect the box takes. The boxes come from the matches scoring at least the
    median; None with fewer than ``MIN_MATCHES`` matches or when neither box is ``min_gain`` times smaller (in area)
    than its image."""
    if len(score) < MIN_MATCHES:
        return None
    good = score >= np.median(score)
    boxes = []
    for pts, (w, h), (nw, nh) in ((kpts0[good], shape0, net0), (kpts1[good], shape1, net1)):
        boxes.append(covisible_box(pts, w, h, nw / nh, quantile, margin))
    gain = max(shape0[0] * shape0[1] / (boxes[0].w * boxes[0].h), shape1[0] * shape1[1] / (boxes[1].w * boxes[1].h))
    return (boxes[0], boxes[1]) if gain >= min_gain else None


def crop_resampled(gray: np.ndarray, box: Box, size: tuple[int, int]) -> np.ndarray:
    """``box`` of a 2-D uint8 image resampled to ``size`` (W, H): area-averaged where it shrinks, bilinear where
    it enlarges; outside the image is black."""
    W, H = size
    sx, sy = W / box.w, H / box.h
    src, x, y = gray, box.x, box.y
    if sx < 1.0 or sy < 1.0:  # shrink the whole image first (INTER_AREA), then place the box at scale 1 or above
        rw, rh = max(1, round(gray.shape[1] * min(sx, 1.0))), max(1, round(gray.shape[0] * min(sy, 1.0)))
        fx, fy = rw / gray.shape[1], rh / gray.shape[0]
        src = cv2.resize(gray, (rw, rh), interpolation=cv2.INTER_AREA)
        x, y, sx, sy = x * fx, y * fy, sx / fx, sy / fy
    M = np.array([[sx, 0.0, (0.5 - x) * sx - 0.5], [0.0, sy, (0.5 - y) * sy - 0.5]])
    return cv2.warpAffine(src, M, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def from_crop(points: np.ndarray, box: Box, size: tuple[int, int]) -> np.ndarray:
    """Points [K,2] in a ``crop_resampled(.., box, size)`` image back to the original image's pixels."""
    p = rescale_points(np.asarray(points, np.float64), (box.w / size[0], box.h / size[1]))
    return (p + np.array([box.x, box.y])).astype(np.float32)


def rematch_covisible(match_crops: Callable[[np.ndarray, np.ndarray], dict], gray0: np.ndarray, gray1: np.ndarray,
                      first: dict, net0: tuple[int, int], net1: tuple[int, int], config) -> dict:
    """The second pass: ``first`` holds the whole images' ``kpts0``/``kpts1`` [K,2] (original pixels) and
    ``confidence`` [K]; ``match_crops(crop0, crop1)`` matches two uint8 crops of exactly ``net0`` / ``net1``
    (W, H) and returns the same keys in crop pixels (other arrays pass through). Returns the second pass mapped
    back to the original pixels, or ``first`` when ``covisible_boxes`` finds nothing to gain. ``config``: a
    ``MatcherConfig`` (its ``covisible_*`` fields)."""
    boxes = covisible_boxes(first["kpts0"], first["kpts1"], first["confidence"], (gray0.shape[1], gray0.shape[0]),
                            (gray1.shape[1], gray1.shape[0]), net0, net1, config.covisible_quantile,
                            config.covisible_margin, config.covisible_min_gain)
    if boxes is None:
        return first
    out = dict(match_crops(crop_resampled(gray0, boxes[0], net0), crop_resampled(gray1, boxes[1], net1)))
    out["kpts0"] = from_crop(out["kpts0"], boxes[0], net0)
    out["kpts1"] = from_crop(out["kpts1"], boxes[1], net1)
    return out
