"""``dm-vo map SOURCE... --out map.db --poses gt``: a relocalization map from an already-posed sequence.

Sources: a 7-Scenes sequence or scene folder (read by ``dm_vo.sources.sevenscenes``), or anything
``dm_vo.sources.open_source`` reads (ScanNet export, TUM RGB-D, image folders, MCAP, our synthetic formats).
``--poses gt`` takes each frame's ground-truth pose; ``--poses FILE`` takes poses from a TUM trajectory, associated
by timestamp. RGB-D frames store their depth; monocular frames get triangulated sparse depth.
"""

from __future__ import annotations

import argparse
import itertools
import sys
from pathlib import Path
from typing import Iterator

import numpy as np

from apps.arg_types import non_negative_float, positive_int
from dm_vo.errors import DmVoError
from dm_vo.types import Frame


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "map",
        help="build a relocalization map (map.db) from a posed sequence",
        description="Build map.db from a sequence with known poses (ground truth or a TUM trajectory), "
        "for 'dm-vo relocalize'.",
    )
    p.add_argument("source", nargs="+", help="sequence(s): 7-Scenes seq/scene folder, ScanNet export, TUM folder, image folder, MCAP")
    p.add_argument("--out", required=True, help="map file to write (map.db); an earlier dm-vo map there is replaced")
    p.add_argument("--poses", default="gt", help="'gt' (the source's ground truth, default) or a TUM trajectory file")
    p.add_argument("--every", type=positive_int, default=1, help="keep every N-th posed frame as a keyframe (default 1)")
    p.add_argument("--matcher", default=None, help="matcher for triangulating monocular maps: auto (default: "
                   "DeepMatcher where it is fast and validated, else sift; stderr says which and why), sift, deepmatcher, ...")
    p.add_argument("--sequences", default=None, help="7-Scenes scene folder: sequence numbers to use, e.g. 2,3")
    p.add_argument("--intrinsics", default=None, help="camera fx,fy,cx,cy[,k1..] or a file, for sources without calibration")
    p.add_argument("--max-frames", type=positive_int, default=None, help="read at most this many frames per source")
    p.add_argument("--max-dt", type=non_negative_float, default=0.02, help="--poses FILE: max timestamp difference in s (default 0.02)")
    p.add_argument("--overwrite", action="store_true", help="replace --out even if it is not a dm-vo map")
    p.set_defaults(func=run)


def _tum_pose_lookup(path: str, max_dt: float):
    from dm_vo.trajectory_io import read_tum

    traj = read_tum(path)
    order = np.argsort(traj.timestamps)
    ts, poses = traj.timestamps[order], traj.poses[order]

    def pose_of(frame: Frame) -> np.ndarray | None:
        k = int(np.searchsorted(ts, frame.timestamp))
        best = min((i for i in (k - 1, k) if 0 <= i < len(ts)), key=lambda i: abs(ts[i] - frame.timestamp))
        return poses[best] if abs(ts[best] - frame.timestamp) <= max_dt else None

    return pose_of


def is_dm_vo_map(path: Path) -> bool:
    """``path`` is a map.db we wrote (so replacing it loses nothing of the user's)."""
    from dm_vo.mapdb import MapReader

    try:
        MapReader(path).close()
    except DmVoError:
        return False
    return True


def _frames(sources, max_frames: int | None) -> Iterator[Frame]:
    from dm_vo.frame_checks import DEFAULT_MAX_IMAGE_SIDE, FrameSizeGuard

    for src in sources:
        # Frames above DEFAULT_MAX_IMAGE_SIDE are downscaled with their intrinsics and depth (as in 'dm-vo run').
        guard = FrameSizeGuard(DEFAULT_MAX_IMAGE_SIDE, str(getattr(src, "path", "") or "source"),
                               lambda m: print(f"dm-vo map: warning: {m}", file=sys.stderr))
        yield from (guard(f) for f in itertools.islice(iter(src), max_frames))


def run(args: argparse.Namespace) -> int:
    from dm_vo.mapdb import MapWriter
    from dm_vo.matchers import create_matcher
    from dm_vo.matchers.auto import choose_matcher
    from dm_vo.reloc.localizer import LocalizerConfig
    from dm_vo.reloc.mapping import MappingConfig, build_map
    from dm_vo.sources.posed import open_posed_source

    from dm_vo.output_guard import check_output

    inputs = [*args.source, *([args.poses] if args.poses != "gt" else [])]
    out = check_output(args.out, "map", inputs=inputs, overwrite=args.overwrite, single_file=True,
                       is_ours=is_dm_vo_map)
    sequences = None
    if args.sequences:
        try:
            sequences = [int(s) for s in args.sequences.split(",") if s.strip()]
        except ValueError:
            raise DmVoError(f"--sequences {args.sequences}: expected numbers like 2,3") from None
    sources = [open_posed_source(s, sequences, args.intrinsics) for s in args.source]
    if args.poses == "gt":
        for s, src in zip(args.source, sources):
            if not getattr(src, "has_ground_truth", True):
                raise DmVoError(f"{s}: this source has no ground-truth poses; pass --poses TRAJECTORY.txt (TUM format)")
        pose_of = None
    else:
        pose_of = _tum_pose_lookup(args.poses, args.max_dt)
    choice = choose_matcher(args.matcher or LocalizerConfig().matcher)
    print(choice.line(), file=sys.stderr, flush=True)
    matcher = create_matcher(choice.name, **choice.options)
    total = sum((src.length_hint() or 0) for src in sources) or None
    if args.max_frames and total:
        total = min(total, args.max_frames * len(sources))

    from tqdm import tqdm

    with tqdm(total=total, desc="dm-vo map", unit="frame", file=sys.stderr, disable=None) as bar:
        with MapWriter(out, meta={"pose_source": "gt" if args.poses == "gt" else f"tum:{args.poses}",
                                  "source": ";".join(str(Path(s).resolve()) for s in args.source)}) as writer:
            stats = build_map(_frames(sources, args.max_frames), writer, matcher, MappingConfig(every=args.every),
                              pose_of=pose_of, progress=lambda: bar.update(1))
    kind = "with depth" if stats.with_depth == stats.keyframes else f"{stats.with_depth} with depth, {stats.points} triangulated points"
    skipped = f", {stats.skipped_no_pose} frames without a pose skipped" if stats.skipped_no_pose else ""
    print(f"{out}: {stats.keyframes} keyframes ({kind}){skipped}")
    return 0
