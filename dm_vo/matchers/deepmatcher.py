"""DeepMatcher behind the dm-vo ``Matcher`` interface (a thin adapter over ``matcher.load_model``)."""

from __future__ import annotations

import ctypes
import ctypes.util
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dm_vo.config_merge import merge_config
from dm_vo.errors import DmVoError
from dm_vo.matchers.base import Matcher, Matches
from dm_vo.matchers.sift import to_gray
from dm_vo.matchers.subpixel import SubpixelConfig, refine_matches


_LIBC: ctypes.CDLL | None | bool = False  # False: not looked up yet; None: not glibc


def release_freed_memory() -> bool:
    """``malloc_trim(0)``: give the free pages of glibc's heaps back to the system (False where not glibc).

    glibc serves blocks below its mmap threshold, which it raises to 32 MiB after the first large frees, from the
    heap, where DeepMatcher's per-pair tensors leave holes that are kept resident. Trimming after each matching
    keeps the RSS at what is live (60 ms per call measured on a loaded 2-core CPU at 320x240; fixing the threshold
    instead cost 0.4-0.5 s more system time per 320x240 pair in page faults)."""
    global _LIBC
    if _LIBC is False:
        try:
            lib = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
            _LIBC = lib if hasattr(lib, "malloc_trim") else None
        except OSError:
            _LIBC = None
    if _LIBC is None:
        return False
    _LIBC.malloc_trim(0)
    return True


@dataclass
class DeepMatcherFeatures:
    """The network's features of one image and, for the photometric refinement or the co-visible re-match, its
    full-resolution grayscale."""

    net: Any  # matcher.api.Features
    gray: np.ndarray | None  # uint8 [H,W]; None when neither is on


def subpixel_config(option: bool | dict | SubpixelConfig | None) -> SubpixelConfig:
    """The ``subpixel`` matcher option as a config: true / false (None: false), or a dict of ``SubpixelConfig``
    fields (enabled unless it says otherwise)."""
    if isinstance(option, SubpixelConfig):
        return option
    if option is None or isinstance(option, bool):
        return SubpixelConfig(enabled=bool(option))
    if isinstance(option, dict):
        return merge_config(SubpixelConfig(), option, "deepmatcher option subpixel")
    raise DmVoError(f"deepmatcher option subpixel={option!r}: use true, false or a mapping of its settings")


class DeepMatcherMatcher(Matcher):
    """Options: preset (name or YAML; None = best shipped), weights ("default", a checkpoint path, or None for
    random), device ("cpu", "cuda"), precision ("auto", "fp32", "bf16", "fp16"), compile (torch.compile),
    resolution ([W, H] network input box, multiples of 8; None = the input size follows the frames: aspect kept,
    long side at the size the shipped weights were validated at, 640, never upsampled; see ``load_model``),
    input_scale (that network input resized by this factor: a finer token grid, denser keyframe grids and tracks,
    about the factor squared in matcher time; None = the weights' setting, 1),
    fine_passes, symmetric_fine and symmetric_anchor (the sub-pixel refinement, docs/matcher.md "Refinement passes";
    None = the weights' setting; symmetric_anchor is on by default here: a keyframe's keypoints stay one token grid
    in every pair, so the VO's multi-view tracks and monocular local BA work, docs/vo.md "DeepMatcher tracks"),
    release_memory (after each matching, return the freed heap pages to the system, glibc only: without it the
    multi-megabyte transient tensors fragment the heap and RSS grows with every frame; see docs/vo.md "Memory with
    DeepMatcher"), subpixel (true / false / settings of ``dm_vo.matchers.subpixel.SubpixelConfig``: image 1's
    points refined photometrically at full resolution, image 0's kept; docs/matcher.md "Photometric refinement"),
    covisible (the crops holding a pair's confident matches matched again, ``matcher/covisible.py``; None = the
    weights' setting, off for the shipped ones; docs/matcher.md "Co-visible re-matching").
    ``input_sizes`` records the network input used for each image size seen."""

    name = "deepmatcher"

    def __init__(
        self,
        preset: str | None = None,
        weights: str | Path | None = "default",
        device: str = "cpu",
        precision: str = "auto",
        compile: bool = False,
        resolution: tuple[int, int] | list[int] | None = None,
        input_scale: float | None = None,
        fine_passes: int | None = None,
        symmetric_fine: bool | None = None,
        symmetric_anchor: bool | None = True,
        release_memory: bool = True,
        subpixel: bool | dict | SubpixelConfig | None = False,
        covisible: bool | None = None,
    ) -> None:
        from matcher import MatcherError, load_model

        if isinstance(weights, str) and weights.lower() == "none":
            weights = None
        options = (("resolution", None if resolution is None else list(resolution)), ("input_scale", input_scale),
                   ("fine_passes", fine_passes), ("symmetric_fine", symmetric_fine),
                   ("symmetric_anchor", symmetric_anchor), ("covisible_rematch", covisible))
        overrides = {k: v for k, v in options if v is not None} or None
        try:
            self.model = load_model(preset, weights=weights, device=device, precision=precision, compile=compile,
                                    overrides=overrides)
        except MatcherError as e:
            raise DmVoError(str(e)) from None
        self.preset = self.model.preset
        self.trained = self.model.trained
        self.input_sizes: dict[tuple[int, int], tuple[int, int]] = {}  # image (W, H) -> network input (w, h)
        self.release_memory = bool(release_memory)
        self.subpixel = subpixel_config(subpixel)
        self._refined = [0, 0]  # matches the refinement moved, matches it was given

    @property
    def persistent_keypoints(self) -> bool:
        """Without the symmetric refinement (``symmetric_fine: false``), or with it anchored (``symmetric_anchor``),
        image 0's keypoints are its coarse token centres, the same grid in every pair with that image 0; the plain
        symmetric refinement moves them per pair."""
        c = self.model.config
        return not c.symmetric_fine or c.symmetric_anchor

    def extract(self, image: np.ndarray) -> Any:
        from matcher import MatcherError

        try:
            feats = self.model.extract(image)
        except MatcherError as e:
            raise DmVoError(str(e)) from None
        self.input_sizes.setdefault(feats.image_size, (feats.hw_i[1], feats.hw_i[0]))
        keep_gray = self.subpixel.enabled or self.model.config.covisible_rematch
        return DeepMatcherFeatures(feats, to_gray(image) if keep_gray else None)

    def input_size(self, width: int, height: int) -> tuple[int, int]:
        """Network input (w, h) for a ``width`` x ``height`` image."""
        return self.model.input_size(width, height)

    def run_info(self) -> dict:
        """What a run report should say about this matcher: preset, weights, precision and input sizes used."""
        return {"preset": self.preset, "trained": self.trained,
                "weights": None if self.model.weights_path is None else Path(self.model.weights_path).name,
                "device": str(self.model.device), "precision": str(self.model.dtype).removeprefix("torch."),
                "input_long_side": self.model.config.input_long_side or None,
                "resolution_box": None if self.model.config.input_long_side else list(self.model.config.resolution),
                "input_scale": self.model.config.input_scale,
                "input_sizes": [{"image": list(k), "network_input": list(v)} for k, v in self.input_sizes.items()],
                "subpixel": {"enabled": self.subpixel.enabled, "window_px": self.subpixel.window_px,
                             "refined_fraction": self._refined[0] / self._refined[1] if self._refined[1] else None}}

    def match_features(self, feats0: DeepMatcherFeatures, feats1: DeepMatcherFeatures) -> Matches:
        out = self.model.match_features(feats0.net, feats1.net)
        if self.model.config.covisible_rematch and feats0.gray is not None and feats1.gray is not None:
            out = self.model.covisible_second_pass(feats0.gray, feats1.gray, feats0.net, feats1.net, out)
        if self.release_memory:
            release_freed_memory()
        m = Matches(out["kpts0"], out["kpts1"], out["confidence"])
        if self.subpixel.enabled and feats0.gray is not None and feats1.gray is not None and len(m):
            m, moved = refine_matches(feats0.gray, feats1.gray, m, self.subpixel)
            self._refined[0] += int(moved.sum())
            self._refined[1] += len(moved)
        return m

    def __repr__(self) -> str:
        return f"DeepMatcherMatcher({self.model!r})"
