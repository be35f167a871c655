"""ScanNet end-to-end orchestration with an injected fake runner (fast), plus real `dm-vo run` / Ray (slow)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from dm_vo.errors import DmVoError
from dm_vo.eval.scannet_e2e import (
    RunOutcome,
    SceneJob,
    evaluate_scene,
    make_jobs,
    parse_scene_list,
    read_scannet_gt,
    run_command,
    run_scenes,
    subsampled_view,
    write_reports,
)
from dm_vo.geometry.transforms import make_pose
from dm_vo.trajectory_io import Trajectory, write_tum


def _write_scene(root: Path, name: str, n: int = 40, invalid=(7,)) -> Path:
    d = root / name
    (d / "pose").mkdir(parents=True)
    (d / "color").mkdir()
    for i in range(n):
        s = i / 30.0
        T = make_pose(np.eye(3), [np.cos(s), np.sin(s), 0.1 * s])
        if i in invalid:
            T = np.full((4, 4), -np.inf)
        np.savetxt(d / "pose" / f"{i}.txt", T)
        (d / "color" / f"{i}.jpg").write_bytes(b"")  # the fake runner never reads images
    return d


def fake_runner(job: SceneJob) -> RunOutcome:
    """Stands in for `dm-vo run`: GT poses + 1 cm noise, dropping every 10th frame (a tracking failure)."""
    if "broken" in job.scene:
        return RunOutcome(1, 0.1, "Traceback...\ndm-vo run: error: scene is broken; fix it\n")
    gt, _ = read_scannet_gt(job.scene_dir, job.fps, job.step, job.max_frames)
    rng = np.random.default_rng(0)
    keep = np.arange(len(gt)) % 10 != 9
    poses = gt.poses[keep].copy()
    poses[:, :3, 3] += rng.normal(scale=0.01, size=(len(poses), 3))
    out = Path(job.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_tum(out / "trajectory.tum", Trajectory(gt.timestamps[keep], poses))
    (out / "summary.json").write_text(json.dumps({"fps": 12.5}))
    return RunOutcome(0, 2.0, "")


def test_read_scannet_gt_selection_and_invalid_poses(tmp_path):
    d = _write_scene(tmp_path, "scene0000_00", n=40, invalid=(7,))
    gt, n = read_scannet_gt(d)
    assert n == 40 and len(gt) == 39
    np.testing.assert_allclose(gt.timestamps[:3], [0, 1 / 30, 2 / 30])
    gt2, n2 = read_scannet_gt(d, step=3, max_frames=5)
    assert n2 == 5
    np.testing.assert_allclose(gt2.timestamps * 30, [0, 3, 6, 9, 12])
    with pytest.raises(DmVoError, match="no ground-truth poses"):
        read_scannet_gt(tmp_path)


def test_run_command_runs_the_library_scene_run_in_a_child():
    job = SceneJob("s", "/data/s", "/out/s/run", matcher="sift", step=2, max_frames=50, config="vo.yaml")
    cmd = run_command(job)
    assert cmd[:3] == [sys.executable, "-m", "dm_vo.eval.scene_run"] and len(cmd) == 4
    assert json.loads(cmd[3]) == {"scene_dir": "/data/s", "out_dir": "/out/s/run", "matcher": "sift",
                                  "max_frames": 50, "config": "vo.yaml", "no_depth": False}
    assert json.loads(run_command(job, "/tmp/view")[3])["scene_dir"] == "/tmp/view"


def test_scene_run_child_reports_user_errors_on_one_line(tmp_path):
    import subprocess

    job = {"scene_dir": str(tmp_path / "missing"), "out_dir": str(tmp_path / "run"), "matcher": "sift"}
    proc = subprocess.run(run_command(SceneJob("s", job["scene_dir"], job["out_dir"], matcher="sift")),
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1 and "missing: no such file or directory" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and not (tmp_path / "run").exists()
    proc = subprocess.run([sys.executable, "-m", "dm_vo.eval.scene_run", '{"bogus": 1}'], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 2 and "bad job" in proc.stderr


def test_subsampled_view_keeps_frame_numbers(tmp_path):
    d = _write_scene(tmp_path, "scene0000_00", n=10, invalid=())
    (d / "intrinsic").mkdir()
    view = subsampled_view(d, tmp_path / "view", 3)
    assert sorted(int(p.stem) for p in (view / "color").iterdir()) == [0, 3, 6, 9]
    assert sorted(int(p.stem) for p in (view / "pose").iterdir()) == [0, 3, 6, 9]
    assert (view / "intrinsic").is_dir()
    gt_view, _ = read_scannet_gt(view)
    gt_sel, _ = read_scannet_gt(d, step=3)
    np.testing.assert_allclose(gt_view.timestamps, gt_sel.timestamps)


def test_scene_scoring_with_fake_runner(tmp_path):
    scans = tmp_path / "scans"
    _write_scene(scans, "scene0001_00")
    job = make_jobs(scans, ["scene0001_00"], tmp_path / "out", matcher="sift")[0]
    from dm_vo.viz.plots import plot_scene_ate

    r = evaluate_scene(job, fake_runner, plot_scene_ate)
    assert r["status"] == "ok", r
    assert r["ate"]["rmse"] == pytest.approx(0.01 * np.sqrt(3), rel=0.35)
    # 40 frames selected (one without a valid GT pose), the fake dropped 3 of the 39 -> 36 estimated poses
    assert r["tracking_rate"] == pytest.approx(36 / 40)
    assert r["fps"] == 12.5
    assert r["rpe_trans"]["rmse"] > 0 and r["rpe_rot_deg"]["rmse"] == pytest.approx(0, abs=1e-6)
    sdir = tmp_path / "out" / "scene0001_00"
    assert (sdir / "trajectory_plot.png").stat().st_size > 1000
    assert (sdir / "ate_over_time.png").is_file()
    assert json.loads((sdir / "metrics.json").read_text())["scene"] == "scene0001_00"


def test_run_scenes_process_pool_reports_and_failures(tmp_path):
    scans = tmp_path / "scans"
    for s in ("scene0001_00", "scene0002_00", "scene0003_broken"):
        _write_scene(scans, s)
    (tmp_path / "list.txt").write_text("scene0001_00\n# comment\nscene0002_00\nscene0003_broken\n")
    scenes = parse_scene_list(str(tmp_path / "list.txt"), scans)
    jobs = make_jobs(scans, scenes, tmp_path / "out", matcher="sift", step=2)
    results = run_scenes(jobs, workers=2, runner=fake_runner, progress=False)
    assert [r["scene"] for r in results] == scenes  # input order kept
    assert [r["status"] for r in results] == ["ok", "ok", "failed"]
    assert "scene is broken" in results[2]["error"]
    assert not (tmp_path / "out" / "scene0001_00" / "trajectory_plot.png").exists()  # no plotter, no figures
    paths = write_reports(results, tmp_path / "out", {"matcher": "sift"})
    md = paths["md"].read_text()
    assert "| scene0001_00 | ok | 20 |" in md and "scene0003_broken | failed" in md
    rows = paths["csv"].read_text().splitlines()
    assert rows[0].startswith("scene,status,frames,tracking_rate,fps,ate.rmse") and len(rows) == 4
    data = json.loads(paths["json"].read_text())
    assert data["aggregate"]["ok"] == 2 and data["aggregate"]["failed"] == 1
    inline = run_scenes(jobs[:1], workers=1, runner=fake_runner, progress=False)
    assert inline[0]["ate"]["rmse"] == pytest.approx(results[0]["ate"]["rmse"])


def test_scene_list_errors(tmp_path):
    with pytest.raises(DmVoError, match="scans directory"):
        parse_scene_list("a", tmp_path / "missing")
    (tmp_path / "scene_a").mkdir()
    assert parse_scene_list("all", tmp_path) == ["scene_a"]
    with pytest.raises(DmVoError, match="not found: scene_b"):
        parse_scene_list("scene_a,scene_b", tmp_path)


def test_missing_trajectory_is_reported_not_raised(tmp_path):
    scans = tmp_path / "scans"
    _write_scene(scans, "scene0004_00")
    job = make_jobs(scans, ["scene0004_00"], tmp_path / "out")[0]
    r = evaluate_scene(job, lambda j: RunOutcome(0, 1.0, ""))
    assert r["status"] == "failed" and "no trajectory" in r["error"]


@pytest.mark.slow
def test_ray_local(tmp_path, monkeypatch):
    pytest.importorskip("ray")
    monkeypatch.setenv("PYTHONPATH", str(Path(__file__).parent))  # Ray workers must import this fake runner
    scans = tmp_path / "scans"
    for s in ("scene0001_00", "scene0002_00"):
        _write_scene(scans, s)
    jobs = make_jobs(scans, ["scene0001_00", "scene0002_00"], tmp_path / "out", plots=False)
    results = run_scenes(jobs, ray_address="local", runner=fake_runner, progress=False)
    assert [r["status"] for r in results] == ["ok", "ok"], results


@pytest.mark.slow
def test_end_to_end_real_dm_vo_run(tmp_path):
    """`dm-vo synth --format scannet` then `dm-vo eval scannet` with the real `dm-vo run` subprocess."""
    root = Path(__file__).resolve().parents[1]
    if not (root / "apps" / "cmd_run.py").is_file() or not (root / "apps" / "cmd_synth.py").is_file():
        pytest.skip("apps/cmd_run.py or apps/cmd_synth.py not present yet")
    from apps.cli import main

    scans = tmp_path / "scans"
    assert main(["synth", str(scans / "scene_synth_00"), "--format", "scannet", "--frames", "30"]) == 0
    out = tmp_path / "eval"
    rc = main(["eval", "scannet", "--scans", str(scans), "--scenes", "scene_synth_00", "--out", str(out),
               "--matcher", "sift", "--workers", "1"])
    data = json.loads((out / "report.json").read_text())
    assert rc == 0, data
    r = data["scenes"][0]
    assert r["status"] == "ok", r
    assert r["ate"]["rmse"] < 0.5 and 0 < r["tracking_rate"] <= 1
    assert (out / "scene_synth_00" / "trajectory_plot.png").is_file()
