"""Figure of one local bundle adjustment window (``dm_vo.local_ba.LocalBAResult``): top view of the landmarks and
the cameras (fixed, optimised before and after, ground truth when given) and observations per keyframe."""

from __future__ import annotations

import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from dm_vo.atomic import atomic_path  # noqa: E402
from dm_vo.local_ba import LocalBAResult  # noqa: E402


def plot_window(path: str | os.PathLike, res: LocalBAResult, gt: dict[int, np.ndarray] | None = None,
                title: str = "", rays_per_keyframe: int = 25) -> Path:
    """Write a PNG of ``res``: x-z top view (camera frame convention: y down) and observations per keyframe."""
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(12, 5), gridspec_kw={"width_ratios": [2, 1]})
    used = np.unique(res.obs_landmark)
    views = np.bincount(res.obs_landmark, minlength=len(res.landmarks))[used]
    L = res.landmarks[used]
    sc = ax.scatter(L[:, 0], L[:, 2], c=np.minimum(views, 8), s=4, cmap="viridis", vmin=2, vmax=8)
    fig.colorbar(sc, ax=ax, label="views per landmark (8 = 8 or more)")
    rng = np.random.default_rng(0)
    after = {**res.fixed_poses, **res.poses}
    for k, P in after.items():  # a few observation rays per keyframe
        obs = np.flatnonzero(res.obs_image == k)
        pick = rng.choice(obs, min(rays_per_keyframe, len(obs)), replace=False) if len(obs) else obs
        for j in res.obs_landmark[pick]:
            X = res.landmarks[j]
            ax.plot([P[0, 3], X[0]], [P[2, 3], X[2]], color="0.8", lw=0.4, zorder=0)
    fixed = np.array([res.fixed_poses[k][:3, 3] for k in res.fixed]) if res.fixed else np.zeros((0, 3))
    opt = sorted(res.poses)
    before = np.array([res.start_poses[k][:3, 3] for k in opt])
    refined = np.array([res.poses[k][:3, 3] for k in opt])
    ax.scatter(fixed[:, 0], fixed[:, 2], marker="s", s=40, c="0.4", label="fixed keyframes", zorder=3)
    ax.scatter(before[:, 0], before[:, 2], marker="o", s=40, facecolors="none", edgecolors="tab:red",
               label="window, before BA", zorder=3)
    ax.scatter(refined[:, 0], refined[:, 2], marker="o", s=18, c="tab:blue", label="window, after BA", zorder=4)
    if gt:
        g = np.array([gt[k][:3, 3] for k in opt if k in gt])
        if len(g):
            ax.scatter(g[:, 0], g[:, 2], marker="x", s=40, c="tab:green", label="ground truth", zorder=5)
    for k, p in zip(opt, refined):
        ax.annotate(str(k), (p[0], p[2]), fontsize=7, xytext=(3, 3), textcoords="offset points")
    ax.set_xlabel("x [map units]")
    ax.set_ylabel("z [map units]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(fontsize=8, loc="best")
    ax.set_title(title or f"local BA window: {len(opt)} optimised, {len(res.fixed)} fixed keyframes")
    kfs = sorted(after)
    n_obs = [int(np.sum(res.obs_image == k)) for k in kfs]
    colors = ["0.4" if k in res.fixed_poses else "tab:blue" for k in kfs]
    bx.bar([str(k) for k in kfs], n_obs, color=colors)
    bx.set_xlabel("keyframe (grey: fixed)")
    bx.set_ylabel("observations in the solve")
    bx.set_title(f"{res.stats.get('landmarks', len(used))} landmarks, reprojection RMS "
                 f"{res.rms_before_px:.2f} -> {res.rms_after_px:.2f} px", fontsize=9)
    fig.tight_layout()
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path
