"""Matcher benchmark (not a test): DeepMatcher vs kornia's LoFTR, matmul roofline, SlimFormer linear scaling.

All timings come from one process with runs alternated across configurations (so background load hits them
alike). Weights are random for both networks (speed does not depend on them, except through the number K of
coarse matches, which is reported; the FMM adds ~31.5 M MACs per match for the paper presets).

    python -m apps.cli bench matcher --sizes 640x480 320x240 --dtypes fp32 bf16 --repeats 3
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from contextlib import nullcontext
from pathlib import Path

import numpy as np
import torch
from rich.console import Console
from rich.progress import Progress
from rich.table import Table
from torch.utils.flop_counter import FlopCounterMode

DTYPES = {"fp32": torch.float32, "bf16": torch.bfloat16}


def _autocast(dtype: torch.dtype):
    return nullcontext() if dtype == torch.float32 else torch.autocast("cpu", dtype=dtype)


def test_image(w: int, h: int, seed: int = 0) -> torch.Tensor:
    """A textured synthetic image [1,1,h,w] (blurred noise + shapes), the same for every model."""
    import cv2

    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.integers(0, 256, (h, w), dtype=np.uint8), (0, 0), 2.0)
    for _ in range(20):
        c = (int(rng.integers(0, w)), int(rng.integers(0, h)))
        cv2.circle(img, c, int(rng.integers(5, h // 6)), int(rng.integers(0, 256)), -1)
    return torch.from_numpy(img).float().div(255)[None, None]


def matmul_gflops(dtype: torch.dtype, n: int = 1024, reps: int = 3) -> float:
    a, b = torch.randn(n, n).to(dtype), torch.randn(n, n).to(dtype)
    a @ b
    best = float("inf")
    for _ in range(reps):
        t0 = time.perf_counter()
        a @ b
        best = min(best, time.perf_counter() - t0)
    return 2 * n**3 / best / 1e9


class Runner:
    """One (model, size, dtype) configuration: ``run()`` returns (seconds, K)."""

    def __init__(self, kind: str, preset: str, w: int, h: int, dtype: str) -> None:
        self.kind, self.preset, self.w, self.h, self.dtype_name = kind, preset, w, h, dtype
        self.dtype = DTYPES[dtype]
        self.x0, self.x1 = test_image(w, h, 0), test_image(w, h, 1)
        if kind == "deepmatcher":
            from matcher.config import load_preset
            from matcher.model import DeepMatcher

            torch.manual_seed(0)
            self.net = DeepMatcher(load_preset(preset)).eval()
        else:
            from kornia.feature import LoFTR

            torch.manual_seed(0)
            self.net = LoFTR(pretrained=None).eval()
        self.macs: float | None = None
        self.times: list[float] = []
        self.k: list[int] = []

    @property
    def label(self) -> str:
        name = self.preset if self.kind == "deepmatcher" else "LoFTR (kornia)"
        return f"{name} {self.w}x{self.h} {self.dtype_name}"

    def _call(self) -> int:
        with torch.inference_mode(), _autocast(self.dtype):
            if self.kind == "deepmatcher":
                return int(self.net(self.x0, self.x1)["kpts0"].shape[0])
            return int(self.net({"image0": self.x0, "image1": self.x1})["keypoints0"].shape[0])

    def warmup_and_count(self) -> None:
        # DeepMatcher's MACs are counted on its reference path: FlopCounterMode does not see the oneDNN fused
        # conv+activation ops of the inference path (same arithmetic, see matcher/fusion.py); then warm that path up.
        fast = getattr(self.net, "fast_inference", None)
        if fast is not None:
            self.net.fast_inference = False
        with FlopCounterMode(display=False) as fc:
            self._call()
        self.macs = fc.get_total_flops() / 2
        if fast is not None:
            self.net.fast_inference = fast
            self._call()

    def run(self) -> None:
        t0 = time.perf_counter()
        k = self._call()
        self.times.append(time.perf_counter() - t0)
        self.k.append(k)


def slimformer_scaling(dim: int, tokens: int, dtype: torch.dtype, reps: int) -> dict[int, float]:
    """Median seconds of one SlimFormer self layer at 1x, 2x, 4x ``tokens`` (runs alternated), on the inference
    path the network uses under ``inference_mode`` (``SlimFormerLayer.forward_fast``)."""
    from matcher.geometry import token_grid
    from matcher.rope import RoPE2D
    from matcher.slimformer import SlimFormerLayer

    torch.manual_seed(0)
    layer = SlimFormerLayer(dim).eval()
    rope = RoPE2D(dim)
    times: dict[int, list[float]] = {1: [], 2: [], 4: []}
    with torch.inference_mode(), _autocast(dtype):
        inputs = {}
        for f in (1, 2, 4):
            u = torch.randn(1, tokens * f, dim)
            pdt = torch.get_autocast_dtype("cpu") if torch.is_autocast_enabled("cpu") else u.dtype
            inputs[f] = (u, rope.fast_table(("grid", f), lambda f=f: token_grid((f, tokens)), u.device, pdt))
        for f, (u, t) in inputs.items():
            layer.forward_fast(u, u, t, t)
        for _ in range(reps):
            for f, (u, t) in inputs.items():
                t0 = time.perf_counter()
                layer.forward_fast(u, u, t, t)
                times[f].append(time.perf_counter() - t0)
    return {f: statistics.median(v) for f, v in times.items()}


def _size(s: str) -> tuple[int, int]:
    w, h = s.lower().split("x")
    return int(w), int(h)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="dm-vo bench matcher", description=__doc__.split("\n")[0])
    p.add_argument("--preset", default="deepmatcher", help="DeepMatcher preset to compare (default: deepmatcher)")
    p.add_argument("--sizes", nargs="+", default=["640x480", "320x240"], help="WxH sizes")
    p.add_argument("--dtypes", nargs="+", default=["fp32", "bf16"], choices=sorted(DTYPES))
    p.add_argument("--repeats", type=int, default=3, help="timed runs per configuration (alternated)")
    p.add_argument("--threads", type=int, default=0, help="torch threads (0 = leave torch's default)")
    p.add_argument("--no-loftr", action="store_true", help="skip kornia's LoFTR")
    p.add_argument("--layer-reps", type=int, default=5, help="timed runs per token count of the SlimFormer layer")
    p.add_argument("--json", default=None, help="write all figures to this JSON file")
    args = p.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    console = Console()
    hw = {
        "cpu": platform.processor() or platform.machine(),
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "threads": torch.get_num_threads(),
        "torch": torch.__version__,
    }
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                hw["cpu"] = line.split(":", 1)[1].strip()
                break
        hw["loadavg_start"] = Path("/proc/loadavg").read_text().split()[:3]
    except OSError:
        pass
    gflops = {name: matmul_gflops(dt) for name, dt in DTYPES.items() if name in args.dtypes}
    console.print(f"hardware: {hw}; matmul GFLOP/s: " + ", ".join(f"{k} {v:.1f}" for k, v in gflops.items()))

    runners = []
    for s in args.sizes:
        w, h = _size(s)
        for dt in args.dtypes:
            runners.append(Runner("deepmatcher", args.preset, w, h, dt))
            if not args.no_loftr:
                runners.append(Runner("loftr", args.preset, w, h, dt))
    with Progress(console=console, transient=True) as prog:
        task = prog.add_task("warm-up + MAC count", total=len(runners) * (1 + args.repeats))
        for r in runners:
            r.warmup_and_count()
            prog.advance(task)
        prog.update(task, description="timed runs (alternating)")
        for _ in range(args.repeats):
            for r in runners:
                r.run()
                prog.advance(task)

    table = Table(title="matcher speed (median of alternated runs)")
    for col in ("config", "time s", "K", "G MACs", "MAC/s (G)", "% of matmul", "vs LoFTR"):
        table.add_column(col, justify="right" if col != "config" else "left")
    results = []
    for r in runners:
        med = statistics.median(r.times)
        macs_s = r.macs / med
        rec = {"label": r.label, "kind": r.kind, "size": [r.w, r.h], "dtype": r.dtype_name, "times": r.times,
               "median_s": med, "k": r.k, "macs": r.macs, "mac_per_s": macs_s,
               "frac_of_matmul": 2 * macs_s / (gflops[r.dtype_name] * 1e9)}
        results.append(rec)
    by = {(x["kind"], tuple(x["size"]), x["dtype"]): x for x in results}
    for rec in results:
        other = by.get(("loftr", tuple(rec["size"]), rec["dtype"]))
        ratio = rec["median_s"] / other["median_s"] if other and rec["kind"] == "deepmatcher" else None
        rec["ratio_vs_loftr"] = ratio
        table.add_row(rec["label"], f"{rec['median_s']:.3f}", str(int(np.median(rec["k"]))), f"{rec['macs'] / 1e9:.1f}",
                      f"{rec['mac_per_s'] / 1e9:.1f}", f"{100 * rec['frac_of_matmul']:.0f}%",
                      "" if ratio is None else f"{ratio:.2f}x")
    console.print(table)

    from matcher.config import load_preset

    cfg = load_preset(args.preset)
    w0, h0 = _size(args.sizes[0])
    tokens = (w0 // 8) * (h0 // 8)
    scaling = {}
    for dt in args.dtypes:
        t = slimformer_scaling(cfg.coarse_dim, tokens, DTYPES[dt], args.layer_reps)
        scaling[dt] = {str(f): v for f, v in t.items()}
        console.print(
            f"SlimFormer layer C={cfg.coarse_dim} {dt}: N={tokens}: {t[1] * 1e3:.1f} ms, 2N: {t[2] * 1e3:.1f} ms "
            f"({t[2] / t[1]:.2f}x), 4N: {t[4] * 1e3:.1f} ms ({t[4] / t[1]:.2f}x)"
        )
    try:
        hw["loadavg_end"] = Path("/proc/loadavg").read_text().split()[:3]
    except OSError:
        pass
    if args.json:
        out = {"hardware": hw, "matmul_gflops": gflops, "runs": results, "slimformer_layer_s": scaling,
               "preset": args.preset}
        path = Path(args.json)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.tmp")
        tmp.write_text(json.dumps(out, indent=2))
        tmp.replace(path)
        console.print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
