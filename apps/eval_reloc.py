"""Relocalization benchmark: precision and recall of "localized", before and after the answer checks, same run.

Every protocol answers held-out queries (with ground truth) and adversarial ones built from them (mirrored
keyframes and queries, focal x3.5 and x1.5, other scenes, noise) with two configurations: ``before`` (the bare PnP
decision, ``verify: false``) and ``after`` (the default, checked answers). Logic: ``dm_vo/reloc/benchmark.py``.
- synthetic: for each seed a rendered sequence; the map holds the even frames (RGB-D map from depth, monocular map
  from triangulation), queries are the odd frames; other scenes are frames of seed + 100.
- TUM fr1 xyz (``--tum [PATH]``): RGB-D map from the first half (every 6th frame), queries every 6th frame of the
  second half; other scenes: TUM fr2 desk and fr3 office frames.
- 7-Scenes (``--sevenscenes [PATH]``): stairs, map from sequences 2 and 3, queries from 1 and 4.

Usage::

    python -m apps.eval_reloc [--synthetic --seeds 0,1,2 [--effects]] [--tum [PATH]] [--sevenscenes [PATH]] [--json out.json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
from pathlib import Path

from dm_vo.errors import DmVoError

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
# other scenes of the TUM protocol: (name, folder under DATA, intrinsics or None, every n-th frame)
TUM_OTHER_SCENES = (("fr2desk", "tum_fr2_desk", None, 5), ("fr3office", "tum_fr3_office", "535.4,539.2,320.1,247.6", 4))


def main(argv: list[str] | None = None) -> int:
    from apps.user_errors import OneLineArgumentParser  # usage errors on one line

    p = OneLineArgumentParser(prog="python -m apps.eval_reloc", description=__doc__.split("\n\n")[0])
    p.add_argument("--synthetic", action="store_true", help="run the synthetic held-out-frame protocol")
    p.add_argument("--seeds", default="0,1,2", help="synthetic sequence seeds (default 0,1,2)")
    p.add_argument("--frames", type=int, default=24, help="frames per synthetic sequence (half map, half queries)")
    p.add_argument("--size", default="320x240", help="synthetic image size WxH (default 320x240)")
    p.add_argument("--effects", action="store_true", help="synthetic camera effects (noise, exposure, mild blur)")
    p.add_argument("--sevenscenes", nargs="?", const="auto", default=None,
                   help="7-Scenes scene folder (default with no value: ../shared/data/kapture/7scenes/microsoft/stairs)")
    p.add_argument("--tum", nargs="?", const="auto", default=None,
                   help="TUM RGB-D folder with depth and ground truth (default with no value: ../shared/data/tum_fr1_xyz)")
    p.add_argument("--matcher", default=None, help="matcher (default: sift)")
    p.add_argument("--json", default=None, help="write the results here as JSON")
    args = p.parse_args(argv)
    from apps.user_errors import report_user_errors

    return report_user_errors("eval_reloc", lambda: _run(args))


def _data_path(value: str, default: Path, flag: str) -> Path:
    root = Path(value) if value != "auto" else default
    if not root.is_dir():
        raise DmVoError(f"{root}: no data here; pass {flag} PATH")
    return root


def _run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from dm_vo.matchers import create_matcher
    from dm_vo.reloc.benchmark import CORRECT, sevenscenes_protocol, summarize, synthetic_protocol, tum_protocol
    from dm_vo.reloc.localizer import LocalizerConfig

    after = LocalizerConfig()
    if args.matcher:
        after = dataclasses.replace(after, matcher=args.matcher)
    configs = {"before": dataclasses.replace(after, verify=False), "after": after}
    matcher = create_matcher(after.matcher)
    if not args.synthetic and not args.sevenscenes and not args.tum:
        args.synthetic = True
    answers: dict = {}
    with tempfile.TemporaryDirectory(prefix="dmvo-eval-reloc-") as tmp, \
            tqdm(total=0, desc="queries", unit="query", file=sys.stderr) as bar:
        def progress(added: int) -> None:  # a protocol's query count first, then 0 per query answered
            if added:
                bar.total += added
                bar.refresh()
            else:
                bar.update(1)

        work = Path(tmp)
        if args.synthetic:
            w, h = (int(v) for v in args.size.lower().split("x"))
            seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
            answers.update(synthetic_protocol(seeds, args.frames, (w, h), args.effects, matcher, configs, work, progress))
        if args.tum:
            others = [(name, DATA / folder, intr, step) for name, folder, intr, step in TUM_OTHER_SCENES
                      if (DATA / folder).is_dir()]
            root = _data_path(args.tum, DATA / "tum_fr1_xyz", "--tum")
            answers.update(tum_protocol(root, matcher, configs, work, others, progress))
        if args.sevenscenes:
            root = _data_path(args.sevenscenes, DATA / "kapture" / "7scenes" / "microsoft" / "stairs", "--sevenscenes")
            answers.update(sevenscenes_protocol(root, matcher, configs, work, progress))
    results: dict = {"matcher": after.matcher, "correct_within": list(CORRECT), "protocols": {}}
    for proto, per_cfg in answers.items():
        results["protocols"][proto] = {cfg: summarize(a) for cfg, a in per_cfg.items()}
    everything = {cfg: [a for per_cfg in answers.values() for a in per_cfg[cfg]] for cfg in configs}
    results["all"] = {cfg: summarize(a) for cfg, a in everything.items()}
    if args.synthetic:
        results["synthetic_setup"] = {"seeds": args.seeds, "frames": args.frames, "size": args.size, "effects": args.effects}
    _print(results)
    if args.json:
        from dm_vo.atomic import write_text_atomic

        write_text_atomic(args.json, json.dumps(results, indent=2) + "\n")
    return 0


def _print(results: dict) -> None:
    from apps.text_table import markdown_table

    fmt = lambda v, spec: "-" if v is None else format(v, spec)  # noqa: E731
    columns = ("set", "queries", "loc. before", "wrong before", "prec. before", "recall before", "loc. after",
               "wrong after", "prec. after", "recall after", "R@5cm after", "median t cm", "s/query")
    blocks = [(p, r) for p, r in results["protocols"].items()] + [("all protocols", results["all"])]
    for proto, per_cfg in blocks:
        b, a = per_cfg["before"]["sets"], per_cfg["after"]["sets"]
        rows = []
        for name in a:
            rb, ra = b[name], a[name]
            rows.append((name, ra["queries"], rb["localized"], rb["wrong"], fmt(rb["precision"], ".3f"),
                         fmt(rb["recall"], ".3f"), ra["localized"], ra["wrong"], fmt(ra["precision"], ".3f"),
                         fmt(ra["recall"], ".3f"), fmt(ra["recall_fine"], ".3f"), fmt(ra["median_t_cm"], ".2f"),
                         fmt(ra["seconds_per_query"], ".2f")))
        title = f"{proto} ({results['matcher']}); correct = within 25 cm and 5 deg"
        print(markdown_table(columns, rows, title, left=("set",)) + "\n")
    bins = ", ".join(f"[{c['confidence'][0]:g},{c['confidence'][1]:g}): {c['localized']} localized, precision "
                     f"{fmt(c['precision'], '.3f')}" for c in results["all"]["after"]["confidence_bins"])
    print(f"after, by confidence: {bins}")


if __name__ == "__main__":
    sys.exit(main())
