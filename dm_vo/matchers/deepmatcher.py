"""DeepMatcher behind the dm-vo ``Matcher`` interface (a thin adapter over ``matcher.load_model``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from dm_vo.errors import DmVoError
from dm_vo.matchers.base import Matcher, Matches


class DeepMatcherMatcher(Matcher):
    """Options: preset (name or YAML; None = best shipped), weights ("default", a checkpoint path, or None for
    random), device ("cpu", "cuda"), precision ("auto", "fp32", "bf16", "fp16"), compile (torch.compile),
    resolution ([W, H] network input box, multiples of 8; None = the preset's), fine_passes and symmetric_fine
    (the sub-pixel refinement, docs/matcher.md "Refinement passes"; None = the weights' setting). The CPU preset
    works at 320x240 for speed; at 640x480 the shipped weights are far more accurate on real 640x480 frames
    (docs/model_card.md) at about four times the cost."""

    name = "deepmatcher"

    def __init__(
        self,
        preset: str | None = None,
        weights: str | Path | None = "default",
        device: str = "cpu",
        precision: str = "auto",
        compile: bool = False,
        resolution: tuple[int, int] | list[int] | None = None,
        fine_passes: int | None = None,
        symmetric_fine: bool | None = None,
    ) -> None:
        from matcher import MatcherError, load_model

        if isinstance(weights, str) and weights.lower() == "none":
            weights = None
        overrides = {k: v for k, v in (("resolution", None if resolution is None else list(resolution)),
                                        ("fine_passes", fine_passes), ("symmetric_fine", symmetric_fine))
                     if v is not None} or None
        try:
            self.model = load_model(preset, weights=weights, device=device, precision=precision, compile=compile,
                                    overrides=overrides)
        except MatcherError as e:
            raise DmVoError(str(e)) from None
        self.preset = self.model.preset
        self.trained = self.model.trained

    def extract(self, image: np.ndarray) -> Any:
        from matcher import MatcherError

        try:
            return self.model.extract(image)
        except MatcherError as e:
            raise DmVoError(str(e)) from None

    def match_features(self, feats0: Any, feats1: Any) -> Matches:
        out = self.model.match_features(feats0, feats1)
        return Matches(out["kpts0"], out["kpts1"], out["confidence"])

    def __repr__(self) -> str:
        return f"DeepMatcherMatcher({self.model!r})"
