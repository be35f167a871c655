"""``dm-vo relocalize --map map.db QUERY...``: where was each query image taken, in the map frame?

stdout: one TUM line ``t tx ty tz qx qy qz qw`` (camera-to-world) per localized query, or with ``--json`` one JSON
object per query (JSON Lines: pose, inliers, confidence, keyframe, reason). stderr: a summary line per query.
Exit code 0 when every query is localized, 2 when any is not (its JSON says why), 1 on bad input.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import cv2

from apps.arg_types import positive_int
from dm_vo.errors import DmVoError

IMAGE_EXTS = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".ppm", ".pgm"}


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "relocalize",
        help="localize query images against a map.db",
        description="Localize one or many query images (files or folders) against a map built by 'dm-vo map' or "
        "'dm-vo run'. Prints camera-to-world poses in the map frame.",
    )
    p.add_argument("queries", nargs="+", metavar="QUERY", help="query image(s) or folder(s) of images")
    p.add_argument("--map", required=True, dest="map_path", help="map.db to localize against")
    p.add_argument("--intrinsics", default=None,
                   help="query camera fx,fy,cx,cy[,k1,k2,p1,p2[,k3]] in pixels of the query image (default: the map's camera)")
    p.add_argument("--json", action="store_true", help="print one JSON object per query instead of TUM lines")
    p.add_argument("--matcher", default=None, help="matcher used to verify candidates: auto (default: DeepMatcher "
                   "where it is fast and validated, else sift; stderr says which and why), sift, deepmatcher, ...")
    p.add_argument("--top-k", type=positive_int, default=None, help="keyframes verified per query (default 5)")
    p.add_argument("--config", default=None, help="YAML file of relocalization options (LocalizerConfig fields)")
    p.set_defaults(func=run)


def parse_intrinsics(text: str, width: int, height: int):
    from dm_vo.types import Intrinsics

    try:
        vals = [float(v) for v in text.replace(" ", "").split(",") if v]
    except ValueError:
        raise DmVoError(f"--intrinsics {text}: expected numbers fx,fy,cx,cy[,k1,k2,p1,p2[,k3]]") from None
    if len(vals) not in (4, 8, 9):
        raise DmVoError(f"--intrinsics {text}: expected 4 values fx,fy,cx,cy (or 8/9 with distortion), got {len(vals)}")
    dist = tuple(vals[4:]) if len(vals) > 4 and any(vals[4:]) else None
    return Intrinsics(vals[0], vals[1], vals[2], vals[3], width, height, dist)


def expand_queries(items: list[str]) -> list[Path]:
    out: list[Path] = []
    for item in items:
        p = Path(item)
        if p.is_dir():
            files = sorted(f for f in p.iterdir() if f.suffix.lower() in IMAGE_EXTS and f.is_file())
            colour = [f for f in files if ".color." in f.name]  # 7-Scenes: frame-N.color.png beside depth
            files = colour or [f for f in files if "depth" not in f.name.lower()]
            if not files:
                raise DmVoError(f"{p}: folder holds no images ({', '.join(sorted(IMAGE_EXTS))}); check the path")
            out += files
        elif p.is_file():
            out.append(p)
        else:
            raise DmVoError(f"{p}: no such image or folder; check the path")
    return out


def query_timestamp(path: Path, index: int) -> float:
    """TUM-style file names are timestamps (``1311868164.363181.png``); otherwise the query's index."""
    try:
        return float(path.stem)
    except ValueError:
        return float(index)


def _load_query(path: Path, intrinsics: str | None):
    """Query image (refused above 100 MPix from its header, downscaled above DEFAULT_MAX_IMAGE_SIDE with its
    --intrinsics) and its intrinsics, or None for the map camera's."""
    from dm_vo.frame_checks import DEFAULT_MAX_IMAGE_SIDE, check_image_pixels, downscale_image
    from dm_vo.sources.files import image_header_size

    try:
        size = image_header_size(path)
    except DmVoError:
        size = None  # not a PNG/JPEG/BMP header: imread decides
    if size is not None:
        check_image_pixels(*size, str(path))
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise DmVoError(f"{path}: not a readable image; pass PNG/JPEG files")
    h, w = image.shape[:2]
    check_image_pixels(w, h, str(path))
    K = parse_intrinsics(intrinsics, w, h) if intrinsics else None
    small, K = downscale_image(image, K, DEFAULT_MAX_IMAGE_SIDE)
    if small is not image:
        print(f"{path}: warning: downscaled from {w}x{h} to {small.shape[1]}x{small.shape[0]} "
              f"(long side {DEFAULT_MAX_IMAGE_SIDE})", file=sys.stderr, flush=True)
    return small, K


def run(args: argparse.Namespace) -> int:
    import dataclasses

    from dm_vo.mapdb import MapReader
    from dm_vo.matchers import create_matcher
    from dm_vo.matchers.auto import choose_matcher
    from dm_vo.config_merge import load_config_file
    from dm_vo.reloc.localizer import Localizer, LocalizerConfig
    from dm_vo.trajectory_io import format_tum_line

    # a relocalization options file, or a whole dm-vo config (its relocalization: section)
    cfg = load_config_file(LocalizerConfig(), args.config, section="relocalization", what="relocalization option")
    if args.top_k is not None:
        if args.top_k < 1:
            raise DmVoError(f"--top-k {args.top_k}: must be >= 1")
        cfg = dataclasses.replace(cfg, top_k=args.top_k)
    if args.matcher:
        cfg = dataclasses.replace(cfg, matcher=args.matcher)
    queries = expand_queries(args.queries)
    with MapReader(args.map_path) as reader:
        if len(reader) == 0:
            raise DmVoError(f"{args.map_path}: map has no keyframes; build it with 'dm-vo map' or 'dm-vo run'")
        choice = choose_matcher(cfg.matcher)
        localizer = Localizer(reader, create_matcher(choice.name, **choice.options), cfg)
        announce = choice.line()  # on stderr (stdout carries only poses), before the first query's result
        all_ok = True
        for i, q in enumerate(queries):
            image, K = _load_query(q, args.intrinsics)
            res = localizer.localize(image, K)
            t = query_timestamp(q, i)
            tum = format_tum_line(t, res.pose) if res.pose is not None else None
            all_ok &= res.localized
            if announce:
                print(announce, file=sys.stderr, flush=True)
                announce = ""
            if args.json:
                print(json.dumps({"query": str(q), "timestamp": t, **res.to_json(), "tum": tum,
                                  "matcher": choice.name}), flush=True)
            elif tum is not None:
                print(tum, flush=True)
            if res.localized:
                msg = (f"localized on keyframe {res.keyframe_id}: {res.inliers} inliers ({res.inlier_ratio:.0%}), "
                       f"{res.reproj_error_px:.2f} px rms, confidence {res.confidence:.2f}")
            else:
                msg = f"NOT localized: {res.reason}"
            print(f"{q}: {msg}", file=sys.stderr, flush=True)
            for warning in res.warnings:
                print(f"{q}: warning: {warning}", file=sys.stderr, flush=True)
    return 0 if all_ok else 2
