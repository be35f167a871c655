"""DeepMatcher checkpoint format (version 1), saved atomically and loaded with ``torch.load(weights_only=True)``.

A checkpoint is a dict::

    {"format": "dm-vo-deepmatcher", "format_version": 1,
     "preset": "<preset name>", "config": {MatcherConfig fields},
     "state_dict": {name: tensor}  # floating tensors may be fp16
     "meta": {...}}                # optional: training steps, data, metrics (plain Python values)

Training checkpoints (with optimiser state etc.) hold the same dict under the key ``"model"``; both are accepted.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch
from torch import nn

from matcher.config import MatcherConfig
from matcher.errors import MatcherError
from matcher.fileio import write_atomic

FORMAT = "dm-vo-deepmatcher"
FORMAT_VERSION = 1
REQUIRED_KEYS = ("format", "format_version", "preset", "config", "state_dict")


def checkpoint_dict(model: nn.Module, meta: dict | None = None, half: bool = True) -> dict[str, Any]:
    """The format-1 dict for a DeepMatcher (or an object with ``.net``), floating tensors in fp16 if ``half``."""
    net = getattr(model, "net", model)
    config: MatcherConfig = net.config
    state = {}
    for k, v in net.state_dict().items():
        v = v.detach().cpu()
        state[k] = v.half() if half and v.is_floating_point() else v.clone()
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "preset": config.name,
        "config": config.to_dict(),
        "state_dict": state,
        "meta": dict(meta or {}),
    }


def save_checkpoint(path: str | os.PathLike, model: nn.Module, meta: dict | None = None, half: bool = True) -> Path:
    """Write ``model``'s checkpoint to ``path`` atomically (temporary file in the same folder, then rename)."""
    ckpt = checkpoint_dict(model, meta, half)
    return write_atomic(path, lambda tmp: torch.save(ckpt, tmp))


def load_checkpoint(path: str | os.PathLike) -> dict[str, Any]:
    """Read and validate a checkpoint (model or training checkpoint); returns the format-1 model dict."""
    path = Path(path)
    if not path.is_file():
        raise MatcherError(f"{path}: checkpoint not found; pass an existing .pt file")
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # corrupt zip, truncated file, disallowed pickle globals, ...
        first = str(e).strip().splitlines()[0][:160] if str(e).strip() else type(e).__name__
        raise MatcherError(f"{path}: not a readable torch checkpoint ({first}); re-export it with save_checkpoint") from None
    if isinstance(obj, dict) and "format" not in obj and isinstance(obj.get("model"), dict):
        obj = obj["model"]
    if not isinstance(obj, dict):
        raise MatcherError(f"{path}: not a dm-vo DeepMatcher checkpoint (top level is {type(obj).__name__})")
    missing = [k for k in REQUIRED_KEYS if k not in obj]
    if missing:
        raise MatcherError(f"{path}: not a dm-vo DeepMatcher checkpoint (missing {', '.join(missing)})")
    if obj["format"] != FORMAT:
        raise MatcherError(f"{path}: checkpoint format '{obj['format']}' is not '{FORMAT}'")
    if obj["format_version"] != FORMAT_VERSION:
        raise MatcherError(
            f"{path}: checkpoint format_version {obj['format_version']} is not supported (this code reads {FORMAT_VERSION})"
        )
    if not isinstance(obj["state_dict"], dict) or not isinstance(obj["config"], dict):
        raise MatcherError(f"{path}: checkpoint 'state_dict' and 'config' must be dicts")
    return obj


def model_from_checkpoint(ckpt: dict[str, Any], preset: str | None = None, source: str = "checkpoint",
                          overrides: dict | None = None):
    """Build a DeepMatcher from a loaded checkpoint dict; ``preset`` (if given) must match its preset.

    ``overrides`` may change inference-only settings (thresholds, resolution), never the architecture.
    """
    from matcher.model import DeepMatcher

    if preset is not None and ckpt["preset"] != preset:
        raise MatcherError(f"{source}: checkpoint is for preset '{ckpt['preset']}', not '{preset}'; pass --preset {ckpt['preset']}")
    cfg_dict = dict(ckpt["config"])
    cfg_dict.update(overrides or {})
    config = MatcherConfig.from_dict(cfg_dict, where=f"{source} config")
    net = DeepMatcher(config)
    expected = net.state_dict()
    state = ckpt["state_dict"]
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    if missing or unexpected:
        what = (f"missing {len(missing)} key(s) e.g. {missing[0]}" if missing else f"unexpected key(s) e.g. {unexpected[0]}")
        raise MatcherError(f"{source}: state_dict does not fit preset '{ckpt['preset']}' ({what})")
    for k, v in expected.items():
        if not isinstance(state[k], torch.Tensor) or tuple(state[k].shape) != tuple(v.shape):
            got = tuple(state[k].shape) if isinstance(state[k], torch.Tensor) else type(state[k]).__name__
            raise MatcherError(f"{source}: tensor {k} has shape {got}, preset '{ckpt['preset']}' needs {tuple(v.shape)}")
    net.load_state_dict({k: v.to(expected[k].dtype) for k, v in state.items()})
    return net
