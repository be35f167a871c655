"""Motion ratios and the standing-still ATE (dm_vo.eval.motion_scale) on trajectories with a known scale collapse."""

from __future__ import annotations

import numpy as np
import pytest

from dm_vo.eval.motion_scale import motion_ratios, scale_warning, stationary_rmse


def _path(n: int = 120) -> np.ndarray:
    s = np.arange(n) / 30.0
    return np.column_stack((0.3 * np.cos(s), 0.3 * np.sin(s), 0.05 * s))


def test_stationary_rmse_is_the_spread_about_the_mean():
    P = np.array([[0.0, 0, 0], [2.0, 0, 0], [0, 2.0, 0], [2.0, 2.0, 0]])
    assert stationary_rmse(P) == pytest.approx(np.sqrt(2.0))
    assert stationary_rmse(np.zeros((5, 3))) == 0.0


def test_a_consistent_estimate_has_ratios_of_one_and_no_warning():
    G = _path()
    m = motion_ratios(G, G + 1e-4)
    s = m.summary()
    assert s["windows"] == len(m.ratios) == 6 and s["window_frames"] == 30  # starting every 15 poses
    assert s["median"] == pytest.approx(1.0, abs=0.01) and s["within_2x"] == 1.0
    assert scale_warning(s, 0.001, stationary_rmse(G)) is None


def test_a_scale_collapse_shows_in_the_ratios_and_the_warning():
    G = _path()
    P = G.copy()
    P[30:] = P[30] + 0.05 * (G[30:] - G[30])  # the map shrinks twentyfold from pose 30 on
    s = motion_ratios(G, P).summary()
    assert s["windows"] == 6 and s["p10"] == pytest.approx(0.05, abs=0.01)
    assert s["median"] == pytest.approx(0.05, abs=0.01) and s["within_2x"] == pytest.approx(2 / 6)  # 0-30, 15-45
    msg = scale_warning(s, 0.05, stationary_rmse(G))
    assert msg is not None and "map scale drifted" in msg and "standing still" in msg


def test_windows_where_the_reference_hardly_moves_are_skipped():
    G = _path()
    G[:, :] = G[:1]  # the reference stands still: every ratio would be noise
    G[-1] += 1.0
    s = motion_ratios(G, G + np.random.default_rng(0).normal(0, 1e-3, G.shape)).summary()
    assert s["windows"] == 0 and scale_warning(s, 0.01, 0.5) is None
    with pytest.raises(ValueError):
        motion_ratios(G, G[:10])
