"""`dm-vo eval ate|rpe|pairs|scannet` through the real entry point (apps.cli.main)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from apps.cli import main
from dm_vo.geometry.transforms import make_pose
from dm_vo.trajectory_io import Trajectory, write_kitti, write_tum


def _pair_of_trajectories(tmp_path, n=60):
    rng = np.random.default_rng(0)
    t = np.arange(n) / 10.0 + 100.0
    gt = np.stack([make_pose(np.eye(3), [np.cos(s), np.sin(s), 0.1 * s]) for s in t - 100.0])
    est = gt.copy()
    est[:, :3, 3] += rng.normal(scale=0.02, size=(n, 3))
    est[:, :3, 3] += [5.0, 0, 0]  # a frame offset that SE(3) alignment removes
    write_tum(tmp_path / "gt.tum", Trajectory(t, gt))
    write_tum(tmp_path / "est.tum", Trajectory(t + 0.003, est))
    write_kitti(tmp_path / "gt.kitti", Trajectory(t, gt))
    write_kitti(tmp_path / "est.kitti", Trajectory(t, est))
    return tmp_path


def test_eval_ate_and_outputs(tmp_path, capsys):
    d = _pair_of_trajectories(tmp_path)
    out = tmp_path / "res"
    assert main(["eval", "ate", str(d / "gt.tum"), str(d / "est.tum"), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "APE w.r.t. trans (se3 alignment)" in text and "rmse" in text
    res = json.loads((out / "ape.json").read_text())
    assert res["info"]["pairs"] == 60
    assert res["stats"]["rmse"] == pytest.approx(0.02 * np.sqrt(3), rel=0.3)
    assert (out / "trajectories.png").stat().st_size > 1000 and (out / "ape_over_time.png").is_file()
    # what the RMSE alone hides: standing still, and the estimate's motion against the reference's per window
    assert "standing still=" in text and "motion ratio=" in text
    assert res["rmse_standing_still"] > 0.2 and res["motion_ratio"]["median"] == pytest.approx(1.0, abs=0.2)
    # without alignment the 5 m offset dominates
    assert main(["eval", "ate", str(d / "gt.tum"), str(d / "est.tum"), "--align", "none", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["stats"]["rmse"] > 4.9


def test_eval_rpe_kitti_and_units(tmp_path, capsys):
    d = _pair_of_trajectories(tmp_path)
    assert main(["eval", "rpe", str(d / "gt.kitti"), str(d / "est.kitti"), "--delta", "2", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["gt_format"] == "kitti" and res["info"]["synced"] is False and res["info"]["pairs"] == 29
    assert main(["eval", "rpe", str(d / "gt.tum"), str(d / "est.tum"), "--delta", "0.5", "--delta-unit", "m",
                 "--relation", "angle_deg", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["stats"]["max"] < 1e-6  # rotations are identical


def test_eval_errors_are_one_line(tmp_path, capsys):
    d = _pair_of_trajectories(tmp_path)
    rc = main(["eval", "ate", str(d / "gt.tum"), str(tmp_path / "nope.tum")])
    err = capsys.readouterr().err
    assert rc == 1 and "no such trajectory file" in err and "Traceback" not in err and err.count("\n") == 1
    rc = main(["eval", "ate", str(d / "gt.tum"), str(d / "est.tum"), "--offset", "50"])
    assert rc == 1 and "no matching timestamps" in capsys.readouterr().err
    rc = main(["eval", "pairs", "--pairs", str(tmp_path / "none.txt"), "--images", str(tmp_path)])
    assert rc == 1 and "no such pairs file" in capsys.readouterr().err


def test_eval_pairs_cli(tmp_path, capsys):
    from test_eval_pairs import write_pairs  # synthetic two-plane pairs with known pose (tests/ is on sys.path)

    pf, images, _ = write_pairs(tmp_path, 2)
    out = tmp_path / "res"
    assert main(["eval", "pairs", "--pairs", str(pf), "--images", str(images), "--matcher", "orb",
                 "--matcher-option", "n_features=2000", "--out", str(out), "--viz", "1", "--ransac-seeds", "3"]) == 0
    text = capsys.readouterr().out
    assert "| orb | 2 |" in text and "AUC@5" in text and "mean over 3 RANSAC seeds" in text
    res = json.loads((out / "results.json").read_text(), parse_constant=lambda c: pytest.fail(f"non-JSON {c}"))
    assert res["summary"]["num_pairs"] == 2 and len(res["pairs"]) == 2
    assert len(res["errors_by_seed"]) == 3 and "@5" in res["summary"]["auc_seed_mean"]
    assert res["summary"]["auc"]["@20"] > 50
    assert (out / "auc_curve.png").stat().st_size > 1000
    rc = main(["eval", "pairs", "--pairs", str(pf), "--images", str(images), "--matcher", "nope"])
    assert rc == 1 and "unknown matcher" in capsys.readouterr().err


def test_eval_scannet_cli_reports_failures(tmp_path, capsys):
    scans = tmp_path / "scans"
    (scans / "scene0000_00" / "pose").mkdir(parents=True)
    np.savetxt(scans / "scene0000_00" / "pose" / "0.txt", np.eye(4))
    out = tmp_path / "out"
    # the scene has no images, so `dm-vo run` (or its absence) fails: the report says so, exit code 1
    rc = main(["eval", "scannet", "--scans", str(scans), "--scenes", "scene0000_00", "--out", str(out),
               "--matcher", "sift", "--workers", "1", "--timeout", "120"])
    assert rc == 1
    data = json.loads((out / "report.json").read_text())
    assert data["scenes"][0]["status"] == "failed" and data["scenes"][0]["error"]
    assert (out / "report.md").is_file() and (out / "report.csv").is_file()
