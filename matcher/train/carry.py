"""A small carry-over file that lets one training run continue on another machine.

A training checkpoint (``runs/<run>/last.pt``) holds the model, its EMA, the AdamW moments and the RNG: 54 MB for
the CPU preset, too large to commit every session, and it lives in the git-ignored ``runs/``. When a session ends on
a machine whose disk does not survive, the run is lost. The carry keeps what a continuation needs and fits in git:

* the EMA weights in half precision (6.8 MB for the CPU preset), which become both the model and the EMA again,
* the global step, so the schedule and the data order (functions of seed and step) go on where they stopped,
* the EMA's update count (its decay stays at the configured value instead of warming up again), the best
  validation score, the preset and the training config it came from.

The AdamW moments are not kept: a continuation starts them afresh and ramps the lr up again over
``optim.carry_warmup_steps`` steps from ``optim.warmup_start``, so the first, unnormalised updates stay small. A
continuation is therefore close to, but not bit-for-bit, the run that a ``--resume`` on the same disk would give.

    python -m matcher.train.carry runs/cpu_long/last.pt carry/cpu_long.pt
    dm-vo train --config configs/train_cpu_long.yaml --out runs/cpu_long --carry carry/cpu_long.pt
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

from matcher.errors import MatcherError
from matcher.fileio import write_atomic
from matcher.train.ema import training_weights
from matcher.train.export import TRAIN_FORMAT

CARRY_FORMAT = "dm-vo-train-carry-1"


def _load(path: Path, what: str) -> dict:
    if not path.is_file():
        raise MatcherError(f"{path}: {what} not found")
    try:
        ck = torch.load(path, map_location="cpu", weights_only=True)  # a pickle payload is refused, never run
    except Exception as e:  # corrupt zip, truncated file, disallowed pickle globals
        raise MatcherError(f"{path}: not a readable {what} ({type(e).__name__}); pass another file") from None
    if not isinstance(ck, dict):
        raise MatcherError(f"{path}: not a {what} (it holds a {type(ck).__name__})")
    return ck


def make_carry(train_ckpt: dict) -> dict:
    """The carry of a training checkpoint's state dict (see the module docstring for what it keeps)."""
    ema = train_ckpt.get("ema")
    weights = training_weights(train_ckpt)
    return {
        "format": CARRY_FORMAT,
        "step": int(train_ckpt["step"]),
        "weights": {k: (t.half() if t.is_floating_point() else t) for k, t in weights.items()},
        "ema_updates": int(ema["updates"]) if isinstance(ema, dict) else 0,
        "best_score": float(train_ckpt.get("best_score", -1.0)),
        "best_step": int(train_ckpt.get("best_step", -1)),
        "preset": train_ckpt["preset"],
        "preset_overrides": dict(train_ckpt.get("preset_overrides") or {}),
        "train_config": train_ckpt.get("train_config") or {},
        "written": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }


def write_carry(train_ckpt_path: str | Path, out: str | Path) -> Path:
    """Write the carry of ``runs/<run>/last.pt`` to ``out`` atomically; returns ``out``."""
    src, dst = Path(train_ckpt_path), Path(out)
    if dst.exists() or dst.is_symlink():
        try:
            read_carry(dst)  # only an earlier carry file is replaced, never a file this did not write
        except MatcherError:
            raise MatcherError(f"{dst}: exists and is not a carry file; pass a new path for OUT (an earlier "
                               "carry file there is replaced, anything else is kept)") from None
    ck = _load(src, "training checkpoint")
    if ck.get("format") != TRAIN_FORMAT:
        raise MatcherError(f"{src}: not a training checkpoint (format {ck.get('format')!r}); pass runs/<run>/last.pt")
    carry = make_carry(ck)
    write_atomic(dst, lambda tmp: torch.save(carry, tmp))
    return dst


def read_carry(path: str | Path) -> dict:
    """A carry file's contents, checked for its format."""
    p = Path(path)
    ck = _load(p, "carry file")
    if ck.get("format") != CARRY_FORMAT:
        raise MatcherError(f"{p}: not a carry file (format {ck.get('format')!r}); write one with "
                           "python -m matcher.train.carry runs/<run>/last.pt OUT")
    return ck


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Write the small carry-over file of a training run (fp16 EMA weights, "
                                 "step, best score) so that it can continue on another machine with --carry.")
    ap.add_argument("checkpoint", help="training checkpoint, e.g. runs/cpu_long/last.pt")
    ap.add_argument("out", help="carry file to write, e.g. carry/cpu_long.pt")
    args = ap.parse_args(argv)
    try:
        dst = write_carry(args.checkpoint, args.out)
    except MatcherError as e:
        print(f"carry: error: {e}", file=sys.stderr)
        return 1
    ck = read_carry(dst)
    print(f"{dst}: step {ck['step']}, {dst.stat().st_size / 1e6:.1f} MB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
