"""What an ATE alone hides in monocular runs: how the estimate's motion compares with the reference's over short
windows (a map scale that collapsed or blew up part-way), and the ATE of not moving at all.

A Sim(3)-aligned ATE can look small on a sequence whose camera mostly rotates in place: the reference positions
then spread only a few centimetres about their mean, and an estimate whose scale collapsed to nearly a point
scores almost that spread. ``stationary_rmse`` is that floor; ``motion_ratios`` shows the collapse directly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def stationary_rmse(ref_positions: np.ndarray) -> float:
    """ATE (RMSE) of an estimate that stands still at the best point: the reference's RMS distance from its mean
    (what any alignment, Sim(3) included, makes of a constant estimate)."""
    P = np.asarray(ref_positions, np.float64).reshape(-1, 3)
    if len(P) == 0:
        return float("nan")
    return float(np.sqrt(np.mean(np.sum((P - P.mean(axis=0)) ** 2, axis=1))))


@dataclass
class MotionRatios:
    """Per window of ``window_frames`` poses (half-overlapping): estimated / reference displacement over it."""

    ratios: np.ndarray  # [W]
    window_frames: int

    def summary(self) -> dict:
        r = self.ratios
        if len(r) == 0:
            return {"windows": 0, "window_frames": self.window_frames}
        p10, med, p90 = (float(x) for x in np.percentile(r, (10, 50, 90)))
        within = float(np.mean((r >= 0.5) & (r <= 2.0)))
        return {"windows": int(len(r)), "window_frames": self.window_frames, "median": med, "p10": p10, "p90": p90,
                "within_2x": within}


def motion_ratios(ref_positions: np.ndarray, est_positions: np.ndarray, window_frames: int = 30,
                  min_displacement: float = 0.02) -> MotionRatios:
    """Ratios |p_est[i+w] - p_est[i]| / |p_ref[i+w] - p_ref[i]| for windows of ``window_frames`` associated poses
    (every ``window_frames // 2``), skipping windows where the reference moves less than ``min_displacement``
    (its units) since their ratio is noise. ``est_positions`` must already be aligned (and scaled) onto the
    reference: 1 is a consistent scale, 0.1 a map shrunk tenfold there."""
    P = np.asarray(est_positions, np.float64).reshape(-1, 3)
    G = np.asarray(ref_positions, np.float64).reshape(-1, 3)
    if len(P) != len(G):
        raise ValueError(f"motion_ratios: {len(P)} estimated against {len(G)} reference positions")
    w = max(int(window_frames), 1)
    out = []
    for s in range(0, len(P) - w, max(w // 2, 1)):
        lg = float(np.linalg.norm(G[s + w] - G[s]))
        if lg >= min_displacement:
            out.append(float(np.linalg.norm(P[s + w] - P[s])) / lg)
    return MotionRatios(np.array(out), w)


def scale_report(ref_positions: np.ndarray, est_positions: np.ndarray) -> dict:
    """``rmse_standing_still`` and the ``motion_ratio`` summary of an aligned estimate, as ``summary.json`` and
    ``dm-vo eval ate`` report them."""
    return {"rmse_standing_still": stationary_rmse(ref_positions),
            "motion_ratio": motion_ratios(ref_positions, est_positions).summary()}


def scale_warning(ratios: dict, rmse: float, standing_still: float) -> str | None:
    """A one-line warning when the estimate's motion disagrees with the reference's over most windows (median
    ratio outside [0.5, 2], or fewer than half the windows within 2x): its ATE then says little."""
    if not ratios.get("windows"):
        return None
    med, within = ratios["median"], ratios["within_2x"]
    if 0.5 <= med <= 2.0 and within >= 0.5:
        return None
    return (f"the estimated motion is {med:.2g}x the ground truth's over {ratios['window_frames']}-frame windows "
            f"(median; {100 * within:.0f} % of {ratios['windows']} windows within 2x): the map scale drifted, and "
            f"the ATE ({1000 * rmse:.1f} mm) should be read against standing still ({1000 * standing_still:.1f} mm)")
