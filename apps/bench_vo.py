"""VO loop benchmark: per-frame time breakdown (decode, matcher, geometry, graph, local_ba and tracking_icp when
enabled, rerun, map, other) and RSS vs length.

Runs the real ``run_sequence`` (map.db, recording, trajectory, the matcher and options ``dm-vo run`` uses) on a
cheap synthetic RGB-D source (``dm_vo.synth.plane_source.PlaneSource``: a textured plane seen by a camera moving on
a closed loop, rendered by one ``warpPerspective`` per frame), so decode cost is small and the sequence can be
arbitrarily long; ``summary.json``'s time breakdown gives the parts. Current and
peak RSS and the keyframe count are sampled as frames are pulled; the report gives the RSS slope in MB per 1000
frames (least squares over the checkpoints after the first quarter, i.e. after warm-up) and, since the keyframe
graph and map grow with the keyframes by design, also in MB per 100 keyframes, plus the bytes the per-frame
trajectory takes. By default the run is made twice, with and without the recording, each in a fresh process so
the peak RSS of one does not hide the other's. ``--source PATH`` runs the first ``--frames`` frames of a real
sequence instead (e.g. TUM fr1 xyz at 640x480 with ``--matcher deepmatcher``). After the run, one pair
``match()`` on the first two frames is timed in the same process, warm, and the report gives the VO matcher
seconds per frame against it (each frame costs one extraction and one matching; keyframe edges, fallbacks and
relocalization add more).

    python -m apps.cli bench vo --frames 3000 --size 320x240 --json bench_vo.json
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable, Iterable, Iterator

import numpy as np

from apps.process_memory import limit_malloc_arenas
from dm_vo.errors import DmVoError
from dm_vo.frame_records import RECORD_DTYPE
from dm_vo.synth.plane_source import PlaneSource
from dm_vo.tracking.results import FrameObserver, FrameResult, FrontendReport
from dm_vo.types import Frame


class SampledSource:
    """The first ``n_frames`` frames of ``source``, sampling current and peak RSS and the keyframe count so far
    (``keyframe_count``) every ``every`` frames and at the last one; its first two images are kept for the
    pair-match timing."""

    def __init__(self, source: Iterable[Frame], n_frames: int, every: int = 250,
                 keyframe_count: Callable[[], int] = lambda: 0, path: str | None = None):
        self.source = source
        self.path = path or str(getattr(source, "path", "") or "frames")
        hint = source.length_hint() if hasattr(source, "length_hint") else None
        self.n = int(n_frames) if not hint else min(int(n_frames), int(hint))
        self.every = max(1, int(every))
        self.keyframe_count = keyframe_count
        self.rss_samples: list[tuple[int, float]] = []  # (frame, peak RSS MB)
        self.checkpoints: list[dict] = []  # frame, current and peak RSS, keyframes so far
        self.first_images: list[np.ndarray] = []
        self.size: tuple[int, int] | None = None

    def length_hint(self) -> int:
        return self.n

    def __iter__(self) -> Iterator[Frame]:
        for i, frame in enumerate(self.source):
            if i >= self.n:
                break
            if len(self.first_images) < 2:
                self.first_images.append(frame.image)
                self.size = (frame.image.shape[1], frame.image.shape[0])
            if i % self.every == 0 or i == self.n - 1:
                self.rss_samples.append((i, peak_rss_mb()))
                self.checkpoints.append({"frame": i, "rss_mb": current_rss_mb(), "peak_rss_mb": peak_rss_mb(),
                                         "keyframes": int(self.keyframe_count())})
            yield frame


class _Watch(FrameObserver):
    """Keyframes made so far (for the RSS checkpoints) and the frontend's final report."""

    def __init__(self) -> None:
        self.keyframes = 0
        self.report: FrontendReport | None = None

    def on_frame(self, frame: Frame, result: FrameResult) -> None:
        self.keyframes += len(result.keyframes)

    def on_finish(self, report: FrontendReport) -> None:
        self.report = report


def pair_match_seconds(matcher, image0: np.ndarray, image1: np.ndarray, repeats: int = 3) -> float:
    """Median wall time of one ``matcher.match(image0, image1)`` (both extractions and the matching)."""
    times = []
    for _ in range(max(1, repeats)):
        t = time.perf_counter()
        matcher.match(image0, image1)
        times.append(time.perf_counter() - t)
    return float(np.median(times))


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: kilobytes


def current_rss_mb() -> float:
    """Resident set size now (Linux /proc; falls back to the peak elsewhere)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, ValueError, IndexError):
        return peak_rss_mb()


def rss_slopes(checkpoints: list[dict], key: str = "rss_mb") -> dict:
    """Least-squares RSS slope after warm-up (checkpoints from the first quarter of the run on):
    MB per 1000 frames and MB per 100 keyframes (None where there is too little spread to fit)."""
    if not checkpoints:
        return {"mb_per_1000_frames": None, "mb_per_100_keyframes": None, "from_frame": None}
    last = checkpoints[-1]["frame"]
    pts = [c for c in checkpoints if c["frame"] >= last / 4] or checkpoints
    y = np.array([c[key] for c in pts], np.float64)

    def slope(x: np.ndarray) -> float | None:
        if len(x) < 2 or np.ptp(x) == 0:
            return None
        return float(np.polyfit(x, y, 1)[0])

    f = slope(np.array([c["frame"] for c in pts], np.float64))
    k = slope(np.array([c["keyframes"] for c in pts], np.float64))
    return {"mb_per_1000_frames": None if f is None else 1000 * f, "mb_per_100_keyframes": None if k is None else 100 * k,
            "from_frame": pts[0]["frame"]}


def parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise DmVoError(f"--size {text}: expected WIDTHxHEIGHT, e.g. 320x240") from None
    if w < 64 or h < 48:
        raise DmVoError(f"--size {text}: too small; use at least 64x48")
    return w, h


PARTS = ["decode", "matcher", "geometry", "graph", "rerun", "map", "other"]


def effective_matcher_options(cfg) -> dict:
    """The options run_sequence gives the matcher: VO's defaults for it, then the config's."""
    from dm_vo.matchers.auto import choose_matcher
    from dm_vo.vo_runner import VO_MATCHER_DEFAULTS

    return {**VO_MATCHER_DEFAULTS.get(choose_matcher(cfg.matcher).name, {}), **cfg.matcher_options}


def run_once(frames: int, size: tuple[int, int], cfg, progress: bool = True, every: int = 250, out: str | None = None,
             source: str | None = None, intrinsics: str | None = None, pair_repeats: int = 3) -> dict:
    """One ``run_sequence`` over the plane source (or the real sequence ``source``); the measurements as a dict,
    with the VO matcher time per frame against one pair ``match()`` timed in the same process."""
    from dm_vo.vo_runner import run_sequence, vo_matcher

    if source is None:
        base = PlaneSource(frames, size)
    else:
        from dm_vo.sources import open_source

        base = open_source(source, intrinsics=intrinsics) if intrinsics else open_source(source)
    watch = _Watch()
    src = SampledSource(base, frames, every, lambda: watch.keyframes, None if source is None else str(source))
    matcher = vo_matcher(None, cfg)
    with tempfile.TemporaryDirectory() as tmp:
        out_dir = Path(out) if out else Path(tmp) / "run"
        rss0 = peak_rss_mb()
        t0 = time.perf_counter()
        s = run_sequence(src, out_dir, matcher=matcher, config=cfg, progress=progress, observers=[watch])
        wall = time.perf_counter() - t0
        rrd = out_dir / "recording.rrd"
        rrd_mb = rrd.stat().st_size / 2**20 if rrd.is_file() else None
    report = watch.report
    size = src.size or size
    pair = tuple(src.first_images) if len(src.first_images) == 2 else None
    pair_s = pair_match_seconds(matcher, *pair, repeats=pair_repeats) if pair and pair_repeats > 0 else None
    sec = dict(s["seconds"])
    n = s["frames"]
    loop = sec["total"]
    parts = PARTS[:4] + [k for k in ("local_ba", "tracking_icp") if k in sec] + PARTS[4:]  # timed when enabled
    breakdown = {k: {"ms_per_frame": 1000 * sec[k] / n, "percent": 100 * sec[k] / loop} for k in parts}
    cps = src.checkpoints
    sift = getattr(matcher, "_sift", None)
    return {
        "frames": n, "size": f"{size[0]}x{size[1]}", "matcher": s["matcher"],
        "matcher_options": effective_matcher_options(cfg),
        "sift_contrast_threshold": None if sift is None else float(sift.getContrastThreshold()),
        "tracked": s["tracked_frames"], "keyframes": s["keyframes"], "tracking_losses": s["tracking_losses"],
        "fps": s["fps"], "wall_s": wall, "breakdown": breakdown,
        "non_matcher_percent": 100 * (loop - sec["matcher"]) / loop,
        "non_matcher_ms_per_frame": 1000 * (loop - sec["matcher"]) / n,
        "peak_rss_mb": src.rss_samples, "max_rss_mb": peak_rss_mb(), "rss_before_mb": rss0, "rss_checkpoints": cps,
        "rss_slope": {"current": rss_slopes(cps, "rss_mb"), "peak": rss_slopes(cps, "peak_rss_mb")},
        "trajectory": {"records": len(report.trajectory.poses), "bytes": report.record_bytes,
                       "bytes_per_frame": RECORD_DTYPE.itemsize},
        "keyframe_reuses": s.get("keyframe_reuses", 0),
        "graph_factors": int(report.graph._all.size()) if hasattr(report.graph, "_all") else None,
        "rerun": bool(cfg.rerun.enabled), "recording_mb": rrd_mb,
        "ate_rmse_m": (s["ate"] or {}).get("rmse"),
        "source": src.path, "matcher_choice": s.get("matcher_choice"), "matcher_info": s.get("matcher_info"),
        "matcher_s_per_frame": sec["matcher"] / n, "pair_match_s": pair_s,
        "matcher_per_frame_vs_pair": None if not pair_s else sec["matcher"] / n / pair_s,
    }


def print_run(r: dict) -> None:
    print(f"VO loop over {r['frames']} frames of {r.get('source', 'synthetic-plane')} ({r['size']}, matcher {r['matcher']} "
          f"{r['matcher_options']}), recording "
          f"{'on' if r['rerun'] else 'off'}: {r['fps']:.1f} fps, {r['keyframes']} keyframes, {r['tracking_losses']} "
          f"tracking losses, ATE {r['ate_rmse_m']}")
    for k, b in r["breakdown"].items():
        print(f"  {k:9s} {b['ms_per_frame']:8.2f} ms/frame  {b['percent']:5.1f} %")
    print(f"  everything but the matcher: {r['non_matcher_percent']:.1f} % of the loop "
          f"({r['non_matcher_ms_per_frame']:.1f} ms/frame)")
    tr = r["trajectory"]
    print(f"  trajectory kept: {tr['records']} frames, {tr['bytes'] / 1e6:.2f} MB ({tr['bytes_per_frame']:.0f} B/frame); "
          f"graph {r['graph_factors']} factors; recording {r['recording_mb'] if r['recording_mb'] is None else round(r['recording_mb'], 1)} MB")
    if r.get("pair_match_s"):
        print(f"  matcher {r['matcher_s_per_frame']:.3f} s per frame in VO, one pair match() {r['pair_match_s']:.3f} s: "
              f"{r['matcher_per_frame_vs_pair']:.2f}x")
    print(f"  peak RSS {r['max_rss_mb']:.1f} MB")
    print(f"  {'frame':>6s} {'keyframes':>9s} {'RSS MB':>8s} {'peak MB':>8s}")
    for c in r["rss_checkpoints"]:
        print(f"  {c['frame']:6d} {c['keyframes']:9d} {c['rss_mb']:8.1f} {c['peak_rss_mb']:8.1f}")
    for name, sl in r["rss_slope"].items():
        f, k = sl["mb_per_1000_frames"], sl["mb_per_100_keyframes"]
        print(f"  {name} RSS slope from frame {sl['from_frame']}: "
              f"{'n/a' if f is None else f'{f:+.1f}'} MB per 1000 frames, {'n/a' if k is None else f'{k:+.1f}'} MB per 100 keyframes")


def _child(argv: list[str], mode: str) -> dict:
    """Run one mode in a fresh interpreter (its own peak RSS) and read its JSON back."""
    with tempfile.TemporaryDirectory() as tmp:
        js = Path(tmp) / "r.json"
        cmd = [sys.executable, "-m", "apps.bench_vo", *argv, "--rerun", mode, "--json", str(js), "--quiet"]
        proc = subprocess.run(cmd, cwd=Path(__file__).resolve().parents[1])
        if proc.returncode != 0 or not js.is_file():
            raise DmVoError(f"bench vo: the '--rerun {mode}' run failed (exit {proc.returncode}); run it alone to see why")
        return json.loads(js.read_text())["runs"][0]


def main(argv: list[str] | None = None) -> int:
    from apps.user_errors import OneLineArgumentParser  # usage errors on one line

    p = OneLineArgumentParser(prog="dm-vo bench vo", description=__doc__.split("\n\n")[0])
    p.add_argument("--frames", type=int, default=3000)
    p.add_argument("--size", default="320x240", help="plane image size (ignored with --source)")
    p.add_argument("--source", default=None,
                   help="run on the first --frames frames of this real sequence instead of the synthetic plane")
    p.add_argument("--intrinsics", default=None, help="with --source: 'fx,fy,cx,cy[,k1..]' or a calibration file")
    p.add_argument("--pair-repeats", type=int, default=3,
                   help="times one pair match() is timed after the run, for the matcher per frame / pair ratio (0: off)")
    p.add_argument("--matcher", default=None, help="matcher (default: the VO config's)")
    p.add_argument("--config", default=None, help="VO config YAML")
    p.add_argument("--rerun", choices=["both", "on", "off"], default="both",
                   help="recording on, off, or both (two runs, each in its own process; default)")
    p.add_argument("--no-rerun", action="store_true", help="same as --rerun off")
    p.add_argument("--out", default=None, help="keep the run outputs here (default: a temporary directory)")
    p.add_argument("--json", default=None, help="write the results as JSON")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--every", type=int, default=250, help="RSS checkpoint every N frames")
    p.add_argument("--quiet", action="store_true", help="no report on stdout (with --json)")
    raw = list(sys.argv[1:] if argv is None else argv)
    args = p.parse_args(raw)
    from dm_vo.vo_runner import load_vo_config

    mode = "off" if args.no_rerun else args.rerun
    size = parse_size(args.size)
    if args.frames < 1:
        raise DmVoError(f"--frames {args.frames}: need at least 1 frame")
    if args.out:
        from dm_vo.output_guard import check_output

        check_output(args.out, "run", inputs=[args.source] if args.source else [])
    if mode == "both":
        if args.out:
            raise DmVoError("--out: keeps one run's outputs; combine it with --rerun on or --rerun off")
        child_argv, skip = [], False
        for a in raw:  # the parent's arguments minus the ones it sets itself
            if skip:
                skip = False
            elif a in ("--json", "--rerun"):
                skip = True
            elif not a.startswith(("--json=", "--rerun=")) and a != "--no-rerun":
                child_argv.append(a)
        runs = [_child(child_argv, m) for m in ("on", "off")]
    else:
        over: dict = {}
        if args.matcher:
            over["matcher"] = args.matcher
        over["rerun"] = {"enabled": mode == "on"}
        cfg = load_vo_config(args.config, over, "command line")
        limit_malloc_arenas()  # as dm-vo run does (MALLOC_ARENA_MAX in the environment overrides)
        runs = [run_once(args.frames, size, cfg, not args.no_progress, args.every, args.out, args.source,
                         args.intrinsics, args.pair_repeats)]
    if not args.quiet:
        for r in runs:
            print_run(r)
    result = {"runs": runs}
    if len(runs) == 2:
        on, off = runs
        result["recording_rss_slope_mb_per_1000_frames"] = {
            k: (None if on["rss_slope"][k]["mb_per_1000_frames"] is None or off["rss_slope"][k]["mb_per_1000_frames"] is None
                else on["rss_slope"][k]["mb_per_1000_frames"] - off["rss_slope"][k]["mb_per_1000_frames"])
            for k in ("current", "peak")}
        d = result["recording_rss_slope_mb_per_1000_frames"]["current"]
        if not args.quiet and d is not None:
            print(f"recording's share of the current RSS slope: {d:+.1f} MB per 1000 frames")
    # Top-level keys of the first run, as before (breakdown, non_matcher_percent, rss_slope, ...).
    result.update({k: v for k, v in runs[0].items() if k not in result})
    if args.json:
        from dm_vo.atomic import write_text_atomic

        write_text_atomic(args.json, json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    from apps.user_errors import report_user_errors

    sys.exit(report_user_errors("bench_vo", main))
