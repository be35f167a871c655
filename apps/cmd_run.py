"""``dm-vo run SOURCE [--out DIR] [--matcher NAME] [--config FILE] [--rerun [URL]]``: visual odometry on a log,
an image folder, a ScanNet export or a TUM RGB-D sequence. Outputs go atomically into DIR (default runs/<stem>)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from apps.arg_types import non_negative_float, non_negative_int


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="visual odometry: trajectory, map.db and rerun recording from a sequence")
    p.add_argument("source", help="MCAP / ROS 1 bag / video file, image folder, ScanNet export, TUM RGB-D or 7-Scenes directory")
    p.add_argument("--out", help="output directory (default: runs/<source name>); a previous run's result there is "
                   "replaced atomically, anything else only with --overwrite")
    p.add_argument("--overwrite", action="store_true",
                   help="replace --out even when it is not a previous 'dm-vo run' result (never an input, ., ~ or /)")
    p.add_argument("--matcher", help="auto (the config's default: DeepMatcher where it runs fast, on a GPU or a "
                   "bf16-capable CPU, and the shipped weights are listed as validated for VO, else sift; the first "
                   "output line says which and why), sift, deepmatcher, orb or xfeat")
    p.add_argument("--config", help="VO config YAML merged over the defaults (see dm_vo/configs/vo.yaml)")
    p.add_argument("--topic", help="image topic of a log (default: auto-detected)")
    p.add_argument("--depth-topic", help="depth topic of a log (default: auto-detected when present)")
    p.add_argument("--intrinsics", help="'fx,fy,cx,cy[,k1,k2,p1,p2,k3]' or a calibration file (overrides the source)")
    p.add_argument("--no-depth", action="store_true", help="ignore depth and run monocular")
    p.add_argument("--rolling-shutter", type=non_negative_float, default=None, metavar="MS",
                   help="the camera's rolling-shutter readout, first row to last, in ms (0: global shutter; default: "
                        "the source's camera, e.g. 27 for TUM fr1's Kinect, else 0)")
    p.add_argument("--max-frames", type=non_negative_int, default=0, help="stop after N frames (0: all)")
    p.add_argument("--rerun", nargs="?", const=True, default=None, metavar="URL", type=rerun_target,
                   help="also stream to a running rerun viewer (optional gRPC URL, or 'spawn' to start one)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_run)


RERUN_SCHEMES = ("rerun://", "rerun+http://", "rerun+https://")


def rerun_target(text: str) -> str:
    """``--rerun`` value: 'spawn' or a rerun gRPC URL (checked here, not by the SDK after the run started)."""
    if text == "spawn" or text.startswith(RERUN_SCHEMES):
        return text
    raise argparse.ArgumentTypeError(
        f"{text!r} is not a rerun URL; use 'spawn' or e.g. rerun+http://127.0.0.1:9876/proxy")


def default_out_dir(source: str) -> Path:
    src = Path(source)
    stem = src.stem if src.is_file() else src.resolve().name
    return Path("runs") / (stem or "run")


def _run(args: argparse.Namespace) -> int:
    from apps.process_memory import limit_malloc_arenas
    from dm_vo.matchers.auto import choose_matcher
    from dm_vo.output_guard import check_output
    from dm_vo.sources import open_source
    from dm_vo.vo_runner import load_vo_config, run_sequence

    limit_malloc_arenas()  # RSS stays flat on long runs (see apps/process_memory.py)

    overrides: dict = {}
    if args.matcher:
        overrides["matcher"] = args.matcher
    if args.max_frames:
        overrides["max_frames"] = args.max_frames
    if args.no_depth:
        overrides.setdefault("frontend", {})["use_depth"] = False
    if args.rolling_shutter is not None:
        overrides.setdefault("frontend", {})["rolling_shutter_ms"] = args.rolling_shutter
    cfg = load_vo_config(args.config, overrides, "command line")
    out = Path(args.out) if args.out else default_out_dir(args.source)
    check_output(out, "run", inputs=[args.source, *([args.config] if args.config else [])], overwrite=args.overwrite)
    source = open_source(args.source, topic=args.topic, depth_topic=args.depth_topic, intrinsics=args.intrinsics)
    print(choose_matcher(cfg.matcher).line(), flush=True)  # run_sequence makes the same choice (summary.json)
    summary = run_sequence(source, out, config=cfg, rerun=args.rerun, progress=not args.no_progress)
    line = {k: summary[k] for k in ("frames", "tracked_frames", "keyframes", "tracking_losses", "fps")}
    if summary.get("ate"):
        line["ate_rmse"] = summary["ate"]["rmse"]
        line["ate_alignment"] = summary["ate"]["alignment"]
    print(f"{out}: {json.dumps(line)}")
    return 0
