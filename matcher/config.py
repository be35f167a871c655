"""MatcherConfig: everything a DeepMatcher preset varies, and preset loading from ``matcher/presets/*.yaml``
(package data, so an installed wheel finds them)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from matcher.config_merge import merge_config, shown_key
from matcher.errors import MatcherError

PRESET_DIR = Path(__file__).resolve().parent / "presets"


@dataclass
class MatcherConfig:
    """Hyper-parameters of one DeepMatcher variant (defaults = the paper's DeepMatcher, L=6).

    Backbone: ResNet-18-style stem + 3 stages of 2 BasicBlocks, FPN to 1/8 (``coarse_dim``) and 1/2 (``fine_dim``).
    """

    name: str = "deepmatcher"
    # local feature extractor
    stem_dim: int = 96
    backbone_widths: tuple[int, int, int] = (96, 128, 192)  # stage outputs at 1/2, 1/4, 1/8
    coarse_dim: int = 192  # C (FPN P3 / FTM / coarse SlimFormer width); must be divisible by 16 (FTM /4, RoPE /4)
    fine_dim: int = 96  # fine FPN output width (FMM SlimFormer width)
    # SlimFormer
    num_units: int = 6  # L: interleaved self/cross units at the coarse level
    fine_units: int = 2  # L2: units in the Fine Matches Module
    ffn_ratio: int = 4  # gamma: FFN hidden width = gamma * C, input [U||M] of width 2C
    layer_scale_init: float | None = None  # xi init; None = CaiT rule (0.1 if <=18 layers else 1e-5)
    v_source: str = "query"  # spec A6: "query" (V = U W_V) or "source" (V = R W_V, literal eq. 2, needs Nu == Nr)
    rope_base: float = 10000.0
    ftm_kernels: tuple[int, ...] = (1, 3, 5, 7)
    # Coarse / fine matching
    temperature: float = 0.1  # tau in S = <A,B> / (C tau)
    match_threshold: float = 0.2  # lambda on the dual-softmax G
    fine_window: int = 5  # w: window size on the 1/2 fine map (fixed at 5 by the crop geometry)
    fine_head_dim: int = 192  # width of the FMM conv head (2 * fine_dim in the paper)
    confidence_threshold: float = 0.5  # tau_c: drop fine matches with c < tau_c
    offset_scale: float = 4.0  # kpt1 = token centre + offset_scale * delta (network-input px)
    fine_passes: int = 1  # FMM passes; >1 re-centres the image-1 window on the estimate (ours, not the paper's)
    symmetric_fine: bool = False  # also refine image 1 -> 0 and average the two correspondences (ours)
    # with symmetric_fine: kpt0 stays on its token centre and kpt1 is the symmetric estimate of that centre's match
    # (the averaged correspondence moved back onto the centre), so an image 0 keeps one keypoint grid in every pair
    symmetric_anchor: bool = False
    # co-visible re-matching (ours, matcher/covisible.py; image-pair matching, ``MatcherModel.match``): after the
    # first pass, match again on the crops holding the confident matches, resampled to the full network size
    covisible_rematch: bool = False
    covisible_quantile: float = 5.0  # percent of the confident matches each side of a box may leave out
    covisible_margin: float = 0.2  # a box widened by this fraction of its size
    covisible_min_gain: float = 1.2  # re-match only when a box is this many times smaller than its image (area)
    # Inference
    resolution: tuple[int, int] = (640, 480)  # working (W, H), multiples of 8
    # >0: the input keeps the image's aspect ratio, long side scaled down to this (never up), sides rounded to
    # multiples of 8; 0: fit the ``resolution`` box. Shipped weights set it to the size they were validated at.
    input_long_side: int = 0
    # the input of either rule resized by this factor (finer token grid, denser matches, ~factor² the cost)
    input_scale: float = 1.0

    def __post_init__(self) -> None:
        self.backbone_widths = tuple(int(v) for v in self.backbone_widths)  # type: ignore[assignment]
        self.ftm_kernels = tuple(int(v) for v in self.ftm_kernels)
        self.resolution = tuple(int(v) for v in self.resolution)  # type: ignore[assignment]
        self.validate()

    def validate(self) -> None:
        """Raise MatcherError on a config the network cannot be built from."""
        where = f"matcher config '{shown_key(self.name)}'"
        if len(self.backbone_widths) != 3:
            raise MatcherError(f"{where}: backbone_widths needs 3 values; got {list(self.backbone_widths)}")
        if not self.ftm_kernels:
            raise MatcherError(f"{where}: ftm_kernels needs at least one kernel size; got []")
        if self.coarse_dim % len(self.ftm_kernels) or self.coarse_dim % 4:
            raise MatcherError(f"{where}: coarse_dim {self.coarse_dim} must divide by 4 and by the FTM branch count")
        if self.fine_dim % 4:
            raise MatcherError(f"{where}: fine_dim {self.fine_dim} must be divisible by 4 (2-D RoPE)")
        if self.v_source not in ("query", "source"):
            raise MatcherError(f"{where}: v_source must be 'query' or 'source'; got '{self.v_source}'")
        if self.fine_window != 5:
            raise MatcherError(f"{where}: fine_window must be 5 (the 1/8 -> 1/2 crop geometry fixes it)")
        if len(self.resolution) != 2 or any(v <= 0 or v % 8 for v in self.resolution):
            raise MatcherError(f"{where}: resolution must be (W, H), positive multiples of 8; got {self.resolution}")
        if int(self.input_long_side) != self.input_long_side or self.input_long_side < 0 or self.input_long_side % 8:
            raise MatcherError(f"{where}: input_long_side must be 0 or a positive multiple of 8; got {self.input_long_side}")
        if not 0.25 <= float(self.input_scale) <= 4.0:
            raise MatcherError(f"{where}: input_scale must be in [0.25, 4]; got {self.input_scale}")
        if int(self.fine_passes) != self.fine_passes or self.fine_passes < 1:
            raise MatcherError(f"{where}: fine_passes must be an integer >= 1; got {self.fine_passes}")
        if not 0 <= self.covisible_quantile < 50 or self.covisible_margin < 0 or not self.covisible_min_gain >= 1:
            raise MatcherError(f"{where}: covisible_quantile must be in [0, 50), covisible_margin >= 0 and "
                               f"covisible_min_gain >= 1; got {self.covisible_quantile}, {self.covisible_margin}, "
                               f"{self.covisible_min_gain}")
        if self.num_units < 0 or self.fine_units < 0:
            raise MatcherError(f"{where}: num_units and fine_units must be >= 0")

    def xi_init(self, num_layers: int) -> float:
        """Layer-scale init for a stack of ``num_layers`` SlimFormer layers (CaiT's depth rule)."""
        if self.layer_scale_init is not None:
            return float(self.layer_scale_init)
        return 0.1 if num_layers <= 18 else 1e-5

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}

    @classmethod
    def from_dict(cls, d: dict[str, Any], where: str = "matcher config") -> "MatcherConfig":
        """The defaults merged with ``d`` (``matcher.config_merge``): unknown keys, wrong types and configs the
        network cannot be built from are one-line MatcherErrors."""
        try:
            return merge_config(cls(), d, where)
        except (TypeError, ValueError, ArithmeticError) as e:
            raise MatcherError(f"{where}: {e}") from None


def available_presets() -> list[str]:
    return sorted(p.stem for p in PRESET_DIR.glob("*.yaml"))


def load_preset(name_or_path: str | Path = "deepmatcher", overrides: dict | None = None) -> MatcherConfig:
    """Load ``matcher/presets/<name>.yaml`` (or a YAML path) merged over the defaults, then ``overrides``."""
    s = str(name_or_path)
    path = Path(s)
    if not (s.endswith((".yaml", ".yml")) or path.is_file()):
        path = PRESET_DIR / f"{s}.yaml"
        if not path.is_file():
            raise MatcherError(f"unknown matcher preset '{s}'; choose one of {', '.join(available_presets())} or a YAML path")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except (OSError, yaml.YAMLError, UnicodeDecodeError) as e:
        raise MatcherError(f"{path}: cannot read preset ({type(e).__name__}); check the file") from None
    if not isinstance(data, dict):
        raise MatcherError(f"{path}: a preset must be a YAML mapping of MatcherConfig keys")
    data.setdefault("name", path.stem)
    data.update(overrides or {})
    return MatcherConfig.from_dict(data, where=str(path))
