"""Export a training checkpoint as shipped weights: half precision, the network's checkpoint format, sha256 manifest.

    python -m matcher.train.export runs/cpu/best.pt                      # -> matcher/weights/deepmatcher-cpu-v1.pt
    python -m matcher.train.export runs/cpu/best.pt --name deepmatcher-cpu-v4 --no-default

The manifest entry for the checkpoint's preset (``matcher/weights/manifest.json``) is replaced, so
``load_model(preset)`` loads these weights by default.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

from matcher.errors import MatcherError

TRAIN_FORMAT = "dm-vo-train-1"


def _read(path: str | Path) -> dict:
    p = Path(path)
    if not p.is_file():
        raise MatcherError(f"{p}: checkpoint not found")
    try:
        return torch.load(p, map_location="cpu", weights_only=True)
    except Exception as e:  # corrupt or not a torch file
        raise MatcherError(f"{p}: not a readable torch checkpoint ({type(e).__name__})") from None


def model_from_training_checkpoint(ck: dict, source: str = "checkpoint"):
    """DeepMatcher with the weights of a training checkpoint (preset + overrides recorded in it)."""
    from matcher.config import load_preset
    from matcher.model import DeepMatcher
    from matcher.train.ema import training_weights

    cfg = load_preset(ck["preset"], ck.get("preset_overrides") or None)
    net = DeepMatcher(cfg)
    try:
        net.load_state_dict(training_weights(ck))
    except RuntimeError as e:
        raise MatcherError(f"{source}: weights do not fit preset '{ck['preset']}' ({str(e).splitlines()[0]})") from None
    return net


def load_any(path: str | Path):
    """A DeepMatcher (float32, eval mode) from a training checkpoint or a shipped/exported checkpoint."""
    ck = _read(path)
    if isinstance(ck, dict) and ck.get("format") == TRAIN_FORMAT:
        net = model_from_training_checkpoint(ck, str(path))
    else:
        from matcher.checkpoint import load_checkpoint, model_from_checkpoint

        net = model_from_checkpoint(load_checkpoint(path), source=str(path))
    return net.float().eval()


def export(train_ckpt: str | Path, name: str | None = None, weights_dir: str | Path | None = None,
           make_default: bool = True, keep_inference: bool = True) -> tuple[Path, str]:
    """Write ``<weights_dir>/<name>.pt`` (fp16) and register it in that folder's manifest; returns (path, sha256).

    ``keep_inference``: the preset's manifest entry keeps its ``inference`` settings (refinement passes, input
    size) for the new file, as the weights they replace were shipped with; False drops them."""
    from matcher.checkpoint import save_checkpoint
    from matcher.weights import WEIGHTS_DIR, read_manifest, register_weights, sha256_file

    ck = _read(train_ckpt)
    if ck.get("format") != TRAIN_FORMAT:
        raise MatcherError(f"{train_ckpt}: not a training checkpoint (format {ck.get('format')!r}); pass runs/<run>/best.pt")
    net = model_from_training_checkpoint(ck, str(train_ckpt))
    wdir = Path(weights_dir) if weights_dir else WEIGHTS_DIR
    name = name or f"{ck['preset']}-v1"
    out = wdir / f"{name}.pt"
    tc = ck.get("train_config") or {}
    meta = {
        "name": name,
        "exported": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "train_step": int(ck["step"]),
        "best_step": int(ck.get("best_step", -1)),
        "val_score": float(ck.get("best_score", -1.0)),
        "train_size": list(tc.get("data", {}).get("size", [])),
        "data_mix": {k: float(v) for k, v in (tc.get("data", {}).get("mix") or {}).items()},
        "source_checkpoint": str(train_ckpt),
        "ema": bool(ck.get("ema")),
    }
    save_checkpoint(out, net, meta=meta, half=True)
    manifest = wdir / "manifest.json"
    old = read_manifest(manifest).get(ck["preset"]) if keep_inference else None
    register_weights(ck["preset"], out, make_default=make_default, path=manifest,
                     inference=(old or {}).get("inference"))
    return out, sha256_file(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("checkpoint", help="training checkpoint (runs/<run>/best.pt or last.pt)")
    ap.add_argument("--name", default=None, help="file name without .pt (default <preset>-v1)")
    ap.add_argument("--weights-dir", default=None, help="target folder with manifest.json (default matcher/weights)")
    ap.add_argument("--no-default", action="store_true", help="do not make this preset the manifest's default")
    ap.add_argument("--reset-inference", action="store_true",
                    help="drop the preset's manifest inference settings (default: the new file keeps them)")
    args = ap.parse_args(argv)
    try:
        out, digest = export(args.checkpoint, args.name, args.weights_dir, not args.no_default,
                             keep_inference=not args.reset_inference)
    except MatcherError as e:
        print(f"export: error: {e}", file=sys.stderr)
        return 1
    print(f"{out}  sha256 {digest}  ({out.stat().st_size / 1e6:.2f} MB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
