"""Fine (sub-pixel) precision of a DeepMatcher checkpoint under each refinement setting, on a training config's
validation pairs (held-out photos under homographies, synthetic RGB-D val scenes, the realmv teacher val sets).

Runs ``matcher.train.validate.evaluate_batches`` (the trainer's validation) once per setting of
``fine_passes`` x ``symmetric_fine`` and prints one table: median error of kpt1 against the ground-truth warp at
kpt0, share under 1 px and 3 px, and final matches per pair. These are the pairs the training run never sees
and the numbers model selection may use; the real evaluation sets are for ``apps/eval_matcher.py`` only.

Usage::

    python -m apps.eval_fine --config configs/train_cpu_refine.yaml --checkpoint matcher/weights/deepmatcher-cpu-v4.pt \\
        [--val-pairs 8] [--passes 1,2] [--out runs/eval7/fine_v4.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace


def main(argv: list[str] | None = None) -> int:
    from apps.user_errors import OneLineArgumentParser  # usage errors on one line

    ap = OneLineArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", required=True, help="training config whose validation pairs to use")
    ap.add_argument("--checkpoint", required=True, help="training run .pt or shipped weights")
    ap.add_argument("--val-pairs", type=int, default=8, help="pairs per validation source (default 8)")
    ap.add_argument("--passes", default="1,2", help="fine_passes values to measure (default 1,2)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", default=None, help="also write the numbers as JSON")
    ap.add_argument("--overwrite", action="store_true", help="replace --out even if it is not an eval_fine JSON")
    args = ap.parse_args(argv)
    from apps.user_errors import report_user_errors

    return report_user_errors("eval_fine", lambda: _run(args))


def _run(args: argparse.Namespace) -> int:
    import torch

    from dm_vo.errors import DmVoError
    from dm_vo.output_guard import check_output, json_with_keys
    from matcher.train.config import load_train_config
    from matcher.train.export import load_any
    from matcher.train.trainer import build_data
    from matcher.train.validate import evaluate_batches

    if args.out:
        check_output(args.out, "eval_fine", inputs=[args.config, args.checkpoint], overwrite=args.overwrite,
                     single_file=True, is_ours=json_with_keys("checkpoint", "rows"))

    torch.set_num_threads(args.threads)
    try:
        passes = [int(p) for p in args.passes.split(",") if p.strip()]
    except ValueError:
        raise DmVoError(f"--passes {args.passes!r}: expected integers such as 1,2") from None
    cfg = load_train_config(args.config)
    cfg.train.val_pairs = args.val_pairs
    _, val = build_data(cfg, log=lambda s: None)
    if not val:
        raise DmVoError(f"{args.config}: no validation sources (set data.val_fraction / rgbd_val_roots / teacher_val_sets)")
    model = load_any(args.checkpoint)
    base = model.config
    rows = []
    for symmetric in (False, True):
        for n in passes:
            model.config = replace(base, fine_passes=n, symmetric_fine=symmetric)
            for name, batches in val.items():
                m = evaluate_batches(model, batches, lambda: torch.autocast("cpu", enabled=False))
                rows.append({"source": name, "fine_passes": n, "symmetric_fine": symmetric, **m})
                print(f"{name:11s} passes {n} symmetric {str(symmetric):5s}  median {m['fine_err_median']:.3f} px  "
                      f"<1px {100 * m['fine_prec1px']:.1f}%  <3px {100 * m['fine_prec3px']:.1f}%  "
                      f"matches {m['final_matches']:.0f}", flush=True)
    if args.out:
        from dm_vo.atomic import write_text_atomic

        write_text_atomic(args.out, json.dumps({"checkpoint": args.checkpoint, "config": args.config,
                                                "val_pairs": args.val_pairs, "rows": rows}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
