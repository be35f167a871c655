"""Model-card measurement: pose AUC@5/10/20 of a DeepMatcher checkpoint next to SIFT, ORB and XFeat+LighterGlue.

All matchers run through the same protocol (``dm_vo.eval.pairs.evaluate_pairs``: 640×480 grayscale,
``cv2.findEssentialMat`` RANSAC at 0.5 px / mean focal, confidence 0.99999, ``recoverPose``,
error = max(R angle, t-direction angle)) in the same run, on

- the 15 real ScanNet pairs in ``../shared/data/scannet_pairs/`` and
- held-out synthetic RGB-D pairs (ScanNet layout, covisibility 0.4–0.8), when ``--synth`` is given, and
- real consecutive frames: TUM RGB-D fr2/desk (``../shared/data/tum_fr2_desk``, 10 Hz, ground truth), pairs
  (i, i+g) for the gaps in ``--tum-gaps``, undistorted with the published fr2 calibration, when ``--tum`` is given.

Each set then gets a paired cluster bootstrap of DeepMatcher's AUC minus each baseline's (``dm_vo.eval.bootstrap``;
pairs grouped by first frame, or by scene for the synthetic set): a few dozen correlated pairs cannot separate
matchers a point or two apart, and the interval says how far apart they are. The JSON keeps per-pair errors.

Usage::

    python -m apps.eval_matcher --checkpoint runs/cpu/best.pt [--size 640x480] [--synth work_data/synth/val]
        [--out runs/cpu/eval.json] [--no-baselines] [--no-xfeat]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
DEFAULT_PAIRS = REPO.parent / "shared" / "data" / "scannet_pairs"
DEFAULT_TUM = REPO.parent / "shared" / "data" / "tum_fr2_desk"
# TUM fr2 calibration (vision.in.tum.de/data/datasets/rgbd-dataset/file_formats): pinhole + OpenCV k1 k2 p1 p2 k3.
TUM_FR2_K = np.array([[520.9, 0.0, 325.1], [0.0, 521.0, 249.7], [0.0, 0.0, 1.0]])
TUM_FR2_DIST = np.array([0.2312, -0.7849, -0.0033, -0.0001, 0.9172])


class DeepMatcherEval:
    """A ``dm_vo`` Matcher around a DeepMatcher module: resize to the network size, match, map back."""

    name = "deepmatcher"

    def __init__(self, model, size: tuple[int, int] | None, device: str = "cpu", threshold: float | None = None) -> None:
        import torch

        self.torch = torch
        self.model = model.eval().to(device)
        self.size = size  # (W, H) network input, None = the image as given (cropped to a multiple of 8)
        self.device = device
        self.threshold = threshold

    def extract(self, image: np.ndarray):
        import cv2

        g = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        h, w = g.shape
        if self.size is not None:
            W, H = self.size
        else:
            W, H = w // 8 * 8, h // 8 * 8
        r = cv2.resize(g, (W, H), interpolation=cv2.INTER_AREA) if (W, H) != (w, h) else g
        t = self.torch.from_numpy(r).float().div(255.0)[None, None].to(self.device)
        return t, (w / W, h / H)

    def match_features(self, f0, f1):
        from dm_vo.matchers.base import Matches

        (t0, s0), (t1, s1) = f0, f1
        with self.torch.no_grad():
            out = self.model(t0, t1)
        k0 = out["kpts0"].float().cpu().numpy()
        k1 = out["kpts1"].float().cpu().numpy()
        sc = out["score"].float().cpu().numpy()
        k0 = (k0 + 0.5) * np.array(s0) - 0.5
        k1 = (k1 + 0.5) * np.array(s1) - 0.5
        return Matches(k0.astype(np.float32), k1.astype(np.float32), np.clip(sc, 1e-6, 1).astype(np.float32))

    def match(self, image0, image1):
        return self.match_features(self.extract(image0), self.extract(image1))


def synth_pairs_file(root: Path, max_pairs: int, tmpdir: Path) -> tuple[Path, Path]:
    """Write a SuperGlue-style pairs file for held-out synthetic scenes (names relative to ``root``)."""
    from matcher.train.rgbd_data import RGBDConfig, scan_scenes

    recs = scan_scenes([root], RGBDConfig())
    rng = np.random.default_rng(0)
    idx = rng.permutation(len(recs))[:max_pairs]
    lines = []
    for k in sorted(idx):
        r = recs[k]
        vals = [0, 0, *r.K0.ravel(), *r.K1.ravel(), *r.T_0to1.ravel()]
        lines.append(f"{r.color0.relative_to(root)} {r.color1.relative_to(root)} " + " ".join(f"{v:.9g}" for v in vals))
    p = tmpdir / "synth_pairs.txt"
    p.write_text("\n".join(lines) + "\n")
    return p, root


def tum_pairs_file(root: Path, gaps: list[int], tmpdir: Path, K: np.ndarray = TUM_FR2_K,
                   dist: np.ndarray = TUM_FR2_DIST) -> tuple[Path, Path]:
    """Undistort a TUM RGB-D folder into ``tmpdir`` and write a pairs file of frames (i, i+g) with GT relative poses.

    Each frame takes the ground-truth pose nearest in time (TUM ground truth runs at 100 Hz, so within ~5 ms).
    """
    import cv2

    from dm_vo.errors import DmVoError
    from dm_vo.sources.tum import read_file_list
    from dm_vo.trajectory_io import read_tum
    from dm_vo.transforms import invert_pose

    ts, paths = read_file_list(root / "rgb.txt")
    gt = read_tum(root / "groundtruth.txt")
    images = tmpdir / "tum_images"
    images.mkdir(parents=True, exist_ok=True)
    poses = []
    for t, p in zip(ts, paths):
        k = int(np.argmin(np.abs(gt.timestamps - t)))
        if abs(gt.timestamps[k] - t) > 0.02:
            raise DmVoError(f"{root / 'groundtruth.txt'}: no ground-truth pose within 20 ms of frame {p.name}")
        poses.append(gt.poses[k])
        img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise DmVoError(f"{p}: unreadable image")
        cv2.imwrite(str(images / p.name), cv2.undistort(img, K, dist))
    lines = []
    for g in gaps:
        for i in range(len(paths) - g):
            T01 = invert_pose(poses[i + g]) @ poses[i]  # camera-i coordinates → camera-(i+g) coordinates
            vals = [0, 0, *K.ravel(), *K.ravel(), *T01.ravel()]
            lines.append(f"{paths[i].name} {paths[i + g].name} " + " ".join(f"{v:.9g}" for v in vals))
    pf = tmpdir / "tum_pairs.txt"
    pf.write_text("\n".join(lines) + "\n")
    return pf, images


def run_set(name: str, matchers: dict, pairs: Path, images: Path, resize, ransac_seeds: int = 1) -> dict:
    from dm_vo.eval.pairs import errors_for_json, evaluate_pairs

    out = {}
    for mname, m in matchers.items():
        t = time.time()
        res = evaluate_pairs(m, pairs, images, resize=resize, progress=sys.stderr.isatty(), ransac_seeds=ransac_seeds)
        s = res["summary"]
        s["wall_s"] = time.time() - t
        s["pair_names"] = [[d["name0"], d["name1"]] for d in res["pairs"]]
        s["errors"] = errors_for_json(res["errors"])  # per pair (seed 0), for the paired bootstrap
        s["errors_by_seed"] = [errors_for_json(e) for e in res["errors_by_seed"]]
        out[mname] = s
        a = s["auc"]
        line = (f"[{name}] {mname:12s} AUC@5/10/20 {a['@5']:6.2f} {a['@10']:6.2f} {a['@20']:6.2f}  "
                f"precision {s['precision']:5.1f}%  matches {s['mean_matches']:6.0f}  ({s['wall_s']:.0f} s)")
        if "auc_seed_mean" in s:
            mu, sd = s["auc_seed_mean"], s["auc_seed_std"]
            line += "  seed mean " + " ".join(f"{mu[k]:.1f}±{sd[k]:.1f}" for k in ("@5", "@10", "@20"))
        print(line, flush=True)
    return out


def pair_cluster(name0: str) -> str:
    """Bootstrap cluster of a pair: its scene directory when names have one (synthetic), else its first frame."""
    return name0.split("/", 1)[0] if "/" in name0 else name0


def _errors_array(summary: dict) -> np.ndarray:
    """[seeds, pairs] pose errors of one matcher's summary (null = failed = inf); seed 0 alone without seeds."""
    rows = summary.get("errors_by_seed") or [summary["errors"]]
    return np.array([[math.inf if e is None else e for e in row] for row in rows], dtype=np.float64)


def compare_to_baselines(results: dict, n_resamples: int = 2000, ref: str = "deepmatcher") -> dict:
    """Paired cluster bootstrap of ``ref``'s AUC minus each other matcher's, per set (``dm_vo.eval.bootstrap``)."""
    from dm_vo.eval.bootstrap import paired_auc_bootstrap

    out: dict = {}
    for set_name, per in results.items():
        if ref not in per or "errors" not in per[ref]:
            continue
        a = per[ref]
        clusters = [pair_cluster(n0) for n0, _ in a["pair_names"]]
        for other, b in per.items():
            if other == ref or "errors" not in b:
                continue
            if b["pair_names"] != a["pair_names"]:
                raise ValueError(f"{set_name}: {ref} and {other} were run on different pairs")
            ea, eb = (_errors_array(m) for m in (a, b))
            out.setdefault(set_name, {})[other] = paired_auc_bootstrap(ea, eb, clusters, n_resamples=n_resamples)
    return out


def write_recall_curves(results: dict, out_json: Path) -> list[Path]:
    """One pose-error recall plot per set beside the JSON (``<stem>_<set>.png``), every matcher's seed-0 errors."""
    from dm_vo.viz.plots import plot_auc_curves

    paths = []
    for set_name, per in results.items():
        curves = {m: s["errors"] for m, s in per.items() if "errors" in s}
        if curves:
            path = out_json.with_name(f"{out_json.stem}_{set_name}.png")
            paths.append(plot_auc_curves(path, curves, title=f"{set_name}: pose error recall"))
    return paths


def table(results: dict) -> str:
    """Markdown table; with several RANSAC seeds a column of the seed-mean AUC@5/10/20 ± its std over seeds."""
    seeded = any("auc_seed_mean" in s for per in results.values() for s in per.values())
    head = "| set | matcher | AUC@5 | AUC@10 | AUC@20 |" + (" seed mean AUC@5 / 10 / 20 |" if seeded else "")
    lines = [head + " epipolar precision % | matches/pair |", "|---" * (7 + seeded) + "|"]
    for set_name, per in results.items():
        for m, s in per.items():
            a = s["auc"]
            row = f"| {set_name} | {m} | {a['@5']:.1f} | {a['@10']:.1f} | {a['@20']:.1f} |"
            if seeded:
                mu, sd = s.get("auc_seed_mean"), s.get("auc_seed_std")
                cell = " / ".join(f"{mu[k]:.1f}±{sd[k]:.1f}" for k in ("@5", "@10", "@20")) if mu else ""
                row += f" {cell} |" if cell else " |"
            lines.append(row + f" {s['precision']:.1f} | {s['mean_matches']:.0f} |")
    return "\n".join(lines)


def apply_refinement_options(model, fine_passes: int | None, symmetric_fine: bool | None) -> None:
    """Override the checkpoint's inference refinement (``MatcherConfig.fine_passes`` / ``symmetric_fine``)."""
    from dataclasses import replace

    changes = {k: v for k, v in (("fine_passes", fine_passes), ("symmetric_fine", symmetric_fine)) if v is not None}
    if changes:
        model.config = replace(model.config, **changes)  # re-validated by MatcherConfig.__post_init__


def main(argv: list[str] | None = None) -> int:
    from apps.user_errors import OneLineArgumentParser  # usage errors on one line

    ap = OneLineArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", default=None, help="DeepMatcher checkpoint (training run .pt or shipped weights)")
    ap.add_argument("--size", default="640x480", help="DeepMatcher input WxH (default 640x480)")
    ap.add_argument("--pairs-dir", default=str(DEFAULT_PAIRS), help="ScanNet pairs directory (images/ + pairs file)")
    ap.add_argument("--synth", default=None, help="held-out synthetic scenes (ScanNet layout) for a second table")
    ap.add_argument("--synth-pairs", type=int, default=30, help="number of synthetic pairs (default 30)")
    ap.add_argument("--tum", nargs="?", const=str(DEFAULT_TUM), default=None,
                    help="add real consecutive TUM fr2/desk frame pairs (default dir ../shared/data/tum_fr2_desk)")
    ap.add_argument("--tum-gaps", default="1,3,6", help="frame gaps of the TUM pairs (default 1,3,6 = 0.1/0.3/0.6 s)")
    ap.add_argument("--no-baselines", action="store_true", help="DeepMatcher only")
    ap.add_argument("--no-xfeat", action="store_true", help="skip XFeat+LighterGlue")
    ap.add_argument("--bootstrap", type=int, default=2000,
                    help="paired cluster-bootstrap resamples of DeepMatcher's AUC lead over each baseline (0 = off)")
    ap.add_argument("--ransac-seeds", type=int, default=10,
                    help="estimate each pair's pose under this many RANSAC seeds; reports the mean AUC and feeds the "
                         "bootstrap (the AUC columns stay seed 0, the protocol's single draw)")
    ap.add_argument("--fine-passes", type=int, default=None,
                    help="FMM refinement passes (default: the checkpoint's; 1 = the paper's single pass)")
    ap.add_argument("--symmetric-fine", action=argparse.BooleanOptionalAction, default=None,
                    help="refine in both directions and average (default: the checkpoint's setting)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", default=None, help="write the results as JSON (and a .md table beside it)")
    ap.add_argument("--overwrite", action="store_true", help="replace --out even if it is not an eval_matcher JSON")
    args = ap.parse_args(argv)

    import torch

    torch.set_num_threads(args.threads)
    from apps.user_errors import report_user_errors

    return report_user_errors("eval_matcher", lambda: _run(args))


def _run(args: argparse.Namespace) -> int:
    from dm_vo.errors import DmVoError
    from dm_vo.output_guard import check_output, json_with_keys

    if args.out:
        check_output(args.out, "eval_matcher", inputs=[args.checkpoint] if args.checkpoint else [],
                     overwrite=args.overwrite, single_file=True, is_ours=json_with_keys("checkpoint", "results"))

    matchers: dict = {}
    if args.checkpoint:
        from matcher.train.export import load_any

        model = load_any(args.checkpoint)
        apply_refinement_options(model, args.fine_passes, args.symmetric_fine)
        W, H = (int(v) for v in args.size.lower().split("x"))
        matchers["deepmatcher"] = DeepMatcherEval(model, (W, H))
    if not args.no_baselines:
        from dm_vo.matchers import create_matcher

        matchers["sift"] = create_matcher("sift", n_features=4000, ratio=0.8)
        matchers["orb"] = create_matcher("orb", n_features=4000)
        if not args.no_xfeat:
            try:
                matchers["xfeat+lighterglue"] = create_matcher("xfeat")
            except DmVoError as e:
                print(f"xfeat skipped: {e}", file=sys.stderr)
    if not matchers:
        raise DmVoError("nothing to evaluate; pass --checkpoint or drop --no-baselines")
    results: dict = {}
    pdir = Path(args.pairs_dir)
    results["scannet15"] = run_set("scannet15", matchers, pdir / "scannet_sample_pairs_with_gt.txt", pdir / "images",
                                   (640, 480), args.ransac_seeds)
    if args.tum:  # real sets first, at the network size; the synthetic set then runs at its native size
        gaps = [int(g) for g in args.tum_gaps.split(",") if g.strip()]
        with tempfile.TemporaryDirectory() as td:
            pf, images = tum_pairs_file(Path(args.tum), gaps, Path(td))
            results["tum_fr2_desk"] = run_set("tum_fr2_desk", matchers, pf, images, (640, 480), args.ransac_seeds)
    if args.synth:
        with tempfile.TemporaryDirectory() as td:
            pf, root = synth_pairs_file(Path(args.synth), args.synth_pairs, Path(td))
            if "deepmatcher" in matchers:
                matchers["deepmatcher"].size = None  # synthetic frames at their native size
            results["synth_val"] = run_set("synth_val", matchers, pf, root, None, args.ransac_seeds)
    md = table(results)
    comparison = compare_to_baselines(results, n_resamples=args.bootstrap) if args.bootstrap > 0 else {}
    if comparison:
        from dm_vo.eval.bootstrap import format_bootstrap

        md += "\n\nPaired cluster bootstrap of the AUC difference (percent points):\n\n" + "\n".join(
            f"- {set_name}: {format_bootstrap('deepmatcher', other, boot)}"
            for set_name, per in comparison.items() for other, boot in per.items())
    print(md)
    if args.out:
        from dm_vo.atomic import write_text_atomic

        meta = {"checkpoint": args.checkpoint, "size": args.size, "results": results, "bootstrap": comparison,
                "fine_passes": args.fine_passes, "symmetric_fine": args.symmetric_fine}
        write_text_atomic(args.out, json.dumps(meta, indent=2, default=float))
        write_text_atomic(Path(args.out).with_suffix(".md"), md + "\n")
        write_recall_curves(results, Path(args.out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
