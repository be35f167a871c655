"""Relocalization benchmark: recall at (5 cm, 5 deg) and (25 cm, 2 deg) plus median errors.

Two protocols:
- synthetic: for each seed a rendered sequence; the map holds the even frames (with ground-truth poses; RGB-D map
  from depth and monocular map from triangulation), the queries are the held-out odd frames.
- 7-Scenes: ``../shared/data/kapture/7scenes/microsoft/stairs`` (or ``--sevenscenes PATH``): the map from
  sequences 2 and 3 with ground-truth poses, queries from sequences 1 and 4, metric ground truth.

Usage::

    python -m apps.eval_reloc --synthetic --seeds 0,1,2 [--effects] [--sevenscenes PATH] [--matcher sift] [--json out.json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from dm_vo.errors import DmVoError

THRESHOLDS = ((0.05, 5.0), (0.25, 2.0))  # (metres, degrees)


def pose_errors(T_est: np.ndarray, T_gt: np.ndarray) -> tuple[float, float]:
    """Camera-centre distance (m) and rotation angle (deg) between two camera-to-world poses."""
    from dm_vo.transforms import rotation_angle_deg

    dR = T_est[:3, :3].T @ T_gt[:3, :3]
    return float(np.linalg.norm(T_est[:3, 3] - T_gt[:3, 3])), rotation_angle_deg(dR)


def summarize(errors: list[tuple[float, float] | None], seconds: list[float]) -> dict:
    """Recall over ALL queries (a query not localized counts as a miss); medians over the localized ones."""
    n = len(errors)
    loc = [e for e in errors if e is not None]
    out = {"queries": n, "localized": len(loc), "localized_rate": len(loc) / n if n else 0.0}
    for t, r in THRESHOLDS:
        out[f"recall_{int(t * 100)}cm_{r:g}deg"] = sum(1 for e in loc if e[0] <= t and e[1] <= r) / n if n else 0.0
    out["median_t_cm"] = float(np.median([e[0] for e in loc]) * 100) if loc else None
    out["median_r_deg"] = float(np.median([e[1] for e in loc])) if loc else None
    out["seconds_per_query"] = float(np.mean(seconds)) if seconds else None
    return out


def _localize_all(map_path: Path, queries, matcher, cfg, bar) -> tuple[list, list, list]:
    from dm_vo.mapdb import MapReader
    from dm_vo.reloc.localizer import Localizer

    errors, seconds, reasons = [], [], []
    with MapReader(map_path) as reader:
        loc = Localizer(reader, matcher, cfg)
        for f in queries:
            t0 = time.perf_counter()
            r = loc.localize(f.image, f.intrinsics)
            seconds.append(time.perf_counter() - t0)
            errors.append(pose_errors(r.pose, f.gt_pose) if r.localized else None)
            if not r.localized:
                reasons.append(r.reason)
            bar.update(1)
    return errors, seconds, reasons


def eval_synthetic(seeds: list[int], n_frames: int, size: tuple[int, int], effects: bool, matcher, cfg, workdir: Path) -> dict:
    from tqdm import tqdm

    from dm_vo.mapdb import MapWriter
    from dm_vo.reloc.mapping import build_map
    from dm_vo.synth.generate import generate_sequence

    results: dict[str, dict] = {}
    acc = {"rgbd": ([], []), "mono": ([], [])}
    with tqdm(total=len(seeds) * n_frames, desc="synthetic", unit="query", file=sys.stderr) as bar:
        for seed in seeds:
            frames = generate_sequence(n_frames, size=size, seed=seed, textures="procedural", fps=6,
                                       clean=not effects, motion_blur=0.3 if effects else 0.0)
            for kind in ("rgbd", "mono"):
                mapped = frames[0::2] if kind == "rgbd" else [dataclasses.replace(f, depth=None) for f in frames[0::2]]
                path = workdir / f"synth-{seed}-{kind}.db"
                with MapWriter(path) as w:
                    build_map(mapped, w, matcher)
                e, s, _ = _localize_all(path, frames[1::2], matcher, cfg, bar)
                acc[kind][0].extend(e)
                acc[kind][1].extend(s)
    for kind, (e, s) in acc.items():
        results[kind] = summarize(e, s)
    return results


def eval_sevenscenes(root: Path, matcher, cfg, workdir: Path) -> dict:
    from tqdm import tqdm

    from dm_vo.mapdb import MapWriter
    from dm_vo.reloc.mapping import build_map
    from dm_vo.reloc.sevenscenes import SevenScenesSource

    path = workdir / "7scenes.db"
    with MapWriter(path, meta={"pose_source": "gt"}) as w:
        stats = build_map(SevenScenesSource(root, [2, 3]), w, matcher)
    queries = list(SevenScenesSource(root, [1, 4]))
    with tqdm(total=len(queries), desc="7-Scenes", unit="query", file=sys.stderr) as bar:
        e, s, reasons = _localize_all(path, queries, matcher, cfg, bar)
    out = summarize(e, s)
    out["map_keyframes"] = stats.keyframes
    out["not_localized_reasons"] = reasons
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m apps.eval_reloc", description=__doc__.split("\n\n")[0])
    p.add_argument("--synthetic", action="store_true", help="run the synthetic held-out-frame protocol")
    p.add_argument("--seeds", default="0,1,2", help="synthetic sequence seeds (default 0,1,2)")
    p.add_argument("--frames", type=int, default=24, help="frames per synthetic sequence (half map, half queries)")
    p.add_argument("--size", default="320x240", help="synthetic image size WxH (default 320x240)")
    p.add_argument("--effects", action="store_true", help="synthetic camera effects (noise, exposure, mild blur)")
    p.add_argument("--sevenscenes", nargs="?", const="auto", default=None,
                   help="7-Scenes scene folder (default with no value: ../shared/data/kapture/7scenes/microsoft/stairs)")
    p.add_argument("--matcher", default=None, help="matcher (default: sift)")
    p.add_argument("--json", default=None, help="write the results here as JSON")
    args = p.parse_args(argv)
    from apps.user_errors import report_user_errors

    return report_user_errors("eval_reloc", lambda: _run(args))


def _run(args: argparse.Namespace) -> int:
    from dm_vo.matchers import create_matcher
    from dm_vo.reloc.localizer import LocalizerConfig

    cfg = LocalizerConfig()
    if args.matcher:
        cfg = dataclasses.replace(cfg, matcher=args.matcher)
    matcher = create_matcher(cfg.matcher)
    if not args.synthetic and not args.sevenscenes:
        args.synthetic = True
    results: dict = {"matcher": cfg.matcher, "thresholds": [list(t) for t in THRESHOLDS]}
    with tempfile.TemporaryDirectory(prefix="dmvo-eval-reloc-") as tmp:
        if args.synthetic:
            w, h = (int(v) for v in args.size.lower().split("x"))
            seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
            results["synthetic"] = eval_synthetic(seeds, args.frames, (w, h), args.effects, matcher, cfg, Path(tmp))
            results["synthetic_setup"] = {"seeds": seeds, "frames": args.frames, "size": [w, h], "effects": args.effects}
        if args.sevenscenes:
            root = Path(args.sevenscenes) if args.sevenscenes != "auto" else (
                Path(__file__).resolve().parents[1].parent / "shared" / "data" / "kapture" / "7scenes" / "microsoft" / "stairs")
            if not root.is_dir():
                raise DmVoError(f"{root}: no 7-Scenes data here; pass --sevenscenes PATH")
            results["7scenes"] = eval_sevenscenes(root, matcher, cfg, Path(tmp))
    _print(results)
    if args.json:
        from dm_vo.atomic import write_text_atomic

        write_text_atomic(args.json, json.dumps(results, indent=2) + "\n")
    return 0


def _print(results: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"relocalization ({results['matcher']})")
    for col in ("set", "queries", "localized", "R@5cm,5°", "R@25cm,2°", "median t (cm)", "median R (°)", "s/query"):
        table.add_column(col)
    rows = [(f"synthetic {k}", v) for k, v in results.get("synthetic", {}).items()]
    if "7scenes" in results:
        rows.append(("7-Scenes stairs", results["7scenes"]))
    fmt = lambda v, spec: "-" if v is None else format(v, spec)  # noqa: E731
    for name, r in rows:
        table.add_row(name, str(r["queries"]), str(r["localized"]), fmt(r["recall_5cm_5deg"], ".3f"),
                      fmt(r["recall_25cm_2deg"], ".3f"), fmt(r["median_t_cm"], ".2f"), fmt(r["median_r_deg"], ".2f"),
                      fmt(r["seconds_per_query"], ".3f"))
    Console(width=120).print(table)


if __name__ == "__main__":
    sys.exit(main())
