"""Matplotlib figures for evaluation (Agg backend, no display): trajectories, error over time, AUC curves.

Every function writes one PNG atomically (complete or absent) and returns its path.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Mapping, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from dm_vo.atomic import atomic_path  # noqa: E402


def _save(fig, path: str | os.PathLike) -> Path:
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def plot_trajectories(path: str | os.PathLike, gt_xyz: np.ndarray | None, est_xyz: np.ndarray,
                      title: str = "", est_label: str = "estimate", up_axis: int = 2) -> Path:
    """Top view (the two axes orthogonal to ``up_axis``) and side view (first horizontal axis vs up) of GT
    and estimate positions [N,3]; equal aspect so shapes are not distorted."""
    names = "xyz"
    horiz = [a for a in range(3) if a != up_axis]
    views = [(horiz[0], horiz[1], "top"), (horiz[0], up_axis, "side")]
    fig, axes = plt.subplots(1, 2, figsize=(11, 5))
    for ax, (a, b, label) in zip(axes, views):
        if gt_xyz is not None and len(gt_xyz):
            ax.plot(gt_xyz[:, a], gt_xyz[:, b], "-", color="0.3", lw=1.5, label="ground truth")
            ax.plot(gt_xyz[0, a], gt_xyz[0, b], "o", color="0.3", ms=5)
        if len(est_xyz):
            ax.plot(est_xyz[:, a], est_xyz[:, b], "-", color="tab:blue", lw=1.2, label=est_label)
            ax.plot(est_xyz[0, a], est_xyz[0, b], "o", color="tab:blue", ms=4)
        ax.set_xlabel(f"{names[a]} [m]")
        ax.set_ylabel(f"{names[b]} [m]")
        ax.set_title(f"{label} view")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="best", fontsize=8)
    if title:
        fig.suptitle(title)
    return _save(fig, path)


def plot_error_over_time(path: str | os.PathLike, t: np.ndarray, errors: np.ndarray, stats: Mapping | None = None,
                         ylabel: str = "error [m]", title: str = "") -> Path:
    """Error per pose (or pair) against time since the first stamp, with rmse / mean / median lines."""
    t = np.asarray(t, dtype=np.float64)
    fig, ax = plt.subplots(figsize=(9, 3.8))
    x = t - t[0] if len(t) else t
    ax.plot(x, errors, "-", color="tab:red", lw=1.0, label="error")
    if stats:
        for key, style in (("rmse", "--"), ("mean", ":"), ("median", "-.")):
            if key in stats:
                ax.axhline(stats[key], ls=style, color="0.3", lw=1.0, label=f"{key} {stats[key]:.4g}")
    ax.set_xlabel("time [s]")
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    if title:
        ax.set_title(title)
    return _save(fig, path)


def plot_smoothing(path: str | os.PathLike, t: np.ndarray, err_before: np.ndarray, err_after: np.ndarray,
                   is_keyframe: np.ndarray, title: str) -> Path:
    """The motion prior's figure: per-frame position errors [N,3] (metres, aligned to ground truth) before and
    after it over time ``t`` [N], keyframes marked, and the error norms with their RMS."""
    t = np.asarray(t) - float(t[0])
    fig, axes = plt.subplots(4, 1, figsize=(11, 9), sharex=True)
    for k, name in enumerate("xyz"):
        ax = axes[k]
        ax.plot(t, 1000 * err_before[:, k], color="tab:red", lw=0.9, label="tracked (before)")
        ax.plot(t, 1000 * err_after[:, k], color="tab:blue", lw=1.2, label="smoothed")
        ax.plot(t[is_keyframe], 1000 * err_after[is_keyframe, k], "k.", ms=4, label="keyframes (held)")
        ax.set_ylabel(f"{name} error (mm)")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8, ncol=3)
    nb, na = np.linalg.norm(err_before, axis=1), np.linalg.norm(err_after, axis=1)
    rms = lambda e: float(np.sqrt(np.mean(e ** 2)))  # noqa: E731
    axes[3].plot(t, 1000 * nb, color="tab:red", lw=0.9, label=f"before, RMS {1000 * rms(nb):.2f} mm")
    axes[3].plot(t, 1000 * na, color="tab:blue", lw=1.2, label=f"smoothed, RMS {1000 * rms(na):.2f} mm")
    axes[3].set_ylabel("|error| (mm)")
    axes[3].set_xlabel("time (s)")
    axes[3].legend(loc="upper right", fontsize=8)
    axes[3].grid(alpha=0.3)
    fig.suptitle(title)
    return _save(fig, path)


def plot_auc_curves(path: str | os.PathLike, errors_by_method: Mapping[str, Sequence[float]],
                    max_threshold: float = 20.0, thresholds: Sequence[float] = (5.0, 10.0, 20.0),
                    title: str = "pose error recall") -> Path:
    """Cumulative recall of pose errors (deg) per method up to ``max_threshold``; AUCs in the legend."""
    from dm_vo.eval.pose_auc import pose_auc

    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    grid = np.linspace(0.0, max_threshold, 401)
    for name, errs in errors_by_method.items():
        e = np.asarray([np.inf if v is None else v for v in errs], dtype=np.float64)
        recall = [(e <= g).mean() * 100.0 if e.size else 0.0 for g in grid]
        aucs = pose_auc(e, thresholds)
        lab = f"{name} (AUC " + "/".join(f"{100 * a:.1f}" for a in aucs) + ")"
        ax.plot(grid, recall, lw=1.5, label=lab)
    for thr in thresholds:
        ax.axvline(thr, color="0.8", lw=0.8)
    ax.set_xlim(0, max_threshold)
    ax.set_ylim(0, 100)
    ax.set_xlabel("pose error threshold [deg]")
    ax.set_ylabel("recall [%]")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper left", fontsize=8)
    return _save(fig, path)


def write_recall_curves(results: Mapping[str, Mapping[str, Mapping]], out_json: str | os.PathLike) -> list[Path]:
    """One pose-error recall plot per set of a matcher comparison (``dm_vo.eval.matcher_comparison``) beside its
    JSON (``<stem>_<set>.png``), every matcher's seed-0 errors."""
    out_json = Path(out_json)
    paths = []
    for set_name, per in results.items():
        curves = {m: s["errors"] for m, s in per.items() if "errors" in s}
        if curves:
            path = out_json.with_name(f"{out_json.stem}_{set_name}.png")
            paths.append(plot_auc_curves(path, curves, title=f"{set_name}: pose error recall"))
    return paths


def plot_scene_ate(out_dir: str | os.PathLike, scene: str, matcher: str, gt_xyz: np.ndarray, ape, align: str) -> list[Path]:
    """An evaluated scene's ``trajectory_plot.png`` (GT against the estimate aligned as for the ATE) and
    ``ate_over_time.png`` in ``out_dir``; ``ape`` is a ``dm_vo.eval.trajectory_metrics.evaluate_ape`` result."""
    out_dir = Path(out_dir)
    p1 = plot_trajectories(out_dir / "trajectory_plot.png", gt_xyz, ape.est.positions,
                           title=f"{scene} [{matcher}] ATE rmse {ape.stats['rmse']:.3f} m")
    p2 = plot_error_over_time(out_dir / "ate_over_time.png", ape.timestamps, ape.errors, ape.stats, "APE [m]",
                              f"{scene} APE ({align})")
    return [p1, p2]
