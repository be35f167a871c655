"""Paired cluster bootstrap of a pose-AUC difference between two matchers on the same pairs.

A handful of image pairs cannot rank two matchers whose AUCs differ by a point or two, and consecutive-frame
pairs are not independent: (i, i+1), (i, i+3) and (i, i+6) share frame i, and neighbouring frames look alike.
``paired_auc_bootstrap`` resamples *clusters* of pairs (by default one cluster per first frame) with replacement,
recomputes both matchers' AUC on the same resample, and reports the distribution of the difference: its
percentile interval and the share of resamples in which matcher A is ahead. It is still optimistic when the
clusters themselves are correlated (adjacent first frames), so read a narrow interval as a lower bound on the
uncertainty.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from dm_vo.eval.pose_auc import pose_auc


def paired_auc_bootstrap(
    errors_a: Sequence[float],
    errors_b: Sequence[float],
    clusters: Sequence[object],
    thresholds: Sequence[float] = (5.0, 10.0, 20.0),
    n_resamples: int = 2000,
    level: float = 0.90,
    seed: int = 0,
) -> dict:
    """Bootstrap AUC(A) − AUC(B) (percent points) over clusters of pairs.

    ``errors_a[k]`` and ``errors_b[k]`` are the two matchers' pose errors (degrees, inf = failed) on pair k, and
    ``clusters[k]`` its cluster label. Either may also be [seeds, pairs] (the same matches under several RANSAC
    seeds): its AUC is then the mean over seeds, so the interval is not widened by one unlucky RANSAC draw.
    Returns ``{"@5": {"diff", "low", "high", "p_a_ahead"}, ..., "n_clusters", "n_pairs", "n_resamples",
    "level"}``, where ``diff`` is the difference on the full set, [low, high] the central ``level`` percentile
    interval and ``p_a_ahead`` the share of resamples with A > B.
    """
    ea = np.atleast_2d(np.asarray(errors_a, dtype=np.float64))
    eb = np.atleast_2d(np.asarray(errors_b, dtype=np.float64))
    if ea.ndim != 2 or eb.ndim != 2 or ea.shape[1] != eb.shape[1] or len(clusters) != ea.shape[1]:
        raise ValueError(f"paired bootstrap needs errors for the same pairs and one cluster per pair; got "
                         f"{ea.shape}, {eb.shape}, {len(clusters)} clusters")
    if ea.shape[1] == 0:
        raise ValueError("paired bootstrap needs at least one pair")
    labels = list(dict.fromkeys(clusters))
    members = [np.flatnonzero([c == lab for c in clusters]) for lab in labels]
    rng = np.random.default_rng(seed)
    diffs = np.empty((n_resamples, len(thresholds)))
    for r in range(n_resamples):
        pick = rng.integers(0, len(members), size=len(members))
        idx = np.concatenate([members[p] for p in pick])
        diffs[r] = _mean_auc(ea[:, idx], thresholds) - _mean_auc(eb[:, idx], thresholds)
    diffs *= 100.0
    full = 100.0 * (_mean_auc(ea, thresholds) - _mean_auc(eb, thresholds))
    tail = 100.0 * (1.0 - level) / 2.0
    out: dict = {}
    for j, thr in enumerate(thresholds):
        low, high = np.percentile(diffs[:, j], [tail, 100.0 - tail])
        out[f"@{thr:g}"] = {
            "diff": float(full[j]),
            "low": float(low),
            "high": float(high),
            "p_a_ahead": float(np.mean(diffs[:, j] > 0.0)),
        }
    out.update(n_clusters=len(members), n_pairs=int(ea.shape[1]), n_seeds=[int(ea.shape[0]), int(eb.shape[0])],
               n_resamples=int(n_resamples), level=float(level))
    return out


def _mean_auc(errors: np.ndarray, thresholds: Sequence[float]) -> np.ndarray:
    """AUC at each threshold (fractions) of [seeds, pairs] errors, averaged over seeds."""
    return np.mean([pose_auc(row, thresholds) for row in errors], axis=0)


def format_bootstrap(name_a: str, name_b: str, boot: dict) -> str:
    """One line: the AUC difference, its interval and P(A ahead) at each threshold."""
    parts = []
    for key, v in boot.items():
        if key.startswith("@"):
            parts.append(f"AUC{key} {v['diff']:+.1f} [{v['low']:+.1f}, {v['high']:+.1f}] P(ahead) {v['p_a_ahead']:.2f}")
    return (f"{name_a} − {name_b}: " + "; ".join(parts)
            + f"  ({boot['level']:.0%} interval, {boot['n_clusters']} clusters, {boot['n_pairs']} pairs)")
