"""``dm-vo train``: train DeepMatcher from a ``configs/train_*.yaml`` (CPU, GPU, or torchrun multi-GPU/-node)."""

from __future__ import annotations

import argparse

from apps.arg_types import positive_float, positive_int

TRAIN_FILES = ("last.pt", "best.pt", "metrics.jsonl", "loss.png")  # what the trainer writes into --out


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "train",
        help="train the DeepMatcher network",
        description="Train DeepMatcher (coarse + fine losses) with checkpoints every few minutes and exact resume. "
        "Multi-GPU / multi-node: torchrun --nproc_per_node N -m apps.cli train --config ...",
    )
    p.add_argument("--config", required=True, help="training config YAML (e.g. configs/train_cpu.yaml)")
    p.add_argument("--out", default=None, help="run directory (default runs/<config name>)")
    p.add_argument("--overwrite", action="store_true",
                   help="train into --out even if it is not an earlier dm-vo train run (its files are overwritten)")
    p.add_argument("--resume", action="store_true", help="continue from OUT/last.pt (exact resume)")
    p.add_argument("--carry", default=None, metavar="FILE",
                   help="continue a run from its carry file (python -m matcher.train.carry OUT/last.pt FILE) on a "
                   "machine without OUT/last.pt: its weights, step and best score, fresh AdamW moments")
    p.add_argument("--max-steps", type=positive_int, default=None, help="stop at this global step (default optim.total_steps)")
    p.add_argument("--time-budget", type=positive_float, default=None, metavar="MIN", help="stop after this many minutes")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config value, e.g. --set data.batch_size=2 (repeatable)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from dm_vo.output_guard import check_output, update_marker
    from matcher.train import ddp
    from matcher.train.config import load_train_config, parse_set
    from matcher.train.trainer import Trainer

    cfg = load_train_config(args.config, parse_set(args.set))
    out = Path(args.out) if args.out else Path("runs") / Path(args.config).stem
    check_output(out, "train", inputs=[args.config] + ([args.carry] if args.carry else []), overwrite=args.overwrite)
    ddp.init_from_env()
    try:
        tr = Trainer(cfg, out, resume=args.resume, carry=args.carry)
        if tr.is_main:
            update_marker(out, "train", TRAIN_FILES)
        precision = "fp32" if tr.amp == "none" else f"{tr.amp} autocast"
        tr.log(f"model {cfg.model.preset}: {sum(p.numel() for p in tr.model.parameters()) / 1e6:.2f} M params on "
               f"{tr.device} ({precision}), world size {tr.world}, start step {tr.step}")
        res = tr.fit(max_steps=args.max_steps, time_budget_min=args.time_budget)
        if res:
            tr.log(f"last validation score {res.get('score', 0):.4f}; best {tr.best_score:.4f} at step {tr.best_step}")
    finally:
        ddp.cleanup()
    return 0
