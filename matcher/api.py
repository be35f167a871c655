"""Inference API: ``load_model()`` and ``MatcherModel`` (numpy images in, numpy matches out).

Pre-processing: the image is converted to grayscale and resized keeping its aspect ratio. With
``config.input_long_side`` set (the shipped weights set it to the size they were validated at, 640) the long
side is scaled down to it, never up; otherwise the image is fitted into the ``resolution`` box (W, H) -- swapped to
(H, W) for portrait images. Both sides are rounded to multiples of 8, the coarse stride (the backbone's deepest
stage is 1/8 and its FPN upsamples by exactly 2, so nothing needs more).
Keypoints are mapped back to the original pixels with p_orig = (p + 0.5) * s - 0.5, s = original / resized per axis.
"""

from __future__ import annotations

import contextlib
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from matcher.checkpoint import load_checkpoint, model_from_checkpoint
from matcher.config import MatcherConfig, load_preset
from matcher.covisible import rematch_covisible
from matcher.errors import MatcherError
from matcher.geometry import rescale_points
from matcher.model import DeepMatcher
from matcher.weights import default_preset, shipped_inference, shipped_weights

PRECISIONS = ("auto", "fp32", "bf16", "fp16")
_BF16_FASTER: bool | None = None


@dataclass
class Features:
    """Per-image features (cacheable, e.g. per keyframe): backbone + FTM tokens, fine map, and the geometry."""

    feat_c: torch.Tensor  # [1,N,C] coarse tokens before the SlimFormer stack
    feat_f: torch.Tensor  # [1,Cf,h/2,w/2] fine FPN features
    hw_c: tuple[int, int]  # coarse grid (Hc, Wc)
    hw_i: tuple[int, int]  # network input (h, w)
    image_size: tuple[int, int]  # original (W, H)
    scale: tuple[float, float]  # (sx, sy) = original / network input


def bf16_faster_on_cpu() -> bool:
    """Measure once per process whether bf16 matmul beats fp32 on this CPU (>1.3x); many CPUs emulate bf16."""
    global _BF16_FASTER
    if _BF16_FASTER is None:
        times = {}
        for dt in (torch.float32, torch.bfloat16):
            a = torch.randn(256, 256, dtype=dt)
            (a @ a).sum()
            best = float("inf")
            for _ in range(3):
                t0 = time.perf_counter()
                for _ in range(4):
                    a @ a
                best = min(best, time.perf_counter() - t0)
            times[dt] = best
        _BF16_FASTER = times[torch.float32] / times[torch.bfloat16] > 1.3
    return _BF16_FASTER


def working_size(width: int, height: int, resolution: tuple[int, int], long_side: int = 0,
                 scale: float = 1.0) -> tuple[int, int]:
    """Network input (w, h) for a ``width`` x ``height`` image, aspect kept, sides multiples of 8.

    ``long_side`` > 0: the long side becomes ``long_side`` when the image is larger (never upsampled by this
    rule); 0: the image is fitted into the ``resolution`` box. ``scale`` then resizes that input: the 1/8 token
    grid gets finer by the factor (denser matches, at about ``scale``² the cost), which is what an upsampled
    input buys a coarse-to-fine matcher even though it adds no image detail.
    """
    if long_side > 0:
        s = min(1.0, long_side / max(width, height))
        w, h = width * s, height * s
    else:
        bw, bh = resolution
        if height > width and bw > bh:
            bw, bh = bh, bw
        s = min(bw / width, bh / height)
        w = min(max(8, int(round(width * s / 8)) * 8), bw)
        h = min(max(8, int(round(height * s / 8)) * 8), bh)
    return max(8, int(round(w * scale / 8)) * 8), max(8, int(round(h * scale / 8)) * 8)


def to_gray(image: np.ndarray) -> np.ndarray:
    """uint8 [H,W], [H,W,1], [H,W,3] (BGR) or [H,W,4] (BGRA) -> uint8 [H,W]."""
    if not isinstance(image, np.ndarray):
        raise MatcherError(f"matcher: image must be a numpy array; got {type(image).__name__}")
    if image.dtype != np.uint8:
        raise MatcherError(f"matcher: image must be uint8; got {image.dtype}")
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim == 2:
        gray = image
    elif image.ndim == 3 and image.shape[2] in (3, 4):
        gray = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY if image.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    else:
        raise MatcherError(f"matcher: image must be [H,W] gray or [H,W,3] BGR; got shape {image.shape}")
    if gray.shape[0] < 8 or gray.shape[1] < 8:
        raise MatcherError(f"matcher: image {gray.shape[1]}x{gray.shape[0]} is too small (needs at least 8x8)")
    return np.ascontiguousarray(gray)


class MatcherModel:
    """A DeepMatcher network ready for inference: ``.net``, ``.config``, ``.device``, ``.dtype``, ``.trained``."""

    def __init__(
        self,
        net: DeepMatcher,
        device: str | torch.device = "cpu",
        precision: str = "auto",
        compile: bool = False,
        trained: bool = False,
        weights_path: Path | None = None,
        meta: dict | None = None,
    ) -> None:
        if precision not in PRECISIONS:
            raise MatcherError(f"matcher: precision must be one of {', '.join(PRECISIONS)}; got '{precision}'")
        self.device = torch.device(device)
        self.net = net.to(self.device).eval()
        self.config: MatcherConfig = net.config
        self.trained = trained
        self.weights_path = weights_path
        self.meta = dict(meta or {})
        self.dtype = self._pick_dtype(precision)
        self._encode = self.net.encode
        self._coarse = self.net.coarse_from_encoded
        if compile:
            self._encode = torch.compile(self.net.encode, dynamic=True)
            self._coarse = torch.compile(self.net.coarse_from_encoded, dynamic=True)

    def _pick_dtype(self, precision: str) -> torch.dtype:
        if self.device.type == "cpu":
            if precision == "fp16":
                raise MatcherError("matcher: fp16 is unusable on the CPU; use precision 'bf16' or 'fp32'")
            if precision == "auto":
                return torch.bfloat16 if bf16_faster_on_cpu() else torch.float32
        elif precision == "auto":
            return torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float16
        return {"fp32": torch.float32, "bf16": torch.bfloat16, "fp16": torch.float16}[precision]

    @property
    def preset(self) -> str:
        return self.config.name

    def _autocast(self):
        if self.dtype == torch.float32:
            return contextlib.nullcontext()
        return torch.autocast(device_type=self.device.type, dtype=self.dtype)

    def input_size(self, width: int, height: int) -> tuple[int, int]:
        """Network input (w, h) this model uses for a ``width`` x ``height`` image (see ``working_size``)."""
        return working_size(width, height, self.config.resolution, self.config.input_long_side,
                            self.config.input_scale)

    def preprocess(self, image: np.ndarray) -> tuple[torch.Tensor, tuple[int, int], tuple[float, float]]:
        """uint8 image -> ([1,1,h,w] float in [0,1] on the device, original (W,H), scale (sx, sy))."""
        gray = to_gray(image)
        H, W = gray.shape
        w, h = self.input_size(W, H)
        if (w, h) != (W, H):
            interp = cv2.INTER_AREA if w < W else cv2.INTER_LINEAR
            gray = cv2.resize(gray, (w, h), interpolation=interp)
        t = torch.from_numpy(gray).to(self.device, dtype=torch.float32).div_(255.0)[None, None]
        return t, (W, H), (W / w, H / h)

    def extract(self, image: np.ndarray) -> Features:
        """Backbone + FTM features of one image (cache them per keyframe; pass them to ``match_features``)."""
        t, size, scale = self.preprocess(image)
        with torch.inference_mode(), self._autocast():
            enc = self._encode(t)
        return Features(enc["feat_c"], enc["feat_f"], enc["hw_c"], enc["hw_i"], size, scale)

    def match_features(self, f0: Features, f1: Features) -> dict[str, np.ndarray]:
        """SlimFormer stack, CMM and FMM on two ``extract`` results; same output as ``match``."""
        enc0 = {"feat_c": f0.feat_c, "feat_f": f0.feat_f, "hw_c": f0.hw_c, "hw_i": f0.hw_i}
        enc1 = {"feat_c": f1.feat_c, "feat_f": f1.feat_f, "hw_c": f1.hw_c, "hw_i": f1.hw_i}
        with torch.inference_mode(), self._autocast():
            coarse = self._coarse(enc0, enc1)
            out = self.net.match_coarse(coarse)
        k0 = rescale_points(out["kpts0"].float().cpu().numpy(), f0.scale)
        k1 = rescale_points(out["kpts1"].float().cpu().numpy(), f1.scale)
        return {
            "kpts0": k0.astype(np.float32),
            "kpts1": k1.astype(np.float32),
            "confidence": out["score"].float().cpu().numpy().astype(np.float32),
            "coarse_confidence": out["mconf"].float().cpu().numpy().astype(np.float32),
            "fine_confidence": out["confidence"].float().cpu().numpy().astype(np.float32),
        }

    def match(self, image0: np.ndarray, image1: np.ndarray) -> dict[str, np.ndarray]:
        """Match two uint8 images (gray or BGR, any size). Returns numpy ``kpts0`` [K,2], ``kpts1`` [K,2] in each
        image's ORIGINAL pixels, ``confidence`` [K] in (0,1] (= G_ij * c), plus ``coarse_confidence`` (G_ij)
        and ``fine_confidence`` (c). With ``covisible_rematch`` the crops holding the first pass's confident
        matches are matched again (``matcher.covisible``); cached ``extract`` features cannot do that, so
        ``match_features`` is always the single pass."""
        f0, f1 = self.extract(image0), self.extract(image1)
        out = self.match_features(f0, f1)
        if not self.config.covisible_rematch:
            return out
        return self.covisible_second_pass(to_gray(image0), to_gray(image1), f0, f1, out)

    def covisible_second_pass(self, gray0: np.ndarray, gray1: np.ndarray, f0: Features, f1: Features,
                              first: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """``first`` (a ``match_features`` result of ``f0``/``f1``) matched again on the crops of the uint8
        grayscale originals that hold its confident matches (``matcher.covisible``); ``first`` where nothing gains."""
        return rematch_covisible(lambda c0, c1: self.match_features(self.extract(c0), self.extract(c1)),
                                 gray0, gray1, first, (f0.hw_i[1], f0.hw_i[0]), (f1.hw_i[1], f1.hw_i[0]),
                                 self.config)

    def __repr__(self) -> str:
        state = "trained" if self.trained else "RANDOM weights"
        return f"MatcherModel(preset={self.preset!r}, {state}, device={self.device}, dtype={self.dtype})"


def load_model(
    preset: str | None = None,
    weights: str | Path | None = "default",
    device: str = "cpu",
    precision: str = "auto",
    compile: bool = False,
    overrides: dict | None = None,
) -> MatcherModel:
    """Build a DeepMatcher for inference.

    preset: a name in matcher/presets/ or a YAML path; None = the best shipped model (manifest "default_preset").
    weights: "default" = the weights shipped for the preset (matcher/weights/manifest.json; a preset without
             shipped weights gets random ones, with a warning); a checkpoint path; None = random initialisation.
             The checkpoint's preset must match ``preset``.
    precision: "auto" (CPU: bf16 autocast only if it is measured faster here; CUDA: bf16, else fp16), "fp32",
               "bf16", "fp16" (CUDA only). overrides: inference settings (thresholds, resolution, input_long_side,
               input_scale, fine_passes, symmetric_fine, symmetric_anchor) to change; shipped weights first take the manifest's
               "inference" settings.

    Input size: images of any size are accepted. The shipped weights' manifest sets ``input_long_side`` (640, the
    size they were validated at): an image keeps its aspect ratio and a long side above 640 is scaled down to it
    (960x540 -> 640x360; 640x480 runs as is; smaller images are not upsampled), sides rounded to multiples of 8.
    ``overrides={"resolution": [W, H]}`` instead fits every image into that box (turned for portrait images), as
    presets without shipped weights always do; keypoints always come back in the original image's pixels.
    """
    if overrides and "resolution" in overrides and "input_long_side" not in overrides:
        overrides = {**overrides, "input_long_side": 0}  # an explicit box replaces the weights' long-side rule
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise MatcherError(f"matcher: device '{device}' requested but CUDA is not available; use device='cpu'")
    path: Path | None = None
    if weights is not None and str(weights) != "default":
        path = Path(weights)
    if path is not None:
        ckpt = load_checkpoint(path)
        name = None if preset is None else load_preset(preset).name
        net = model_from_checkpoint(ckpt, name, source=str(path), overrides=overrides)
        return MatcherModel(net, device, precision, compile, trained=True, weights_path=path, meta=ckpt.get("meta"))
    if preset is None:
        preset = default_preset()
    config = load_preset(preset, overrides)
    if weights is None:
        return MatcherModel(DeepMatcher(config), device, precision, compile, trained=False)
    shipped = shipped_weights(config.name)
    if shipped is None:
        warnings.warn(
            f"matcher: no trained weights are shipped for preset '{config.name}' yet; the model has RANDOM weights "
            "and gives no useful matches (pass weights=<checkpoint.pt>)",
            UserWarning,
            stacklevel=2,
        )
        return MatcherModel(DeepMatcher(config), device, precision, compile, trained=False)
    ckpt = load_checkpoint(shipped)
    settings = {**shipped_inference(config.name), **(overrides or {})}
    net = model_from_checkpoint(ckpt, config.name, source=str(shipped), overrides=settings or None)
    return MatcherModel(net, device, precision, compile, trained=True, weights_path=shipped, meta=ckpt.get("meta"))
