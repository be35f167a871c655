"""VO loop benchmark: per-frame time breakdown (decode, matcher, geometry, graph, other) and peak RSS vs length.

Runs the real ``run_sequence`` (map.db, recording, trajectory) on a cheap synthetic RGB-D source: a textured
plane seen by a camera moving on a closed loop, rendered by one ``warpPerspective`` per frame, so decode
cost is small and the sequence can be arbitrarily long. Current and peak RSS and the keyframe count are
sampled as frames are pulled; the report gives the RSS slope in MB per 1000 frames (least squares over the
checkpoints after the first quarter, i.e. after warm-up) and, since the keyframe graph and map grow with the
keyframes by design, also in MB per 100 keyframes.

    python -m apps.cli bench vo --frames 3000 --size 320x240 --json bench_vo.json
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import tempfile
import time
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np

from dm_vo.errors import DmVoError
from dm_vo.transforms import make_pose
from dm_vo.types import Frame, Intrinsics


class PlaneSource:
    """Endless-texture plane z = ``depth`` (world), camera circling in front of it; images, depth and GT pose."""

    path = "synthetic-plane"

    def __init__(self, n_frames: int, size: tuple[int, int] = (320, 240), depth: float = 2.0, seed: int = 0):
        self.n = int(n_frames)
        self.w, self.h = size
        self.depth = float(depth)
        f = 0.9 * self.w
        self.intr = Intrinsics(f, f, (self.w - 1) / 2, (self.h - 1) / 2, self.w, self.h)
        rng = np.random.default_rng(seed)
        tex = rng.integers(0, 256, (96, 96), dtype=np.uint8)
        tex = cv2.resize(tex, (1536, 1536), interpolation=cv2.INTER_CUBIC)
        self.tex = cv2.GaussianBlur(tex, (0, 0), 1.2)
        self.tex_m = 4.0  # the texture covers 4 m x 4 m of the plane, centred on the origin
        self.rss_samples: list[tuple[int, float]] = []  # (frame, peak RSS MB)
        self.checkpoints: list[dict] = []  # frame, current and peak RSS, keyframes so far
        self.keyframe_count = lambda: 0  # set by the benchmark to read the frontend's keyframe count
        self.every = 250
        K = self.intr.K
        u, v = np.meshgrid(np.arange(self.w, dtype=np.float32), np.arange(self.h, dtype=np.float32))
        self._rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)  # per pixel, fixed

    def length_hint(self) -> int:
        return self.n

    def pose(self, i: int) -> np.ndarray:
        a = 2 * np.pi * i / 600.0  # one loop every 600 frames
        c = np.array([0.4 * np.cos(a), 0.3 * np.sin(2 * a), 0.15 * np.sin(a)])
        yaw, pitch = 0.12 * np.sin(a), 0.08 * np.cos(a)
        R = cv2.Rodrigues(np.array([pitch, yaw, 0.05 * np.sin(3 * a)]))[0]
        return make_pose(R, c)

    def render(self, T_wc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        K = self.intr.K
        R, c = T_wc[:3, :3], T_wc[:3, 3]
        # Plane point (X, Y, depth) -> camera: x_c = R^T (X - c). Texture pixel (u, v) <-> plane (X, Y).
        s = self.tex.shape[0] / self.tex_m
        A = np.array([[1 / s, 0, -self.tex_m / 2], [0, 1 / s, -self.tex_m / 2], [0, 0, 1.0]])  # tex px -> (X, Y, 1)
        M = R.T @ np.array([[1, 0, -c[0]], [0, 1, -c[1]], [0, 0, self.depth - c[2]]])  # (X, Y, 1) -> camera
        H = K @ M @ A
        img = cv2.warpPerspective(self.tex, H, (self.w, self.h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        # Depth along z of each pixel's ray hitting the plane.
        rw_z = self._rays @ R[2, :].astype(np.float32)
        lam = (self.depth - c[2]) / np.maximum(rw_z, 1e-6)
        return img, lam.astype(np.float32)

    def __iter__(self) -> Iterator[Frame]:
        for i in range(self.n):
            T = self.pose(i)
            img, depth = self.render(T)
            if i % self.every == 0 or i == self.n - 1:
                self.rss_samples.append((i, peak_rss_mb()))
                self.checkpoints.append({"frame": i, "rss_mb": current_rss_mb(), "peak_rss_mb": peak_rss_mb(),
                                         "keyframes": int(self.keyframe_count())})
            yield Frame(i, i / 30.0, img, self.intr, depth, T, name=f"plane_{i:05d}")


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


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="dm-vo bench vo", description=__doc__.split("\n\n")[0])
    p.add_argument("--frames", type=int, default=3000)
    p.add_argument("--size", default="320x240")
    p.add_argument("--matcher", default=None, help="matcher (default: the VO config's)")
    p.add_argument("--config", default=None, help="VO config YAML")
    p.add_argument("--no-rerun", action="store_true", help="skip the rerun recording")
    p.add_argument("--out", default=None, help="keep the run outputs here (default: a temporary directory)")
    p.add_argument("--json", default=None, help="write the results as JSON")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--every", type=int, default=250, help="RSS checkpoint every N frames")
    args = p.parse_args(argv)
    from dm_vo.vo_runner import load_vo_config, run_sequence

    over: dict = {}
    if args.matcher:
        over["matcher"] = args.matcher
    if args.no_rerun:
        over["rerun"] = {"enabled": False}
    cfg = load_vo_config(args.config, over, "command line")
    src = PlaneSource(args.frames, parse_size(args.size))
    src.every = max(1, args.every)
    import dm_vo.vo_runner as vo_runner

    # Read the keyframe count at each checkpoint from the frontend run_sequence creates (no API change).
    created: list = []

    class _CountingFrontend(vo_runner.Frontend):
        def __init__(self, *a, **kw):
            super().__init__(*a, **kw)
            created.append(self)

    src.keyframe_count = lambda: len(created[-1].graph.keys) if created else 0
    vo_runner.Frontend = _CountingFrontend
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(args.out) if args.out else Path(tmp) / "run"
        rss0 = peak_rss_mb()
        t0 = time.perf_counter()
        try:
            s = run_sequence(src, out, config=cfg, progress=not args.no_progress)
        finally:
            vo_runner.Frontend = _CountingFrontend.__mro__[1]
        wall = time.perf_counter() - t0
    sec = s["seconds"]
    n = s["frames"]
    loop = sec["total"]
    parts = ["decode", "matcher", "geometry", "graph", "other"]
    breakdown = {k: {"ms_per_frame": 1000 * sec[k] / n, "percent": 100 * sec[k] / loop} for k in parts}
    non_matcher = 100 * (loop - sec["matcher"]) / loop
    rss = src.rss_samples
    cps = src.checkpoints
    slopes = {"current": rss_slopes(cps, "rss_mb"), "peak": rss_slopes(cps, "peak_rss_mb")}
    result = {
        "frames": n, "size": args.size, "matcher": s["matcher"], "tracked": s["tracked_frames"], "keyframes": s["keyframes"],
        "tracking_losses": s["tracking_losses"], "fps": s["fps"], "wall_s": wall, "breakdown": breakdown,
        "non_matcher_percent": non_matcher, "peak_rss_mb": rss, "rss_before_mb": rss0, "rss_checkpoints": cps,
        "rss_slope": slopes, "rerun": bool(cfg.rerun.enabled),
        "ate_rmse_m": (s["ate"] or {}).get("rmse"),
    }
    print(f"VO loop over {n} frames ({args.size}, matcher {s['matcher']}): {s['fps']:.1f} fps, "
          f"{s['keyframes']} keyframes, {s['tracking_losses']} tracking losses, ATE {result['ate_rmse_m']}")
    for k in parts:
        print(f"  {k:9s} {breakdown[k]['ms_per_frame']:8.2f} ms/frame  {breakdown[k]['percent']:5.1f} %")
    print(f"  everything but the matcher: {non_matcher:.1f} % of the loop")
    print(f"  fps {s['fps']:.2f}; recording {'on' if cfg.rerun.enabled else 'off'}")
    print(f"  {'frame':>6s} {'keyframes':>9s} {'RSS MB':>8s} {'peak MB':>8s}")
    for c in cps:
        print(f"  {c['frame']:6d} {c['keyframes']:9d} {c['rss_mb']:8.1f} {c['peak_rss_mb']:8.1f}")
    for name, sl in slopes.items():
        f, k = sl["mb_per_1000_frames"], sl["mb_per_100_keyframes"]
        print(f"  {name} RSS slope from frame {sl['from_frame']}: "
              f"{'n/a' if f is None else f'{f:+.1f}'} MB per 1000 frames, {'n/a' if k is None else f'{k:+.1f}'} MB per 100 keyframes")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
