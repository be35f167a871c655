"""Photometric sub-pixel refinement of matches at the images' full resolution (OpenCV's Lucas-Kanade).

DeepMatcher places its matches from 1/8- and 1/2-resolution features of a network input of at most 640 pixels; in
the VO's anchored mode the pose from them is less precise than SIFT's at small baselines (pose AUC@5 17.0 against
20.5 on TUM fr2 desk frames 1 and 3 apart; 20.5-21.5 with this refinement; docs/matcher.md "Photometric
refinement"). Each match's image-1 point is moved to where the patch around its image-0 point fits best
(``cv2.calcOpticalFlowPyrLK`` started at the match), and kept only where the flow back returns to the image-0 point:
image 0's keypoints do not move, so a keyframe's keypoints stay one set across its pairs and the VO's multi-view
tracks are unchanged. A match whose refinement fails or moves too far keeps its network position. Measured no better
in the VO, so the VO leaves it off (docs/vo.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import cv2
import numpy as np

from dm_vo.config_merge import NON_NEGATIVE, POSITIVE, at_least, check_config
from dm_vo.matchers.base import Matches


@dataclass
class SubpixelConfig:
    """Settings of ``refine_matches`` (the matcher option ``subpixel`` of DeepMatcher in dm-vo)."""

    enabled: bool = True
    window_px: int = 15  # square patch side at full resolution (odd)
    levels: int = 0  # pyramid levels above full resolution (0: the match is already within a pixel or two)
    max_shift_px: float = 3.0  # a refinement moving the point further than this is refused
    back_px: float = 0.5  # the flow from the refined point back to image 0 must land this close to its point
    max_iters: int = 30
    epsilon: float = 1e-3  # pixels: the iterations stop once a step is smaller

    RANGES: ClassVar[dict] = {  # checked by dm_vo.config_merge (merge_config, check_config)
        "window_px": at_least(3), "levels": NON_NEGATIVE, "max_shift_px": POSITIVE, "back_px": POSITIVE,
        "max_iters": at_least(1), "epsilon": POSITIVE,
    }

    def __post_init__(self) -> None:
        check_config(self, "subpixel")  # built directly as well as merged from a matcher option

    def validate(self) -> str | None:
        return None if self.window_px % 2 else f"window_px={self.window_px}: use an odd size"


def refine_matches(gray0: np.ndarray, gray1: np.ndarray, matches: Matches,
                   config: SubpixelConfig | None = None) -> tuple[Matches, np.ndarray]:
    """``matches`` with image-1 points refined photometrically; also the bool mask [K] of the points that moved.

    gray0, gray1: uint8 [H0,W0] and [H1,W1] full-resolution grayscale images the matches' coordinates refer to.
    """
    cfg = config or SubpixelConfig()
    n = len(matches)
    if not cfg.enabled or n == 0:
        return matches, np.zeros(n, bool)
    gray0, gray1 = _same_size(gray0, gray1)
    p0 = np.ascontiguousarray(matches.kpts0, np.float32).reshape(-1, 1, 2)
    p1 = np.ascontiguousarray(matches.kpts1, np.float32).reshape(-1, 1, 2)
    win = (cfg.window_px, cfg.window_px)
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, cfg.max_iters, cfg.epsilon)
    flags = cv2.OPTFLOW_USE_INITIAL_FLOW
    q1, ok1, _ = cv2.calcOpticalFlowPyrLK(gray0, gray1, p0, p1.copy(), winSize=win, maxLevel=cfg.levels,
                                          criteria=crit, flags=flags)
    q0, ok0, _ = cv2.calcOpticalFlowPyrLK(gray1, gray0, q1, p0.copy(), winSize=win, maxLevel=cfg.levels,
                                          criteria=crit, flags=flags)
    q1, q0 = q1.reshape(-1, 2), q0.reshape(-1, 2)
    k0, k1 = matches.kpts0.reshape(-1, 2), matches.kpts1.reshape(-1, 2)
    with np.errstate(invalid="ignore"):
        moved = ((ok1.ravel() == 1) & (ok0.ravel() == 1) & np.all(np.isfinite(q1), axis=1)
                 & (np.linalg.norm(q0 - k0, axis=1) < cfg.back_px)
                 & (np.linalg.norm(q1 - k1, axis=1) < cfg.max_shift_px))
    kpts1 = np.array(k1, np.float32, copy=True)
    kpts1[moved] = q1[moved]
    return Matches(matches.kpts0, kpts1, matches.confidence), moved


def _same_size(gray0: np.ndarray, gray1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """OpenCV's Lucas-Kanade needs one image size: pad the right and bottom with black (pixel coordinates keep)."""
    H = max(gray0.shape[0], gray1.shape[0])
    W = max(gray0.shape[1], gray1.shape[1])

    def pad(g: np.ndarray) -> np.ndarray:
        if g.shape == (H, W):
            return g
        return cv2.copyMakeBorder(g, 0, H - g.shape[0], 0, W - g.shape[1], cv2.BORDER_CONSTANT, value=0)

    return pad(gray0), pad(gray1)
