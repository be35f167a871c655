"""Matcher benchmark (not a test): refinement overhead of the shipped weights on a real pair, DeepMatcher vs
kornia's LoFTR, matmul roofline, SlimFormer linear scaling.

All timings come from one process with runs alternated across configurations (so background load hits them
alike). Weights are random for both networks (speed does not depend on them, except through the number K of
coarse matches, which is reported; the FMM adds ~31.5 M MACs per match for the paper presets).

    python -m apps.cli bench matcher --sizes 640x480 320x240 --dtypes fp32 bf16 --repeats 3
    python -m apps.cli bench matcher --refinement-only --threads 1     # refinement overhead only
"""

from __future__ import annotations

import json
import os
import platform
import statistics
import time
from contextlib import nullcontext
from pathlib import Path

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode
from tqdm import tqdm

from apps.text_table import markdown_table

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


def data_root() -> Path | None:
    """``$DMVO_DATA`` or ``../shared/data`` beside the checkout, if present."""
    env = os.environ.get("DMVO_DATA")
    for root in ([Path(env)] if env else []) + [Path(__file__).resolve().parents[2] / "shared" / "data"]:
        if root.is_dir():
            return root
    return None


def real_pair(w: int, h: int) -> tuple[np.ndarray, np.ndarray, str]:
    """Two frames 1/3 s apart of TUM fr1 xyz (else fr2 desk) when the shared data is there, else a synthetic pair
    (a textured image and a slightly rotated, shifted copy); resized to w x h. Returns (img0, img1, description)."""
    import cv2

    root = data_root()
    for seq, gap in (("tum_fr1_xyz", 10), ("tum_fr2_desk", 3)):
        frames = sorted((root / seq / "rgb").glob("*.*g")) if root else []
        if len(frames) > gap:
            imgs = [cv2.resize(cv2.imread(str(f)), (w, h), interpolation=cv2.INTER_AREA) for f in (frames[0], frames[gap])]
            return imgs[0], imgs[1], f"{seq} {frames[0].name} / {frames[gap].name}"
    img = (test_image(w, h, 0)[0, 0].numpy() * 255).astype(np.uint8)
    warp = cv2.getRotationMatrix2D((w / 2, h / 2), 4.0, 1.03)
    warp[:, 2] += (9.0, -5.0)
    return img, cv2.warpAffine(img, warp, (w, h), borderMode=cv2.BORDER_REFLECT), "synthetic (no shared data found)"


def cpu_features() -> dict:
    """The CPU's bf16 matrix features (from /proc/cpuinfo) and torch's CPU capability."""
    flags: set[str] = set()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                flags = set(line.split(":", 1)[1].split())
                break
    except OSError:
        pass
    wanted = ("amx_bf16", "amx_tile", "avx512_bf16", "avx512f", "avx2")
    return {"torch_capability": torch.backends.cpu.get_cpu_capability(), **{f: f in flags for f in wanted}}


def refinement_overhead(w: int, h: int, repeats: int, precision: str) -> dict:
    """match() with the shipped refinement vs the paper's single FMM pass, and the stage times, on one real pair
    with the shipped weights; runs alternated. Ratios from wall time and from this process's CPU time (the
    latter is less disturbed when other processes share the cores)."""
    from dataclasses import replace

    from matcher import load_model
    from matcher.refine import refine_fast

    img0, img1, what = real_pair(w, h)
    over = {"resolution": [w, h]}
    shipped = load_model(overrides=over, precision=precision)
    paper = load_model(overrides={**over, "fine_passes": 1, "symmetric_fine": False}, precision=precision)
    net, cfg = shipped.net, shipped.config
    one = replace(cfg, fine_passes=1, symmetric_fine=False)

    def stages() -> dict:
        out = {}
        with torch.inference_mode(), shipped._autocast():
            t = _clock()
            f0, f1 = shipped.extract(img0), shipped.extract(img1)
            enc = [{"feat_c": f.feat_c, "feat_f": f.feat_f, "hw_c": f.hw_c, "hw_i": f.hw_i} for f in (f0, f1)]
            coarse = net.coarse_from_encoded(*enc)
            b, i, j = net.select_matches(coarse["conf_matrix"])
            out["coarse"] = _clock(t)
            net.config = one
            t = _clock()
            net.refine(coarse, b, i, j)
            out["one_pass"] = _clock(t)
            t = _clock()
            refine_fast(net, coarse, b, i, j)
            out["one_pass_new_code"] = _clock(t)
            net.config = cfg
            t = _clock()
            net.refine(coarse, b, i, j)
            out["shipped_refine"] = _clock(t)
        return out

    runs = {"match_shipped": lambda: len(shipped.match(img0, img1)["kpts0"]),
            "match_paper": lambda: len(paper.match(img0, img1)["kpts0"])}
    k = {name: f() for name, f in runs.items()}  # warm-up (fused weights, tables)
    stages()
    times: dict[str, list[tuple[float, float]]] = {}
    for _ in range(repeats):
        for name, f in runs.items():
            t = _clock()
            f()
            times.setdefault(name, []).append(_clock(t))
        for name, v in stages().items():
            times.setdefault(name, []).append(v)
    med = {name: (statistics.median(x[0] for x in v), statistics.median(x[1] for x in v)) for name, v in times.items()}
    ratio = [med["match_shipped"][c] / med["match_paper"][c] for c in (0, 1)]
    ratio_new = [(med["coarse"][c] + med["shipped_refine"][c]) / (med["coarse"][c] + med["one_pass_new_code"][c])
                 for c in (0, 1)]
    rec = {"pair": what, "size": [w, h], "precision": str(shipped.dtype).replace("torch.", ""),
           "settings": {"fine_passes": cfg.fine_passes, "symmetric_fine": cfg.symmetric_fine}, "matches": k,
           "median_wall_cpu_s": med, "overhead_ratio_wall_cpu": ratio, "overhead_ratio_vs_new_single_pass": ratio_new,
           "cpu": cpu_features(), "threads": torch.get_num_threads()}
    steps = ("match_shipped", "match_paper", "coarse", "one_pass", "one_pass_new_code", "shipped_refine")
    print(markdown_table(("step", "wall s", "CPU s"), [(n, f"{med[n][0]:.3f}", f"{med[n][1]:.3f}") for n in steps],
                         f"refinement overhead, shipped weights, {what} at {w}x{h}, {rec['precision']}", left=("step",)))
    print(
        f"refinement overhead match(shipped: {cfg.fine_passes} passes, symmetric {cfg.symmetric_fine}) / match(paper: "
        f"coarse + one fine pass) = {ratio[0]:.2f}x wall, {ratio[1]:.2f}x CPU time (target <= 1.3x); against the "
        f"inference path's own single pass {ratio_new[0]:.2f}x / {ratio_new[1]:.2f}x; {k['match_shipped']} matches; "
        f"precision {rec['precision']}, CPU features {rec['cpu']}, threads {rec['threads']}"
    )
    return rec


def _clock(start: tuple[float, float] | None = None) -> tuple[float, float]:
    """(wall, process CPU) seconds now, or elapsed since ``start``."""
    now = (time.perf_counter(), time.process_time())
    return now if start is None else (now[0] - start[0], now[1] - start[1])


def _size(s: str) -> tuple[int, int]:
    w, h = s.lower().split("x")
    return int(w), int(h)


def main(argv: list[str] | None = None) -> int:
    from apps.user_errors import OneLineArgumentParser  # usage errors on one line

    p = OneLineArgumentParser(prog="dm-vo bench matcher", description=__doc__.split("\n")[0])
    p.add_argument("--preset", default="deepmatcher", help="DeepMatcher preset to compare (default: deepmatcher)")
    p.add_argument("--sizes", nargs="+", default=["640x480", "320x240"], help="WxH sizes")
    p.add_argument("--dtypes", nargs="+", default=["fp32", "bf16"], choices=sorted(DTYPES))
    p.add_argument("--repeats", type=int, default=3, help="timed runs per configuration (alternated)")
    p.add_argument("--threads", type=int, default=0, help="torch threads (0 = leave torch's default)")
    p.add_argument("--no-loftr", action="store_true", help="skip kornia's LoFTR")
    p.add_argument("--layer-reps", type=int, default=5, help="timed runs per token count of the SlimFormer layer")
    p.add_argument("--json", default=None, help="write all figures to this JSON file")
    p.add_argument("--refine-size", default="640x480", help="WxH of the refinement-overhead run (default 640x480)")
    p.add_argument("--refine-repeats", type=int, default=3, help="timed rounds of the refinement-overhead run")
    p.add_argument("--precision", default="auto", choices=["auto", "fp32", "bf16"],
                   help="precision of the refinement-overhead run (shipped weights; default auto)")
    p.add_argument("--no-refinement", action="store_true", help="skip the refinement-overhead run")
    p.add_argument("--refinement-only", action="store_true",
                   help="only the refinement-overhead run (no LoFTR / random-weight speed table)")
    args = p.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    refinement = None
    if not args.no_refinement:
        refinement = refinement_overhead(*_size(args.refine_size), args.refine_repeats, args.precision)
    if args.refinement_only:
        if args.json:
            _write_json(Path(args.json), {"refinement": refinement})
            print(f"wrote {args.json}")
        return 0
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
    print(f"hardware: {hw}; matmul GFLOP/s: " + ", ".join(f"{k} {v:.1f}" for k, v in gflops.items()))

    runners = []
    for s in args.sizes:
        w, h = _size(s)
        for dt in args.dtypes:
            runners.append(Runner("deepmatcher", args.preset, w, h, dt))
            if not args.no_loftr:
                runners.append(Runner("loftr", args.preset, w, h, dt))
    with tqdm(total=len(runners) * (1 + args.repeats), desc="warm-up + MAC count", leave=False, disable=None) as bar:
        for r in runners:
            r.warmup_and_count()
            bar.update(1)
        bar.set_description("timed runs (alternating)")
        for _ in range(args.repeats):
            for r in runners:
                r.run()
                bar.update(1)

    rows = []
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
        rows.append((rec["label"], f"{rec['median_s']:.3f}", str(int(np.median(rec["k"]))), f"{rec['macs'] / 1e9:.1f}",
                     f"{rec['mac_per_s'] / 1e9:.1f}", f"{100 * rec['frac_of_matmul']:.0f}%",
                     "" if ratio is None else f"{ratio:.2f}x"))
    print(markdown_table(("config", "time s", "K", "G MACs", "MAC/s (G)", "% of matmul", "vs LoFTR"), rows,
                         "matcher speed (median of alternated runs)", left=("config",)))

    from matcher.config import load_preset

    cfg = load_preset(args.preset)
    w0, h0 = _size(args.sizes[0])
    tokens = (w0 // 8) * (h0 // 8)
    scaling = {}
    for dt in args.dtypes:
        t = slimformer_scaling(cfg.coarse_dim, tokens, DTYPES[dt], args.layer_reps)
        scaling[dt] = {str(f): v for f, v in t.items()}
        print(
            f"SlimFormer layer C={cfg.coarse_dim} {dt}: N={tokens}: {t[1] * 1e3:.1f} ms, 2N: {t[2] * 1e3:.1f} ms "
            f"({t[2] / t[1]:.2f}x), 4N: {t[4] * 1e3:.1f} ms ({t[4] / t[1]:.2f}x)"
        )
    try:
        hw["loadavg_end"] = Path("/proc/loadavg").read_text().split()[:3]
    except OSError:
        pass
    if args.json:
        out = {"hardware": hw, "matmul_gflops": gflops, "runs": results, "slimformer_layer_s": scaling,
               "preset": args.preset, "refinement": refinement}
        _write_json(Path(args.json), out)
        print(f"wrote {args.json}")
    return 0


def _write_json(path: Path, data: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(data, indent=2))
    tmp.replace(path)


if __name__ == "__main__":
    raise SystemExit(main())
