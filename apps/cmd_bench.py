"""``dm-vo bench matcher|vo [ARGS...]``: run a benchmark script (``apps/bench_matcher.py``, ``apps/bench_vo.py``)."""

from __future__ import annotations

import argparse
import importlib

BENCHES = {"matcher": "apps.bench_matcher", "vo": "apps.bench_vo"}


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="benchmarks: matcher speed vs LoFTR, VO loop breakdown and memory")
    p.add_argument("which", choices=sorted(BENCHES), help="which benchmark to run")
    p.add_argument("args", nargs=argparse.REMAINDER, help="arguments passed to the benchmark (see its --help)")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    return int(importlib.import_module(BENCHES[args.which]).main(args.args) or 0)
