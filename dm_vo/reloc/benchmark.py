"""Precision and recall of ``Localizer`` on held-out and adversarial queries (``python -m apps.eval_reloc``).

Protocols (a map, its held-out queries and the adversarial sets built from them): ``synthetic_protocol``
(rendered sequences, RGB-D and monocular maps), ``tum_protocol`` (TUM fr1 xyz), ``sevenscenes_protocol``
(7-Scenes stairs); each returns ``{protocol: {config name: [Answer]}}`` for ``summarize``.

A query has a ground-truth pose (held-out frames, and frames given wrong intrinsics: a correct pose is still
possible) or none (mirrored images, other scenes, noise: every "localized" answer is wrong). An answer is correct
within ``CORRECT`` (25 cm, 5 deg) and wrong otherwise. Precision is correct / localized over every query of a set,
recall correct / queries over the sets with ground truth. Each query is answered by every configuration given
(e.g. the bare PnP decision and the checked one) so that before and after come from the same run.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

from dm_vo.geometry.transforms import rotation_angle_deg
from dm_vo.types import Frame, Intrinsics

CORRECT = (0.25, 5.0)  # metres, degrees
FINE = (0.05, 5.0)
CONFIDENCE_BINS = (0.0, 0.3, 0.5, 0.8, 1.0001)


@dataclass
class Query:
    name: str
    set: str  # "held-out", "mirrored keyframe", "focal x3.5", ... (one row of the table)
    image: np.ndarray
    intrinsics: Intrinsics | None  # None: the map's camera
    gt_pose: np.ndarray | None  # camera-to-world; None: no true pose exists in this map


def pose_errors(T_est: np.ndarray, T_gt: np.ndarray) -> tuple[float, float]:
    """Camera-centre distance (m) and rotation angle (deg) between two camera-to-world poses."""
    dR = T_est[:3, :3].T @ T_gt[:3, :3]
    return float(np.linalg.norm(T_est[:3, 3] - T_gt[:3, 3])), rotation_angle_deg(dR)


def mirrored(image: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(image[:, ::-1])


def scaled_focal(K: Intrinsics, factor: float) -> Intrinsics:
    return dataclasses.replace(K, fx=K.fx * factor, fy=K.fy * factor)


def query_sets(held_out: list[Frame], keyframes: list[Frame], others: Iterable[tuple[str, np.ndarray]],
               every: int = 2, seed: int = 0) -> list[Query]:
    """Held-out frames (own intrinsics, ground truth) and the adversarial sets built from them and the map's frames:
    mirrored keyframes and held-out frames, focal x3.5 (the issue's 1000 px for a 288 px camera) and x1.5,
    images of other scenes (``others``: name, image) and noise."""
    qs = [Query(f"{f.name}", "held-out", f.image, f.intrinsics, f.gt_pose) for f in held_out]
    qs += [Query(f"{f.name}", "mirrored keyframe", mirrored(f.image), f.intrinsics, None) for f in keyframes[::every]]
    qs += [Query(f"{f.name}", "mirrored query", mirrored(f.image), f.intrinsics, None) for f in held_out[1::every]]
    for factor in (3.5, 1.5):
        qs += [Query(f.name, f"focal x{factor:g}", f.image, scaled_focal(f.intrinsics, factor), f.gt_pose)
               for f in held_out[::every]]
    qs += [Query(name, "other scene", img, None, None) for name, img in others]
    rng = np.random.default_rng(seed)
    h, w = held_out[0].image.shape[:2]
    qs += [Query(f"noise-{i}", "noise", (rng.random((h, w, 3)) * 255).astype(np.uint8), None, None) for i in range(2)]
    return qs


@dataclass
class Answer:
    set: str
    localized: bool
    correct: bool
    fine: bool
    has_gt: bool
    confidence: float
    t_err: float | None
    r_err: float | None
    reason: str
    seconds: float


def answer(localizer, q: Query) -> Answer:
    t0 = time.perf_counter()
    r = localizer.localize(q.image, q.intrinsics)
    dt = time.perf_counter() - t0
    t_err = r_err = None
    if r.localized and q.gt_pose is not None:
        t_err, r_err = pose_errors(r.pose, q.gt_pose)
    ok = t_err is not None and t_err <= CORRECT[0] and r_err <= CORRECT[1]
    fine = t_err is not None and t_err <= FINE[0] and r_err <= FINE[1]
    return Answer(q.set, r.localized, ok, fine, q.gt_pose is not None, r.confidence if r.localized else 0.0,
                  t_err, r_err, r.reason, dt)


def run_queries(map_path: Path, queries: list[Query], matcher, configs: dict, progress: Callable[[], None] | None = None
                ) -> dict[str, list[Answer]]:
    """Answers of every configuration (name -> LocalizerConfig) to every query, alternating configurations."""
    from dm_vo.mapdb import MapReader
    from dm_vo.reloc.localizer import Localizer

    out: dict[str, list[Answer]] = {name: [] for name in configs}
    with MapReader(map_path) as reader:
        locs = {name: Localizer(reader, matcher, cfg) for name, cfg in configs.items()}
        for q in queries:
            for name, loc in locs.items():
                out[name].append(answer(loc, q))
            if progress:
                progress()
    return out


def summarize(answers: list[Answer]) -> dict:
    """Per set and overall: queries, localized, correct, wrong, precision, recall (sets with ground truth),
    median errors of the correct answers, precision per confidence bin, seconds per query."""
    sets: dict[str, list[Answer]] = {}
    for a in answers:
        sets.setdefault(a.set, []).append(a)
    rows = {name: _row(items) for name, items in sets.items()}
    rows["all"] = _row(answers)
    bins = []
    for lo, hi in zip(CONFIDENCE_BINS[:-1], CONFIDENCE_BINS[1:]):
        sel = [a for a in answers if a.localized and lo <= a.confidence < hi]
        bins.append({"confidence": [lo, min(hi, 1.0)], "localized": len(sel),
                     "precision": sum(a.correct for a in sel) / len(sel) if sel else None})
    return {"sets": rows, "confidence_bins": bins}


def _row(items: list[Answer]) -> dict:
    loc = [a for a in items if a.localized]
    correct = [a for a in loc if a.correct]
    with_gt = [a for a in items if a.has_gt]
    return {
        "queries": len(items),
        "localized": len(loc),
        "correct": len(correct),
        "wrong": len(loc) - len(correct),
        "precision": len(correct) / len(loc) if loc else None,
        "recall": sum(a.correct for a in with_gt) / len(with_gt) if with_gt else None,
        "recall_fine": sum(a.fine for a in with_gt) / len(with_gt) if with_gt else None,
        "median_t_cm": float(np.median([a.t_err for a in correct]) * 100) if correct else None,
        "median_r_deg": float(np.median([a.r_err for a in correct])) if correct else None,
        "seconds_per_query": float(np.mean([a.seconds for a in items])) if items else None,
    }


Progress = Callable[[int], None]  # called with the number of queries a protocol adds, then with 0 after each one


def evaluate_protocol(name: str, map_frames: list[Frame], held_out: list[Frame],
                      others: Iterable[tuple[str, np.ndarray]], matcher, configs: dict, workdir: Path,
                      progress: Progress | None = None) -> dict[str, list[Answer]]:
    """Build a map of ``map_frames`` in ``workdir`` and answer the query sets with every config (``run_queries``)."""
    from dm_vo.mapdb import MapWriter
    from dm_vo.reloc.mapping import build_map

    path = Path(workdir) / f"{name}.db"
    with MapWriter(path, meta={"pose_source": "gt"}) as w:
        build_map(map_frames, w, matcher)
    queries = query_sets(held_out, map_frames, others)
    if progress:
        progress(len(queries))
    return run_queries(path, queries, matcher, configs, progress=(lambda: progress(0)) if progress else None)


def synthetic_protocol(seeds: list[int], n_frames: int, size: tuple[int, int], effects: bool, matcher, configs: dict,
                       workdir: Path, progress: Progress | None = None) -> dict[str, dict[str, list[Answer]]]:
    """For each seed a rendered sequence: the map holds the even frames (RGB-D map from depth, monocular map from
    triangulation), the queries are the odd frames; other scenes are frames of seed + 100."""
    from dm_vo.synth.generate import generate_sequence

    answers: dict[str, dict[str, list]] = {"rgbd": {}, "mono": {}}
    for seed in seeds:
        opts = dict(textures="procedural", fps=6, clean=not effects, motion_blur=0.3 if effects else 0.0)
        frames = generate_sequence(n_frames, size=size, seed=seed, **opts)
        others = [(f"seed{seed + 100}-{f.index}", f.image) for f in generate_sequence(4, size=size, seed=seed + 100, **opts)]
        for kind in ("rgbd", "mono"):
            mapped = frames[0::2] if kind == "rgbd" else [dataclasses.replace(f, depth=None) for f in frames[0::2]]
            for cfg_name, a in evaluate_protocol(f"synth-{seed}-{kind}", mapped, frames[1::2], others, matcher,
                                                 configs, workdir, progress).items():
                answers[kind].setdefault(cfg_name, []).extend(a)
    return {f"synthetic {k}": v for k, v in answers.items()}


def tum_protocol(root: Path, matcher, configs: dict, workdir: Path, other_scenes: Iterable[tuple[str, Path, str | None, int]] = (),
                 progress: Progress | None = None) -> dict[str, dict[str, list[Answer]]]:
    """TUM fr1 xyz: an RGB-D map from the first half (every 6th frame), queries every 6th frame of the second half;
    other scenes: every ``step``-th frame of each (name, folder, intrinsics or None, step) in ``other_scenes``."""
    from dm_vo.sources import open_source

    frames = [f for f in open_source(root) if f.gt_pose is not None]
    half = len(frames) // 2
    others = []
    for name, path, intrinsics, step in other_scenes:
        src = open_source(path, intrinsics=intrinsics) if intrinsics else open_source(path)
        others += [(f"{name}-{f.index}", f.image) for f in list(src)[::step]]
    return {"TUM fr1 xyz": evaluate_protocol("tum", frames[:half:6], frames[half::6], others, matcher, configs,
                                             workdir, progress)}


def sevenscenes_protocol(root: Path, matcher, configs: dict, workdir: Path,
                         progress: Progress | None = None) -> dict[str, dict[str, list[Answer]]]:
    """7-Scenes stairs: the map from sequences 2 and 3, queries from 1 and 4."""
    from dm_vo.sources.sevenscenes import SevenScenesSource

    return {"7-Scenes stairs": evaluate_protocol("7scenes", list(SevenScenesSource(root, [2, 3])),
                                                 list(SevenScenesSource(root, [1, 4])), [], matcher, configs,
                                                 workdir, progress)}
