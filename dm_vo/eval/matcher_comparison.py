"""Comparing matchers on the relative-pose pair sets (the model-card measurement behind ``apps/eval_matcher.py``).

Every matcher runs through the same protocol (``dm_vo.eval.pairs.evaluate_pairs``) in the same run on

- the 15 real ScanNet pairs (``scannet15``),
- real consecutive TUM RGB-D frames (``tum_fr2_desk``, ``dm_vo.eval.pair_sets.tum_pairs_file``), and the same
  frames at wide baselines (``tum_fr2_desk_wide``, gaps 10–19 = 1–1.9 s), and
- held-out synthetic RGB-D pairs (``synth_val``, ``dm_vo.eval.pair_sets.synth_pairs_file``).

Each set then gets a paired cluster bootstrap of DeepMatcher's AUC minus each baseline's (``dm_vo.eval.bootstrap``;
pairs grouped by first frame, or by scene for the synthetic set): a few dozen correlated pairs cannot separate
matchers a point or two apart, and the interval says how far apart they are.
"""

from __future__ import annotations

import math
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from dm_vo.matchers.base import Matcher, Matches
from dm_vo.matchers.subpixel import SubpixelConfig, refine_matches
from matcher.covisible import rematch_covisible

REFERENCE = "deepmatcher"
# the wide-baseline split of the TUM fr2 desk frames (issue #20): pairs 1.0-1.9 s apart at 10 Hz, 55 pairs of
# the 20 frames, where the consecutive set (gaps 1, 3, 6) stays at 0.6 s at most
TUM_WIDE_GAPS = tuple(range(10, 20))


class DeepMatcherEval(Matcher):
    """A ``dm_vo`` Matcher around a loaded DeepMatcher module: resize to the network size, match, map back."""

    name = "deepmatcher"

    def __init__(self, model, size: tuple[int, int] | None, device: str = "cpu", threshold: float | None = None,
                 subpixel: SubpixelConfig | None = None) -> None:
        import torch

        self.torch = torch
        self.model = model.eval().to(device)
        self.size = size  # (W, H) network input, None = the image as given (cropped to a multiple of 8)
        self.device = device
        self.threshold = threshold
        self.subpixel = subpixel  # photometric refinement of image 1's points at full resolution (None: off)
        if subpixel is not None and subpixel.enabled:
            self.name = "deepmatcher+subpixel"

    def extract(self, image: np.ndarray) -> Any:
        import cv2

        g = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        h, w = g.shape
        if self.size is not None:
            W, H = self.size
        else:
            W, H = w // 8 * 8, h // 8 * 8
        interp = cv2.INTER_AREA if W < w else cv2.INTER_LINEAR  # as ``MatcherModel.preprocess``
        r = cv2.resize(g, (W, H), interpolation=interp) if (W, H) != (w, h) else g
        return self._tensor(r), (w / W, h / H), g

    def _tensor(self, gray: np.ndarray) -> Any:
        return self.torch.from_numpy(gray).float().div(255.0)[None, None].to(self.device)

    def _net_matches(self, t0: Any, s0: tuple[float, float], t1: Any, s1: tuple[float, float]) -> dict:
        """One network pass on two input tensors; points mapped back by the scales (original / input)."""
        with self.torch.no_grad():
            out = self.model(t0, t1)
        k0 = (out["kpts0"].float().cpu().numpy() + 0.5) * np.array(s0) - 0.5
        k1 = (out["kpts1"].float().cpu().numpy() + 0.5) * np.array(s1) - 0.5
        return {"kpts0": k0.astype(np.float32), "kpts1": k1.astype(np.float32),
                "confidence": np.clip(out["score"].float().cpu().numpy(), 1e-6, 1).astype(np.float32)}

    def match_features(self, feats0: Any, feats1: Any) -> Matches:
        (t0, s0, g0), (t1, s1, g1) = feats0, feats1
        out = self._net_matches(t0, s0, t1, s1)
        if self.model.config.covisible_rematch:  # the same second pass as matcher.api.MatcherModel.match
            out = rematch_covisible(
                lambda c0, c1: self._net_matches(self._tensor(c0), (1.0, 1.0), self._tensor(c1), (1.0, 1.0)),
                g0, g1, out, (t0.shape[-1], t0.shape[-2]), (t1.shape[-1], t1.shape[-2]), self.model.config)
        m = Matches(out["kpts0"], out["kpts1"], out["confidence"])
        if self.subpixel is not None and self.subpixel.enabled:
            m = refine_matches(g0, g1, m, self.subpixel)[0]
        return m


def apply_inference_options(model, options: dict) -> None:
    """Override the checkpoint's inference settings (``MatcherConfig`` fields, e.g. ``fine_passes``,
    ``symmetric_fine``, ``covisible_rematch``; None values are left as they are)."""
    from dataclasses import replace

    changes = {k: v for k, v in options.items() if v is not None}
    if changes:
        model.config = replace(model.config, **changes)  # re-validated by MatcherConfig.__post_init__


def _shipped_defaults(checkpoint: str, options: dict) -> dict:
    """Shipped weights are measured with the manifest's inference settings (what the VO and ``dm-vo match`` run
    them with), not the file's training-time ones, unless the caller sets them; a note on stderr says which."""
    from matcher.weights import shipped_inference_for_file

    found = shipped_inference_for_file(checkpoint)
    if found is None:
        return options
    preset, inference = found
    options = {k: inference.get(k) if v is None else v for k, v in options.items()}
    print(f"{checkpoint}: the shipped {preset} weights, measured with "
          + ", ".join(f"{k} {v}" for k, v in options.items() if v is not None)
          + " (the paper's single pass: --fine-passes 1 --no-symmetric-fine)", file=sys.stderr)
    return options


def build_matchers(checkpoint: str | None, size: tuple[int, int] | None, baselines: bool = True, xfeat: bool = True,
                   fine_passes: int | None = None, symmetric_fine: bool | None = None,
                   subpixel: bool = False, covisible_rematch: bool | None = None) -> dict[str, Matcher]:
    """DeepMatcher from ``checkpoint`` (training run .pt or shipped weights, the latter with the manifest's
    inference settings where ``fine_passes`` / ``symmetric_fine`` / ``covisible_rematch`` are None) at network input
    ``size`` (W, H), and the SIFT / ORB / XFeat+LighterGlue baselines (XFeat skipped with a note on stderr where it
    is not installed). ``subpixel``: DeepMatcher a second time, its matches refined photometrically
    (``dm_vo.matchers.subpixel``, an option of the VO adapter, off by default), as ``deepmatcher+subpixel``."""
    from dm_vo.errors import DmVoError

    matchers: dict[str, Matcher] = {}
    if checkpoint:
        from matcher.train.export import load_any

        model = load_any(checkpoint)
        options = {"fine_passes": fine_passes, "symmetric_fine": symmetric_fine,
                   "covisible_rematch": covisible_rematch}
        apply_inference_options(model, _shipped_defaults(checkpoint, options))
        matchers[REFERENCE] = DeepMatcherEval(model, size)
        if subpixel:
            matchers["deepmatcher+subpixel"] = DeepMatcherEval(model, size, subpixel=SubpixelConfig())
    if baselines:
        from dm_vo.matchers import create_matcher

        matchers["sift"] = create_matcher("sift", n_features=4000, ratio=0.8)
        matchers["orb"] = create_matcher("orb", n_features=4000)
        if xfeat:
            try:
                matchers["xfeat+lighterglue"] = create_matcher("xfeat")
            except DmVoError as e:
                print(f"xfeat skipped: {e}", file=sys.stderr)
    if not matchers:
        raise DmVoError("nothing to evaluate; pass --checkpoint or drop --no-baselines")
    return matchers


def run_set(name: str, matchers: dict, pairs: Path, images: Path, resize, ransac_seeds: int = 1) -> dict:
    """Every matcher on one pairs file; prints one line a matcher, returns its summary (with per-pair errors)."""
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


def evaluate_sets(matchers: dict, pairs_dir: Path, tum_dir: Path | None = None, tum_gaps: Sequence[int] = (1, 3, 6),
                  synth_dir: Path | None = None, synth_pairs: int = 30, ransac_seeds: int = 1,
                  tum_wide_gaps: Sequence[int] = ()) -> dict:
    """``{set name: {matcher: summary}}`` for the ScanNet pairs in ``pairs_dir`` and, when given, the TUM
    consecutive-frame set (``tum_dir``, gaps ``tum_gaps``; no set when the list is empty), the wide-baseline split
    of the same frames (``tum_fr2_desk_wide``, gaps ``tum_wide_gaps``, e.g. :data:`TUM_WIDE_GAPS`) and
    ``synth_pairs`` held-out synthetic pairs."""
    results: dict = {}
    pdir = Path(pairs_dir)
    results["scannet15"] = run_set("scannet15", matchers, pdir / "scannet_sample_pairs_with_gt.txt", pdir / "images",
                                   (640, 480), ransac_seeds)
    if tum_dir is not None:  # real sets first, at the network size; the synthetic set then runs at its native size
        from dm_vo.eval.pair_sets import tum_pairs_file

        for set_name, gaps in (("tum_fr2_desk", tum_gaps), ("tum_fr2_desk_wide", tum_wide_gaps)):
            if not gaps:
                continue
            with tempfile.TemporaryDirectory() as td:
                pf, images = tum_pairs_file(Path(tum_dir), list(gaps), Path(td))
                results[set_name] = run_set(set_name, matchers, pf, images, (640, 480), ransac_seeds)
    if synth_dir is not None:
        from dm_vo.eval.pair_sets import synth_pairs_file

        with tempfile.TemporaryDirectory() as td:
            pf, root = synth_pairs_file(Path(synth_dir), synth_pairs, Path(td))
            if REFERENCE in matchers:
                matchers[REFERENCE].size = None  # synthetic frames at their native size
            results["synth_val"] = run_set("synth_val", matchers, pf, root, None, ransac_seeds)
    return results


def pair_cluster(name0: str) -> str:
    """Bootstrap cluster of a pair: its scene directory when names have one (synthetic), else its first frame."""
    return name0.split("/", 1)[0] if "/" in name0 else name0


def _errors_array(summary: dict) -> np.ndarray:
    """[seeds, pairs] pose errors of one matcher's summary (null = failed = inf); seed 0 alone without seeds."""
    rows = summary.get("errors_by_seed") or [summary["errors"]]
    return np.array([[math.inf if e is None else e for e in row] for row in rows], dtype=np.float64)


def compare_to_baselines(results: dict, n_resamples: int = 2000, ref: str = REFERENCE) -> dict:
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


def report(results: dict, n_resamples: int = 2000) -> tuple[str, dict]:
    """The markdown report (table, then the bootstrap lines) and the bootstrap per set (none when n_resamples=0)."""
    md = table(results)
    comparison = compare_to_baselines(results, n_resamples=n_resamples) if n_resamples > 0 else {}
    if comparison:
        from dm_vo.eval.bootstrap import format_bootstrap

        md += "\n\nPaired cluster bootstrap of the AUC difference (percent points):\n\n" + "\n".join(
            f"- {set_name}: {format_bootstrap(REFERENCE, other, boot)}"
            for set_name, per in comparison.items() for other, boot in per.items())
    return md, comparison
