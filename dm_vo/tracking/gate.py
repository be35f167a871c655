"""The input gate of every frame: blank or blurred images are skipped; NaN / inf / out-of-range depth becomes 0,
and a frame with less than ``min_depth_fraction`` valid depth loses its depth (``dm_vo.frame_checks.check_depth``),
with one warning per kind of problem."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np

from dm_vo.frame_checks import check_depth
from dm_vo.tracking.config import FrontendConfig
from dm_vo.types import Frame


class FrameGate:
    """``image_problem(image)``: why a frame is skipped ("" if it is not); ``usable_depth(frame)``: the frame
    with its depth cleaned or removed. ``warnings``: one line per kind of unusable depth, first frame named."""

    def __init__(self, cfg: FrontendConfig, stats: dict[str, int], warnings: list[str]):
        self.cfg = cfg
        self.stats = stats
        self.warnings = warnings
        self.first_depth_problem = ""
        self._depth_problems: set[str] = set()  # kinds of unusable depth already warned about
        self._blur_hist: list[float] = []  # Laplacian variance of the last accepted frames

    def usable_depth(self, frame: Frame) -> Frame:
        """The frame with NaN / inf / out-of-range depth set to 0, or without depth (``meta["depth_problem"]``
        says why) when too little of it is valid: such a frame is tracked without depth."""
        if frame.depth is None or not self.cfg.use_depth:
            return frame
        c = self.cfg
        chk = check_depth(frame.depth, c.depth_min, c.depth_max, c.min_depth_fraction)
        if chk.depth is frame.depth:
            return frame
        if chk.depth is not None:
            return replace(frame, depth=chk.depth)
        self.stats["invalid_depth_frames"] += 1
        if chk.kind not in self._depth_problems:
            self._depth_problems.add(chk.kind)
            self.first_depth_problem = self.first_depth_problem or f"frame {frame.index}: {chk.problem}"
            self.warnings.append(f"frame {frame.index} ({frame.name or 'no name'}): {chk.problem}; frames with "
                                 "unusable depth are tracked without depth where possible")
        return replace(frame, depth=None, meta={**frame.meta, "depth_problem": chk.problem})

    def image_problem(self, image: np.ndarray) -> str:
        gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        small = cv2.resize(gray, (160, max(1, round(160 * gray.shape[0] / gray.shape[1]))), interpolation=cv2.INTER_AREA)
        if float(small.std()) < self.cfg.blank_std:
            return "blank frame"
        sharp = sharpness(gray)
        hist = self._blur_hist
        if len(hist) >= 5 and sharp < self.cfg.blur_ratio * float(np.median(hist)):
            return "blurred frame"
        hist.append(sharp)
        if len(hist) > 30:
            hist.pop(0)
        return ""


def sharpness(image: np.ndarray) -> float:
    """Variance of the Laplacian of the grey image (falls with blur): the blur gate's measure, and the local BA's
    for widening a blurred keyframe's sigma (``dm_vo.tracking.local_ba_hook.BlurSigma``)."""
    g = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    return float(cv2.Laplacian(g, cv2.CV_32F).var())
