"""dm_vo.viz.plots writes complete PNGs (atomically) for trajectories, errors over time and AUC curves."""

from __future__ import annotations

import numpy as np

from dm_vo.viz.plots import plot_auc_curves, plot_error_over_time, plot_trajectories, write_recall_curves

PNG = b"\x89PNG\r\n\x1a\n"


def test_plots_write_pngs(tmp_path):
    t = np.linspace(0, 10, 100)
    gt = np.c_[np.cos(t), np.sin(t), 0.1 * t]
    est = gt + 0.01
    p = plot_trajectories(tmp_path / "a" / "traj.png", gt, est, title="x")
    assert p.read_bytes()[:8] == PNG
    p = plot_trajectories(tmp_path / "traj_nogt.png", None, est)
    assert p.read_bytes()[:8] == PNG
    p = plot_error_over_time(tmp_path / "err.png", t, np.abs(np.sin(t)), {"rmse": 0.7, "mean": 0.6})
    assert p.read_bytes()[:8] == PNG
    p = plot_auc_curves(tmp_path / "auc.png", {"a": [1.0, 3.0, None, 30.0], "b": [float("inf")]})
    assert p.read_bytes()[:8] == PNG
    # no temporary files left behind
    assert sorted(x.name for x in tmp_path.iterdir()) == ["a", "auc.png", "err.png", "traj_nogt.png"]


def test_recall_curves_are_written_per_set(tmp_path) -> None:
    names = [["a", "b"], ["b", "c"]]
    results = {"tum": {"deepmatcher": {"pair_names": names, "errors": [2.0, None]},
                       "sift": {"pair_names": names, "errors": [4.0, 8.0]}},
               "scannet15": {"sift": {"pair_names": names, "errors": [None, None]}}}
    paths = write_recall_curves(results, tmp_path / "eval.json")
    assert [p.name for p in paths] == ["eval_tum.png", "eval_scannet15.png"]
    assert all(p.stat().st_size > 1000 for p in paths)
