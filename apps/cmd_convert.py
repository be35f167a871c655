"""``dm-vo convert SOURCE OUT [--format F] [--every N]``: write a recorded sequence in another layout.

Reads what ``dm-vo run`` reads (MCAP, ROS 1 bag, TUM, ScanNet, 7-Scenes, image folder) and writes ScanNet export,
TUM, image folder or Foxglove / ROS 2 MCAP (``docs/formats.md``). Distorted frames are undistorted onto the same K
(no output layout stores distortion). Example, a TUM RGB-D sequence as training scenes for ``dm-vo train``
(``data.rgbd_roots``): ``dm-vo convert rgbd_dataset_freiburg1_rpy scenes/fr1_rpy --every 3``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from apps.arg_types import non_negative_int, positive_int

FORMAT_NAMES = ("scannet", "folder", "tum", "mcap-foxglove", "mcap-ros2")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("convert", help="write a recorded sequence in another layout (e.g. TUM -> ScanNet scenes)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("source", help="MCAP / ROS 1 bag / video file, image folder, ScanNet export, TUM RGB-D or 7-Scenes directory")
    p.add_argument("out", help="output directory (scannet, folder, tum) or .mcap file (mcap-*)")
    p.add_argument("--format", dest="fmt", choices=FORMAT_NAMES, default=None,
                   help="output layout (default: mcap-foxglove for *.mcap, else scannet)")
    p.add_argument("--every", type=positive_int, default=1, metavar="N", help="keep every N-th frame (default 1)")
    p.add_argument("--start", type=non_negative_int, default=0, help="skip the first N frames (default 0)")
    p.add_argument("--max-frames", type=non_negative_int, default=0, help="write at most N frames (0: all)")
    p.add_argument("--topic", help="image topic of a log (default: auto-detected)")
    p.add_argument("--depth-topic", help="depth topic of a log (default: auto-detected when present)")
    p.add_argument("--intrinsics", help="'fx,fy,cx,cy[,k1,k2,p1,p2,k3]' or a calibration file (overrides the source)")
    p.add_argument("--no-depth", action="store_true", help="write colour (and poses) only")
    p.add_argument("--gt-interpolation", choices=("linear", "nearest"), default="linear",
                   help="ground truth sampled apart from the frames (TUM, folders): interpolated to each frame's time "
                        "(linear, the default: exact labels for training) or the nearest pose (as 'dm-vo run' reads)")
    p.add_argument("--jpeg-quality", type=positive_int, default=95, help="for JPEG-based layouts (default 95)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace OUT even when it is not an earlier 'dm-vo convert' result (never the input, . ~ /)")
    p.add_argument("--quiet", action="store_true", help="no progress bar or summary")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from dm_vo.convert import convert_sequence
    from dm_vo.errors import DmVoError
    from dm_vo.output_guard import check_output
    from dm_vo.sources import open_source
    from dm_vo.synth.writers import WRITERS

    out = Path(args.out)
    fmt = args.fmt or ("mcap-foxglove" if out.suffix.lower() == ".mcap" else "scannet")
    if args.jpeg_quality > 100:
        raise DmVoError(f"--jpeg-quality {args.jpeg_quality}: must be between 1 and 100")
    check_output(out, "convert", inputs=[args.source], overwrite=args.overwrite,
                 single_file=WRITERS[fmt].single_file, option="OUT")
    source = open_source(args.source, topic=args.topic, depth_topic=args.depth_topic, intrinsics=args.intrinsics,
                         use_depth=not args.no_depth, start=args.start, step=args.every,
                         max_frames=args.max_frames or None, gt_interpolation=args.gt_interpolation)
    if not args.no_depth and not source.has_depth:
        raise DmVoError(f"{args.source}: has no depth; convert with --no-depth, or name the depth topic "
                        "(--depth-topic)")
    from tqdm import tqdm

    t0 = time.perf_counter()
    bar = tqdm(total=source.length_hint(), desc=f"convert -> {fmt}", unit="frame", disable=args.quiet,
               file=sys.stderr, dynamic_ncols=True)
    try:
        report = convert_sequence(source, out, fmt, depth=not args.no_depth, jpeg_quality=args.jpeg_quality,
                                  on_frame=lambda f: bar.update(1))
    finally:
        bar.close()
    if not args.quiet:
        notes = [f"{report.without_depth} without depth dropped" if report.without_depth else "",
                 f"{report.without_pose} without a pose" if report.without_pose else "",
                 "undistorted" if report.undistorted else "", "depth resized to colour" if report.depth_resized else ""]
        w, h = report.size
        extra = "; ".join(n for n in notes if n)
        print(f"wrote {report.written} frames {w}x{h} ({fmt}) to {out} in {time.perf_counter() - t0:.1f} s"
              + (f" ({extra})" if extra else ""), file=sys.stderr)
    return 0
