"""The ScanNet-1500 relative-pose protocol (SuperGlue / LoFTR) for any ``Matcher``.

Pairs file, one pair a line: ``name0 name1 rot0 rot1 K0(9) K1(9) T_0to1(16)``; K for the full-size image,
T_0to1 maps camera-0 coordinates into camera 1. Each image is read as grayscale, resized to ``resize``
(640x480, cv2.INTER_AREA) and K scaled by the size ratio (``K' = diag(1/sx, 1/sy, 1) K``, the reference code's
convention, kept for parity with published numbers). See ``dm_vo.eval.pose_auc`` for pose estimation and AUC.

Library entry point: ``evaluate_pairs(matcher, pairs_file, images_dir, ...) -> dict``.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

import cv2
import numpy as np

from dm_vo.errors import DmVoError
from dm_vo.eval.pose_auc import (
    epipolar_error,
    estimate_relative_pose,
    match_order,
    pose_auc,
    relative_pose_error,
    reprojection_error_with_depth,
)
from dm_vo.matchers.base import Matcher

AUC_THRESHOLDS = (5.0, 10.0, 20.0)
EPI_THRESHOLD = 5e-4  # SuperGlue: squared symmetric epipolar distance in normalised coordinates
REPROJ_THRESHOLD_PX = 5.0  # depth-verified correctness at the evaluation resolution


@dataclass
class PairSpec:
    name0: str
    name1: str
    rot0: int
    rot1: int
    K0: np.ndarray
    K1: np.ndarray
    T_0to1: np.ndarray


@dataclass
class PairResult:
    name0: str
    name1: str
    num_matches: int
    num_inliers: int
    err_R: float  # degrees, inf when pose estimation failed
    err_t: float
    err: float  # max(err_R, err_t)
    precision: float  # fraction of matches with epipolar error < EPI_THRESHOLD (0 with no matches)
    num_correct: int
    matching_score: float | None = None  # depth-verified correct matches / keypoints in image 0 (needs depth)
    num_keypoints0: int | None = None
    time_s: float = 0.0
    extra: dict = field(default_factory=dict)


def read_pairs_file(path: str | os.PathLike) -> list[PairSpec]:
    """Parse a SuperGlue-style pairs file with ground truth (38 columns a line)."""
    path = Path(path)
    if not path.is_file():
        raise DmVoError(f"{path}: no such pairs file; pass --pairs pointing at e.g. scannet_test_pairs_with_gt.txt")
    pairs = []
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        parts = line.split()
        if not parts or parts[0].startswith("#"):
            continue
        if len(parts) != 38:
            raise DmVoError(
                f"{path}:{lineno}: expected 38 columns 'name0 name1 rot0 rot1 K0(9) K1(9) T_0to1(16)', got "
                f"{len(parts)}; use a pairs file with ground truth"
            )
        try:
            v = [float(x) for x in parts[2:]]
        except ValueError:
            raise DmVoError(f"{path}:{lineno}: non-numeric rotation/intrinsics/pose value; check the file") from None
        rot0, rot1 = int(v[0]), int(v[1])
        if rot0 % 4 or rot1 % 4:
            raise DmVoError(f"{path}:{lineno}: EXIF rotations ({rot0}, {rot1}) are not supported; use ScanNet-style "
                            "pairs with rotation 0")
        pairs.append(PairSpec(parts[0], parts[1], rot0, rot1, np.array(v[2:11]).reshape(3, 3),
                              np.array(v[11:20]).reshape(3, 3), np.array(v[20:36]).reshape(4, 4)))
    if not pairs:
        raise DmVoError(f"{path}: no pairs found; the file is empty")
    return pairs


def resolve_image(images_dir: Path, name: str) -> Path:
    """``images_dir/name``, falling back to its base name (the sample set is flattened: scene_frame.jpg)."""
    for cand in (images_dir / name, images_dir / Path(name).name):
        if cand.is_file():
            return cand
    raise DmVoError(f"{images_dir / name}: image listed in the pairs file is missing; check --images")


def depth_path_for(image_path: Path, depth_dir: Path | None) -> Path | None:
    """Depth PNG (uint16 millimetres) for an image, by ScanNet naming: ``x.color.jpg`` -> ``x.depth.png``,
    ``color/N.jpg`` -> ``depth/N.png``, else ``<stem>.png`` in depth_dir."""
    stem = image_path.name
    names = []
    if ".color." in stem:
        names.append(stem.split(".color.")[0] + ".depth.png")
    names.append(Path(stem).stem + ".png")
    dirs = [depth_dir] if depth_dir is not None else []
    dirs.append(image_path.parent)
    if image_path.parent.name == "color":
        dirs.append(image_path.parent.parent / "depth")
    for d in dirs:
        for n in names:
            cand = d / n
            if cand.is_file() and cand != image_path:
                return cand
    return None


def load_gray_resized(path: Path, resize: tuple[int, int] | None) -> tuple[np.ndarray, tuple[float, float]]:
    """Grayscale image resized to (W, H) with INTER_AREA; returns it and the (sx, sy) = original / new scale."""
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise DmVoError(f"{path}: cannot be decoded as an image; check the file")
    h, w = img.shape
    if resize is None:
        return img, (1.0, 1.0)
    W, H = int(resize[0]), int(resize[1])
    out = cv2.resize(img, (W, H), interpolation=cv2.INTER_AREA)
    return out, (w / W, h / H)


def scale_intrinsics(K: np.ndarray, scales: tuple[float, float]) -> np.ndarray:
    return np.diag([1.0 / scales[0], 1.0 / scales[1], 1.0]) @ K


def load_depth(path: Path, size: tuple[int, int]) -> np.ndarray:
    """uint16 millimetre PNG to float32 metres at (W, H) (nearest neighbour, ScanNet depth is 640x480)."""
    d = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if d is None or d.ndim != 2:
        raise DmVoError(f"{path}: not a single-channel depth PNG; ScanNet depth is uint16 millimetres")
    d = d.astype(np.float32) / 1000.0
    if (d.shape[1], d.shape[0]) != tuple(size):
        d = cv2.resize(d, tuple(size), interpolation=cv2.INTER_NEAREST)
    return d


def summarize(results: list[PairResult], thresholds=AUC_THRESHOLDS) -> dict:
    errs = [r.err for r in results]
    aucs = pose_auc(errs, thresholds)
    ms = [r.matching_score for r in results if r.matching_score is not None]
    out = {
        "num_pairs": len(results),
        "auc": {f"@{int(t)}": 100.0 * a for t, a in zip(thresholds, aucs)},
        "precision": 100.0 * float(np.mean([r.precision for r in results])) if results else 0.0,
        "matching_score": 100.0 * float(np.mean(ms)) if ms else None,
        "mean_matches": float(np.mean([r.num_matches for r in results])) if results else 0.0,
        "mean_inliers": float(np.mean([r.num_inliers for r in results])) if results else 0.0,
        "failed_pairs": int(sum(1 for r in results if not math.isfinite(r.err))),
        "mean_time_s": float(np.mean([r.time_s for r in results])) if results else 0.0,
    }
    return out


def evaluate_pairs(
    matcher: Matcher,
    pairs_file: str | os.PathLike,
    images_dir: str | os.PathLike,
    resize: tuple[int, int] | None = (640, 480),
    ransac_thresh_px: float = 0.5,
    ransac_conf: float = 0.99999,
    depth_dir: str | os.PathLike | None = None,
    use_depth: bool = False,
    max_pairs: int | None = None,
    progress: bool = True,
    on_pair: Callable[[int, PairSpec, np.ndarray, np.ndarray, object, PairResult], None] | None = None,
    ransac_seeds: int = 1,
) -> dict:
    """Run the pairs protocol with ``matcher``.

    Returns {"summary": {...AUC@5/10/20 in percent, precision %, matching score % or None...},
    "pairs": [per-pair dicts], "config": {...}}. ``on_pair(i, spec, img0, img1, matches, result)`` is called
    after each pair (used for visualisations). Depth (matching score) is used when ``use_depth`` or
    ``depth_dir`` is given and depth files are found.

    RANSAC is deterministic for given matches, but a sub-pixel change in them can flip a small-baseline pair
    from 3° to 15°. With ``ransac_seeds`` > 1 the pose is estimated again from the same matches, shuffled
    (``match_order``), that many times: ``errors_by_seed`` [seeds][pairs] and the summary's ``auc_seed_mean`` /
    ``auc_seed_std`` then measure the matches rather than one RANSAC draw. Seed 0 is the matches in their own
    order, the protocol's single estimate; the per-pair fields are seed 0's.
    """
    seed_everything()
    images_dir = Path(images_dir)
    if not images_dir.is_dir():
        raise DmVoError(f"{images_dir}: images directory not found; pass --images")
    ddir = Path(depth_dir) if depth_dir is not None else None
    want_depth = use_depth or ddir is not None
    specs = read_pairs_file(pairs_file)
    if max_pairs is not None:
        specs = specs[: int(max_pairs)]
    results: list[PairResult] = []
    n_seeds = max(1, int(ransac_seeds))
    errors_by_seed: list[list[float]] = [[] for _ in range(n_seeds)]
    iterator = specs
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(specs, desc=f"pairs [{getattr(matcher, 'name', 'matcher')}]", unit="pair", leave=False)
        iterator = bar
    for i, spec in enumerate(iterator):
        res, seed_errors, img0, img1, m = _evaluate_pair(matcher, i, spec, images_dir, resize, ransac_thresh_px,
                                                          ransac_conf, n_seeds, ddir, want_depth)
        for row, e in zip(errors_by_seed, seed_errors):
            row.append(e)
        results.append(res)
        if on_pair is not None:
            on_pair(i, spec, img0, img1, m, res)
        if bar is not None:
            bar.set_postfix(matches=len(m), err=f"{res.err:.1f}")
    if bar is not None:
        bar.close()
    per_pair = []
    for r in results:
        d = asdict(r)
        for k in ("err_R", "err_t", "err"):
            d[k] = d[k] if math.isfinite(d[k]) else None  # JSON has no inf
        per_pair.append(d)
    summary = summarize(results)
    if n_seeds > 1:
        per_seed = np.array([pose_auc(e, AUC_THRESHOLDS) for e in errors_by_seed]) * 100.0
        summary["auc_seed_mean"] = {f"@{t:g}": float(v) for t, v in zip(AUC_THRESHOLDS, per_seed.mean(0))}
        summary["auc_seed_std"] = {f"@{t:g}": float(v) for t, v in zip(AUC_THRESHOLDS, per_seed.std(0))}
    return {
        "summary": summary,
        "pairs": per_pair,
        "errors": [r.err for r in results],
        "errors_by_seed": errors_by_seed,
        "config": {
            "matcher": getattr(matcher, "name", type(matcher).__name__),
            "pairs_file": str(pairs_file),
            "images_dir": str(images_dir),
            "resize": list(resize) if resize else None,
            "ransac_thresh_px": ransac_thresh_px,
            "ransac_conf": ransac_conf,
            "ransac_seeds": n_seeds,
            "epipolar_threshold": EPI_THRESHOLD,
            "auc_thresholds_deg": list(AUC_THRESHOLDS),
            "depth": bool(want_depth),
        },
    }


def _evaluate_pair(matcher: Matcher, i: int, spec: PairSpec, images_dir: Path, resize: tuple[int, int] | None,
                   ransac_thresh_px: float, ransac_conf: float, n_seeds: int, ddir: Path | None, want_depth: bool):
    """Pair ``i`` of the protocol: (its PairResult, its pose error under each of ``n_seeds`` match orders, the two
    images as evaluated, the matches)."""
    p0, p1 = resolve_image(images_dir, spec.name0), resolve_image(images_dir, spec.name1)
    img0, s0 = load_gray_resized(p0, resize)
    img1, s1 = load_gray_resized(p1, resize)
    K0, K1 = scale_intrinsics(spec.K0, s0), scale_intrinsics(spec.K1, s1)
    t0 = time.perf_counter()
    f0 = matcher.extract(img0)
    f1 = matcher.extract(img1)
    m = matcher.match_features(f0, f1)
    dt = time.perf_counter() - t0
    k0 = np.asarray(m.kpts0, np.float64)
    k1 = np.asarray(m.kpts1, np.float64)
    n_in = 0
    seed_errors = []
    for s_idx in range(n_seeds):
        order = match_order(len(k0), i, s_idx)
        est = estimate_relative_pose(k0[order], k1[order], K0, K1, ransac_thresh_px, ransac_conf)
        if est is None:
            e_R = e_t = float("inf")
        else:
            e_R, e_t = relative_pose_error(spec.T_0to1, est.R, est.t)
        if s_idx == 0:
            err_R, err_t = e_R, e_t
            n_in = 0 if est is None else int(est.inliers.sum())
        seed_errors.append(max(e_R, e_t))
    epi = epipolar_error(k0, k1, spec.T_0to1, K0, K1)
    correct = epi < EPI_THRESHOLD
    prec = float(np.mean(correct)) if len(correct) else 0.0
    kp0 = getattr(f0, "kpts", None)
    n_kp0 = int(len(kp0)) if kp0 is not None else None
    ms = None
    if want_depth:
        dpath = depth_path_for(p0, ddir)
        if dpath is not None:
            depth0 = load_depth(dpath, (img0.shape[1], img0.shape[0]))
            rep = reprojection_error_with_depth(k0, k1, depth0, spec.T_0to1, K0, K1)
            n_ok = int(np.sum(np.nan_to_num(rep, nan=np.inf) < REPROJ_THRESHOLD_PX))
            denom = n_kp0 if n_kp0 else len(k0)
            ms = n_ok / denom if denom else 0.0
    res = PairResult(spec.name0, spec.name1, len(m), n_in, err_R, err_t, max(err_R, err_t), prec,
                     int(correct.sum()), ms, n_kp0, dt)
    return res, seed_errors, img0, img1, m


def errors_for_json(errors) -> list[float | None]:
    """Pose errors for a JSON file: a failed pair (inf) becomes null, to keep the file strict JSON."""
    return [float(e) if math.isfinite(e) else None for e in errors]


def seed_everything(seed: int = 0) -> None:
    """Fix cv2's and numpy's global RNGs for matchers that draw from them (``findEssentialMat`` itself does not;
    see ``match_order``)."""
    cv2.setRNGSeed(seed)
    np.random.seed(seed)


def format_table(summary: dict, name: str = "") -> str:
    """One Markdown table row set for a summary dict (AUC in percent)."""
    a = summary["auc"]
    ms = summary.get("matching_score")
    ms_s = f"{ms:.2f}" if ms is not None else "n/a"
    head = "| matcher | pairs | AUC@5 | AUC@10 | AUC@20 | precision | MS | matches | failed |\n"
    head += "|---|---|---|---|---|---|---|---|---|\n"
    row = (f"| {name} | {summary['num_pairs']} | {a['@5']:.2f} | {a['@10']:.2f} | {a['@20']:.2f} | "
           f"{summary['precision']:.2f} | {ms_s} | {summary['mean_matches']:.0f} | {summary['failed_pairs']} |")
    return head + row
