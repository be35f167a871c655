"""Model-card measurement: pose AUC@5/10/20 of a DeepMatcher checkpoint next to SIFT, ORB and XFeat+LighterGlue.

The command line over ``dm_vo.eval.matcher_comparison`` (the pair sets: ``dm_vo.eval.pair_sets``). All matchers
run through the same protocol (``dm_vo.eval.pairs.evaluate_pairs``: 640×480 grayscale, ``cv2.findEssentialMat``
RANSAC at 0.5 px / mean focal, confidence 0.99999, ``recoverPose``, error = max(R angle, t-direction angle)) in the
same run, on

- the 15 real ScanNet pairs in ``../shared/data/scannet_pairs/`` and
- held-out synthetic RGB-D pairs (ScanNet layout, covisibility 0.4–0.8), when ``--synth`` is given, and
- real consecutive frames: TUM RGB-D fr2/desk (``../shared/data/tum_fr2_desk``, 10 Hz, ground truth), pairs
  (i, i+g) for the gaps in ``--tum-gaps``, undistorted with the published fr2 calibration, when ``--tum`` is given;
- the same TUM frames at wide baselines (``tum_fr2_desk_wide``, gaps ``--tum-wide-gaps``, default 10–19 frames =
  1–1.9 s, 55 pairs), when ``--tum-wide`` is given.

Each set then gets a paired cluster bootstrap of DeepMatcher's AUC minus each baseline's (``dm_vo.eval.bootstrap``;
pairs grouped by first frame, or by scene for the synthetic set): a few dozen correlated pairs cannot separate
matchers a point or two apart, and the interval says how far apart they are. The JSON keeps per-pair errors.

Usage::

    python -m apps.eval_matcher --checkpoint runs/cpu/best.pt [--size 640x480] [--synth work_data/synth/val]
        [--out runs/cpu/eval.json] [--no-baselines] [--no-xfeat]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DEFAULT_PAIRS = REPO.parent / "shared" / "data" / "scannet_pairs"
DEFAULT_TUM = REPO.parent / "shared" / "data" / "tum_fr2_desk"


def main(argv: list[str] | None = None) -> int:
    from apps.user_errors import OneLineArgumentParser  # usage errors on one line

    ap = OneLineArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", default=None, help="DeepMatcher checkpoint (training run .pt or shipped weights)")
    ap.add_argument("--size", default="640x480", help="DeepMatcher input WxH (default 640x480)")
    ap.add_argument("--pairs-dir", default=str(DEFAULT_PAIRS), help="ScanNet pairs directory (images/ + pairs file)")
    ap.add_argument("--synth", default=None, help="held-out synthetic scenes (ScanNet layout) for a second table")
    ap.add_argument("--synth-pairs", type=int, default=30, help="number of synthetic pairs (default 30)")
    ap.add_argument("--tum", nargs="?", const=str(DEFAULT_TUM), default=None,
                    help="add real consecutive TUM fr2/desk frame pairs (default dir ../shared/data/tum_fr2_desk)")
    ap.add_argument("--tum-gaps", default="1,3,6", help="frame gaps of the TUM pairs (default 1,3,6 = 0.1/0.3/0.6 s)")
    ap.add_argument("--tum-wide", action="store_true",
                    help="add the wide-baseline split of the TUM frames (set tum_fr2_desk_wide; the --tum directory, "
                         "or ../shared/data/tum_fr2_desk)")
    ap.add_argument("--tum-wide-gaps", default=None, help="frame gaps of the wide split (default 10,11,...,19)")
    ap.add_argument("--no-baselines", action="store_true", help="DeepMatcher only")
    ap.add_argument("--no-xfeat", action="store_true", help="skip XFeat+LighterGlue")
    ap.add_argument("--bootstrap", type=int, default=2000,
                    help="paired cluster-bootstrap resamples of DeepMatcher's AUC lead over each baseline (0 = off)")
    ap.add_argument("--ransac-seeds", type=int, default=10,
                    help="estimate each pair's pose under this many RANSAC seeds; reports the mean AUC and feeds the "
                         "bootstrap (the AUC columns stay seed 0, the protocol's single draw)")
    ap.add_argument("--fine-passes", type=int, default=None,
                    help="FMM refinement passes (default: the manifest's for shipped weights, else the "
                         "checkpoint's; 1 = the paper's single pass)")
    ap.add_argument("--symmetric-fine", action=argparse.BooleanOptionalAction, default=None,
                    help="refine in both directions and average (default: the manifest's for shipped weights, "
                         "else the checkpoint's setting)")
    ap.add_argument("--covisible", action=argparse.BooleanOptionalAction, default=None,
                    help="match again on the crops holding the first pass's confident matches (matcher/covisible.py; "
                         "default: the manifest's for shipped weights, else the checkpoint's setting)")
    ap.add_argument("--subpixel", action="store_true",
                    help="also DeepMatcher with its matches refined photometrically at full resolution "
                         "(dm_vo.matchers.subpixel; an option of the VO, off by default), as deepmatcher+subpixel")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", default=None, help="write the results as JSON (and a .md table beside it)")
    ap.add_argument("--overwrite", action="store_true", help="replace --out even if it is not an eval_matcher JSON")
    args = ap.parse_args(argv)

    import torch

    torch.set_num_threads(args.threads)
    from apps.user_errors import report_user_errors

    return report_user_errors("eval_matcher", lambda: _run(args))


def _run(args: argparse.Namespace) -> int:
    from dm_vo.eval.matcher_comparison import REFERENCE, TUM_WIDE_GAPS, build_matchers, evaluate_sets, report
    from dm_vo.output_guard import check_output, json_with_keys

    if args.out:
        check_output(args.out, "eval_matcher", inputs=[args.checkpoint] if args.checkpoint else [],
                     overwrite=args.overwrite, single_file=True, is_ours=json_with_keys("checkpoint", "results"))
    size = tuple(int(v) for v in args.size.lower().split("x")) if args.checkpoint else None
    matchers = build_matchers(args.checkpoint, size, baselines=not args.no_baselines, xfeat=not args.no_xfeat,
                              fine_passes=args.fine_passes, symmetric_fine=args.symmetric_fine,
                              subpixel=args.subpixel, covisible_rematch=args.covisible)
    gaps = [int(g) for g in args.tum_gaps.split(",") if g.strip()] if args.tum else []
    wide: list[int] = []
    if args.tum_wide:
        wide = [int(g) for g in args.tum_wide_gaps.split(",") if g.strip()] if args.tum_wide_gaps else list(TUM_WIDE_GAPS)
    tum_dir = Path(args.tum) if args.tum else (DEFAULT_TUM if args.tum_wide else None)
    results = evaluate_sets(matchers, Path(args.pairs_dir), tum_dir=tum_dir, tum_gaps=gaps, tum_wide_gaps=wide,
                            synth_dir=Path(args.synth) if args.synth else None,
                            synth_pairs=args.synth_pairs, ransac_seeds=args.ransac_seeds)
    md, comparison = report(results, n_resamples=args.bootstrap)
    print(md)
    if args.out:
        from dm_vo.atomic import write_text_atomic
        from dm_vo.viz.plots import write_recall_curves

        net = getattr(matchers.get(REFERENCE), "model", None)
        meta = {"checkpoint": args.checkpoint, "size": args.size, "results": results, "bootstrap": comparison,
                "fine_passes": net.config.fine_passes if net is not None else None,
                "symmetric_fine": net.config.symmetric_fine if net is not None else None,
                "covisible_rematch": net.config.covisible_rematch if net is not None else None}
        write_text_atomic(args.out, json.dumps(meta, indent=2, default=float))
        write_text_atomic(Path(args.out).with_suffix(".md"), md + "\n")
        write_recall_curves(results, Path(args.out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
