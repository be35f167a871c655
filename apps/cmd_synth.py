"""``dm-vo synth OUT``: render a synthetic RGB-D sequence with exact ground truth and write it in one format.

Example: ``dm-vo synth scene0 --format scannet --frames 60 --size 320x240 --seed 3``. Deterministic per seed
(and per photo collection: ``--textures procedural`` makes it independent of ``../shared/data/photos``).
Formats are described in ``docs/formats.md``.
"""

from __future__ import annotations

import argparse
import re
import sys
import time
from pathlib import Path

from dm_vo.errors import DmVoError

FORMAT_NAMES = ("scannet", "folder", "tum", "mcap-foxglove", "mcap-ros2")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("synth", help="render a synthetic RGB-D sequence with exact depth and poses",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("out", help="output directory (scannet, folder, tum) or .mcap file (mcap-*)")
    p.add_argument("--format", dest="fmt", default=None,
                   help=f"one of {', '.join(FORMAT_NAMES)} (default: mcap-foxglove for *.mcap, else scannet)")
    p.add_argument("--frames", default="300", help="number of frames (default 300)")
    p.add_argument("--size", default="640x480", help="image size WxH (default 640x480)")
    p.add_argument("--seed", default="0", help="random seed: scene, textures, trajectory, noise (default 0)")
    p.add_argument("--fps", default="30", help="frame rate for timestamps and motion (default 30)")
    p.add_argument("--speed", default=None, help="mean camera speed in m/s (default 0.3)")
    p.add_argument("--turn-rate", default=None, help="mean yaw rate in deg/s (default 20)")
    p.add_argument("--fast-motion", default=None, help="fraction of frames in fast-motion bursts (default 0.1)")
    p.add_argument("--objects", default=None, help="number of cuboids / panels in the room (default 10)")
    p.add_argument("--pure-rotation", action="store_true", help="include a pure-rotation segment")
    p.add_argument("--static", action="store_true", help="include a static segment")
    p.add_argument("--loop", action="store_true", help="end the trajectory where it started")
    p.add_argument("--clean", action="store_true", help="no camera effects (exposure, noise, blur, vignetting)")
    p.add_argument("--textures", default="auto", choices=("auto", "photos", "procedural"),
                   help="texture source (default auto: photos when present, else procedural)")
    p.add_argument("--jpeg-quality", default="90", help="JPEG quality for JPEG-based formats (default 90)")
    p.add_argument("--no-depth", action="store_true", help="do not write depth")
    p.add_argument("--overwrite", "--force", dest="force", action="store_true",
                   help="replace OUT even if it is not an earlier dm-vo synth result (never ., ~ or /)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def _int(name: str, text: str, lo: int, hi: int) -> int:
    try:
        v = int(str(text).strip())
    except ValueError:
        raise DmVoError(f"{name} {text!r}: not an integer; pass a whole number") from None
    if not lo <= v <= hi:
        raise DmVoError(f"{name} {v}: out of range; use {lo}..{hi}")
    return v


def _float(name: str, text: str, lo: float, hi: float) -> float:
    try:
        v = float(str(text).strip())
    except ValueError:
        raise DmVoError(f"{name} {text!r}: not a number") from None
    if not lo <= v <= hi:
        raise DmVoError(f"{name} {v:g}: out of range; use {lo:g}..{hi:g}")
    return v


def parse_size(text: str) -> tuple[int, int]:
    m = re.fullmatch(r"\s*(\d+)\s*[xX*,]\s*(\d+)\s*", str(text))
    if not m:
        raise DmVoError(f"--size {text!r}: expected WxH, e.g. 640x480")
    w, h = int(m.group(1)), int(m.group(2))
    if not (16 <= w <= 4096 and 16 <= h <= 4096):
        raise DmVoError(f"--size {w}x{h}: width and height must be within 16..4096")
    return w, h


def build_options(args: argparse.Namespace) -> dict:
    """Generator options (``dm_vo.synth.make_sequence`` keywords) from the command line."""
    opts: dict = {"fps": _float("--fps", args.fps, 1.0, 1000.0), "textures": args.textures,
                  "pure_rotation": args.pure_rotation, "static": args.static, "loop": args.loop}
    if args.speed is not None:
        opts["speed"] = _float("--speed", args.speed, 0.0, 10.0)
    if args.turn_rate is not None:
        opts["turn_rate"] = _float("--turn-rate", args.turn_rate, 0.0, 720.0)
    if args.fast_motion is not None:
        opts["fast_motion"] = _float("--fast-motion", args.fast_motion, 0.0, 1.0)
    if args.objects is not None:
        opts["n_objects"] = _int("--objects", args.objects, 0, 40)
    if args.clean:
        opts["clean"] = True
    return opts


def run(args: argparse.Namespace) -> int:
    from dm_vo.synth import make_sequence
    from dm_vo.synth.writers import write_sequence

    out = Path(args.out)
    fmt = args.fmt or ("mcap-foxglove" if out.suffix.lower() == ".mcap" else "scannet")
    if fmt not in FORMAT_NAMES:
        raise DmVoError(f"--format {fmt!r}: unknown format; choose one of {', '.join(FORMAT_NAMES)}")
    n = _int("--frames", args.frames, 1, 100000)
    size = parse_size(args.size)
    seed = _int("--seed", args.seed, 0, 2**63 - 1)
    quality = _int("--jpeg-quality", args.jpeg_quality, 1, 100)
    opts = build_options(args)
    from dm_vo.output_guard import check_output
    from dm_vo.synth.writers import WRITERS

    check_output(out, "synth", overwrite=args.force, single_file=WRITERS[fmt].single_file, option="OUT")

    t0 = time.perf_counter()
    seq = make_sequence(n, size=size, seed=seed, **opts)
    from tqdm import tqdm

    bar = tqdm(total=n, desc=f"synth {fmt}", unit="frame", disable=args.quiet, file=sys.stderr, dynamic_ncols=True)
    try:
        write_sequence(seq, out, fmt, depth=not args.no_depth, jpeg_quality=quality, overwrite=True,  # checked above
                       on_frame=lambda f: bar.update(1))
    finally:
        bar.close()
    if not args.quiet:
        print(f"wrote {n} frames {size[0]}x{size[1]} ({fmt}) to {out} in {time.perf_counter() - t0:.1f} s",
              file=sys.stderr)
    return 0


def main(argv: list[str] | None = None) -> int:
    """Run ``synth`` on its own (``python -m apps.cmd_synth ...``), with the CLI's one-line error handling."""
    parser = argparse.ArgumentParser(prog="dm-vo")
    register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["synth", *(sys.argv[1:] if argv is None else argv)])
    from apps.user_errors import report_user_errors

    return report_user_errors("dm-vo synth", lambda: args.func(args))


if __name__ == "__main__":
    sys.exit(main())
