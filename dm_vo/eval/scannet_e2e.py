"""ScanNet end-to-end evaluation: run VO on each scene as ``dm-vo run`` does, then score its trajectory against GT.

Each scene runs in its own subprocess (``dm_vo.eval.scene_run``: ``run_scene`` in a fresh interpreter) so a crash
or a leak in one scene cannot affect another; scenes run in parallel on a local process pool, or as Ray tasks on a
cluster (``ray_address``; scene and output paths must then be visible to every node, e.g. a shared filesystem).

Scene layout (ScanNet export, as the SensReader writes it): ``SCENE/color/N.jpg``, ``SCENE/depth/N.png``,
``SCENE/pose/N.txt`` (4x4 camera-to-world), ``SCENE/intrinsic/intrinsic_color.txt``; the ``frame-NNNNNN.pose.txt``
naming is read too. Frame N has time N / fps (ScanNet has no stamps; 30 Hz by default, as the scannet source).
Poses that are not finite (ScanNet marks lost tracking with -inf) are skipped.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import re
import subprocess
import time
import traceback
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from dm_vo.atomic import write_text_atomic
from dm_vo.errors import DmVoError
from dm_vo.trajectory_io import Trajectory, read_tum

PACKAGE_ROOT = Path(__file__).resolve().parents[2]  # the directory holding this dm_vo (the child imports the same)


@dataclass
class SceneJob:
    scene: str
    scene_dir: str
    out_dir: str  # where the run writes trajectory.tum + summary.json
    matcher: str = "deepmatcher"
    step: int = 1
    max_frames: int | None = None
    fps: float = 30.0
    config: str | None = None  # VO config YAML merged over the defaults (as dm-vo run --config)
    no_depth: bool = False  # monocular (as dm-vo run --no-depth)
    timeout_s: float | None = None
    align: str = "auto"  # auto: sim3 when the run's summary says monocular, else se3
    rpe_delta: float = 1.0
    rpe_unit: str = "frames"
    max_diff: float = 0.01
    plots: bool = True


@dataclass
class RunOutcome:
    returncode: int
    wall_s: float
    log_tail: str = ""


Runner = Callable[[SceneJob], RunOutcome]
# (scene output dir, scene, matcher, GT positions [N,3], the APE result, alignment) -> the plot files written;
# dm_vo.viz.plots.plot_scene_ate is the one the CLI passes (eval computes numbers, viz draws them)
ScenePlotter = Callable[[Path, str, str, np.ndarray, object, str], list]


def run_command(job: SceneJob, scene_dir: str | None = None) -> list[str]:
    """The child-process command line of a job (``scene_dir``: the subsampled view when step > 1)."""
    from dm_vo.eval.scene_run import child_command

    return child_command({"scene_dir": scene_dir or job.scene_dir, "out_dir": job.out_dir, "matcher": job.matcher,
                          "max_frames": job.max_frames, "config": job.config, "no_depth": job.no_depth})


def subsampled_view(scene_dir: str | os.PathLike, view_dir: str | os.PathLike, step: int) -> Path:
    """A ScanNet-layout directory of symlinks to every ``step``-th frame (frame numbers, hence timestamps, kept).

    The VO run has no frame-step option, so frame subsampling is done on the input side.
    """
    src, view = Path(scene_dir).resolve(), Path(view_dir)
    frames = sorted((int(p.stem), p) for p in (src / "color").iterdir() if p.stem.isdigit())
    if not frames:
        raise DmVoError(f"{src}: no colour frames color/<i>.jpg to subsample; is this a ScanNet export?")
    keep = {i for i, _ in frames[::step]}
    if view.exists():
        import shutil

        shutil.rmtree(view)
    for sub in ("color", "depth", "pose"):
        if not (src / sub).is_dir():
            continue
        (view / sub).mkdir(parents=True, exist_ok=True)
        for p in (src / sub).iterdir():
            if p.stem.isdigit() and int(p.stem) in keep:
                (view / sub / p.name).symlink_to(p)
    if (src / "intrinsic").exists():
        (view / "intrinsic").symlink_to(src / "intrinsic")
    return view


def subprocess_runner(job: SceneJob) -> RunOutcome:
    """Run VO on one scene in a child process (the production runner); its output goes to ``<out_dir>.log``."""
    log_path = Path(job.out_dir).with_name(Path(job.out_dir).name + ".log")
    log_path.parent.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ)
    env["PYTHONPATH"] = str(PACKAGE_ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env.setdefault("MALLOC_ARENA_MAX", "2")  # as dm-vo run caps them (flat RSS on long runs, docs/vo.md)
    scene_dir = None
    if job.step > 1:
        scene_dir = str(subsampled_view(job.scene_dir, Path(job.out_dir).with_name("input_view"), job.step))
    t0 = time.perf_counter()
    with open(log_path, "w") as log:
        try:
            proc = subprocess.run(run_command(job, scene_dir), stdout=log, stderr=subprocess.STDOUT, env=env,
                                  timeout=job.timeout_s)
            rc = proc.returncode
        except subprocess.TimeoutExpired:
            rc = 124
    wall = time.perf_counter() - t0
    tail = log_path.read_text(errors="replace")[-2000:] if log_path.exists() else ""
    return RunOutcome(rc, wall, tail)


def _frame_index(name: str) -> int | None:
    m = re.findall(r"\d+", name)
    return int(m[-1]) if m else None


def read_scannet_gt(scene_dir: str | os.PathLike, fps: float = 30.0, step: int = 1,
                    max_frames: int | None = None) -> tuple[Trajectory, int]:
    """Ground truth of a ScanNet export scene as a Trajectory (t = index / fps), with the same frame selection
    the run uses (every ``step``-th frame from the first, at most ``max_frames``).

    Returns (trajectory of the finite poses, number of selected frames including those without a valid pose).
    """
    scene_dir = Path(scene_dir)
    files = sorted((scene_dir / "pose").glob("*.txt")) if (scene_dir / "pose").is_dir() else []
    if not files:
        files = sorted(scene_dir.glob("**/frame-*.pose.txt"))
    if not files:
        raise DmVoError(f"{scene_dir}: no ground-truth poses (pose/N.txt or frame-N.pose.txt); is this a ScanNet "
                        "export scene?")
    indexed = sorted((idx, f) for f in files if (idx := _frame_index(f.name.split(".")[0])) is not None)
    indexed = indexed[::step]
    if max_frames is not None:
        indexed = indexed[:max_frames]
    ts, poses = [], []
    for idx, f in indexed:
        try:
            T = np.loadtxt(f, dtype=np.float64).reshape(4, 4)
        except ValueError:
            raise DmVoError(f"{f}: expected a 4x4 pose matrix; check the export") from None
        if np.all(np.isfinite(T)):
            ts.append(idx / fps)
            poses.append(T)
    if not poses:
        raise DmVoError(f"{scene_dir}: every ground-truth pose is invalid (inf); pick another scene")
    return Trajectory(np.array(ts), np.stack(poses)), len(indexed)


def _nan_to_none(d):
    if isinstance(d, dict):
        return {k: _nan_to_none(v) for k, v in d.items()}
    if isinstance(d, list):
        return [_nan_to_none(v) for v in d]
    if isinstance(d, float) and not math.isfinite(d):
        return None
    return d


def score_scene(job: SceneJob, outcome: RunOutcome, plotter: ScenePlotter | None = None) -> dict:
    """Read a finished run's outputs and compute ATE / RPE / tracking rate / fps (+ ``plotter``'s plots)."""
    from dm_vo.eval.trajectory_metrics import associate, evaluate_ape, evaluate_rpe

    out = Path(job.out_dir)
    sdir = out.parent  # metrics and plots sit beside the run's own output directory
    res: dict = {"scene": job.scene, "status": "ok", "error": None, "wall_s": outcome.wall_s,
                 "returncode": outcome.returncode, "matcher": job.matcher}
    if outcome.returncode != 0:
        last = [ln for ln in outcome.log_tail.strip().splitlines() if ln.strip()]
        raise DmVoError(f"the scene's VO run exited with {outcome.returncode}: {last[-1] if last else 'no output'}")
    summary_path, traj_path = out / "summary.json", out / "trajectory.tum"
    if not traj_path.is_file():
        raise DmVoError(f"{traj_path}: the run wrote no trajectory")
    summary = json.loads(summary_path.read_text()) if summary_path.is_file() else {}
    res["summary"] = summary
    gt, n_selected = read_scannet_gt(job.scene_dir, job.fps, job.step, job.max_frames)
    est = read_tum(traj_path)
    n_frames = int(summary.get("frames") or summary.get("num_frames") or n_selected)
    _, est_matched = associate(gt, est, job.max_diff)
    res["frames"] = n_frames
    res["poses_estimated"] = len(est)
    res["poses_with_gt"] = len(est_matched)
    rate = summary.get("tracking_rate")
    if rate is None and summary.get("tracked_frames") is not None and summary.get("frames"):
        rate = summary["tracked_frames"] / summary["frames"]
    res["tracking_rate"] = float(rate) if rate is not None else min(1.0, len(est) / max(n_frames, 1))
    fps = summary.get("fps")
    res["fps"] = float(fps) if fps is not None else (n_frames / outcome.wall_s if outcome.wall_s > 0 else None)
    align_mode = job.align
    if align_mode == "auto":  # monocular runs have no metric scale
        align_mode = "sim3" if summary.get("mode") == "monocular" else "se3"
    ape = evaluate_ape(gt, est, align_mode, max_diff=job.max_diff)
    res["ate"] = ape.stats
    res["align"] = align_mode
    res["scale"] = ape.scale
    try:
        rpe_t = evaluate_rpe(gt, est, job.rpe_delta, job.rpe_unit, "none", "trans", max_diff=job.max_diff)
        rpe_r = evaluate_rpe(gt, est, job.rpe_delta, job.rpe_unit, "none", "angle_deg", max_diff=job.max_diff)
        res["rpe_trans"], res["rpe_rot_deg"] = rpe_t.stats, rpe_r.stats
    except DmVoError as e:  # too few poses for the delta: ATE is still meaningful
        res["rpe_trans"] = res["rpe_rot_deg"] = None
        res["rpe_error"] = str(e)
    res["rpe_delta"] = f"{job.rpe_delta:g} {job.rpe_unit}"
    if job.plots and plotter is not None:
        full_gt, _ = read_scannet_gt(job.scene_dir, job.fps, 1, None)
        res["plots"] = [str(p) for p in plotter(sdir, job.scene, job.matcher, full_gt.positions, ape, align_mode)]
    write_text_atomic(sdir / "metrics.json", json.dumps(_nan_to_none(res), indent=2))
    return res


def evaluate_scene(job: SceneJob, runner: Runner = subprocess_runner, plotter: ScenePlotter | None = None) -> dict:
    """Run and score one scene; never raises (failures come back as status 'failed' with a message)."""
    t0 = time.perf_counter()
    try:
        outcome = runner(job)
        return _nan_to_none(score_scene(job, outcome, plotter))
    except DmVoError as e:
        return {"scene": job.scene, "status": "failed", "error": str(e), "wall_s": time.perf_counter() - t0,
                "matcher": job.matcher}
    except Exception as e:  # a bug must not take the other scenes down; keep the type for the report
        return {"scene": job.scene, "status": "failed", "error": f"{type(e).__name__}: {e}",
                "traceback": traceback.format_exc(limit=5), "wall_s": time.perf_counter() - t0,
                "matcher": job.matcher}


def parse_scene_list(scenes: str, scans_dir: str | os.PathLike) -> list[str]:
    """Scenes from a comma-separated list, a text file (one a line, # comments), or 'all' (every subdirectory)."""
    scans_dir = Path(scans_dir)
    if not scans_dir.is_dir():
        raise DmVoError(f"{scans_dir}: scans directory not found; pass --scans pointing at the ScanNet export")
    if scenes == "all":
        names = sorted(p.name for p in scans_dir.iterdir() if p.is_dir())
    elif Path(scenes).is_file():
        names = [ln.split("#")[0].strip() for ln in Path(scenes).read_text().splitlines()]
        names = [n for n in names if n]
    else:
        names = [s.strip() for s in scenes.split(",") if s.strip()]
    if not names:
        raise DmVoError(f"scene list '{scenes}' is empty; pass names like scene0707_00,scene0708_00 or a file")
    missing = [n for n in names if not (scans_dir / n).is_dir()]
    if missing:
        raise DmVoError(f"{scans_dir}: scene(s) not found: {', '.join(missing[:5])}; check --scenes")
    return names


def run_scenes(jobs: list[SceneJob], workers: int = 1, ray_address: str | None = None,
               runner: Runner = subprocess_runner, progress: bool = True,
               plotter: ScenePlotter | None = None) -> list[dict]:
    """Evaluate every job: inline (workers <= 1), on a local process pool, or as Ray tasks; ``plotter`` draws each
    scene's figures (None: no figures)."""
    results: list[dict] = []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(jobs), desc="scenes", unit="scene")

    def done(r: dict) -> None:
        results.append(r)
        if bar is not None:
            bar.set_postfix_str(f"{r['scene']}: {r['status']}")
            bar.update(1)

    if ray_address:
        for r in _run_with_ray(jobs, ray_address, runner, plotter):
            done(r)
    elif workers <= 1 or len(jobs) <= 1:
        for job in jobs:
            done(evaluate_scene(job, runner, plotter))
    else:
        with ProcessPoolExecutor(max_workers=min(workers, len(jobs))) as pool:
            futs = [pool.submit(evaluate_scene, job, runner, plotter) for job in jobs]
            for f in as_completed(futs):
                done(f.result())
    if bar is not None:
        bar.close()
    order = {j.scene: i for i, j in enumerate(jobs)}
    return sorted(results, key=lambda r: order.get(r["scene"], 0))


def _run_with_ray(jobs: list[SceneJob], address: str, runner: Runner, plotter: ScenePlotter | None = None):
    try:
        import ray
    except ImportError:
        raise DmVoError("--ray: the ray package is not installed; `pip install ray` (or dm-vo[ray]) or drop --ray") from None
    # Workers import dm_vo (and the runner) from this checkout plus whatever PYTHONPATH the caller has.
    pypath = str(PACKAGE_ROOT) + (os.pathsep + os.environ["PYTHONPATH"] if os.environ.get("PYTHONPATH") else "")
    env = {"env_vars": {"PYTHONPATH": pypath}}
    started = False
    if not ray.is_initialized():
        try:
            if address == "local":
                ray.init(runtime_env=env, include_dashboard=False, log_to_driver=False)
            else:
                ray.init(address=address, runtime_env=env, log_to_driver=False)
        except Exception as e:
            raise DmVoError(f"--ray {address}: cannot connect to a Ray cluster ({type(e).__name__}: {e}); check the "
                            "address (ray://host:10001 or auto), or use 'local'") from None
        started = True
    try:
        task = ray.remote(num_cpus=1)(evaluate_scene)
        refs = [task.remote(job, runner, plotter) for job in jobs]
        pending = list(refs)
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            for r in ready:
                yield ray.get(r)
    finally:
        if started:
            ray.shutdown()


REPORT_COLUMNS = [
    ("scene", "scene"), ("status", "status"), ("frames", "frames"), ("tracking_rate", "tracking"),
    ("fps", "fps"), ("ate.rmse", "ATE rmse [m]"), ("ate.mean", "ATE mean"), ("ate.median", "ATE median"),
    ("ate.max", "ATE max"), ("rpe_trans.rmse", "RPE trans rmse [m]"), ("rpe_rot_deg.rmse", "RPE rot rmse [deg]"),
    ("scale", "scale"), ("wall_s", "wall [s]"), ("error", "error"),
]


def _get(d: dict, dotted: str):
    for part in dotted.split("."):
        if not isinstance(d, dict):
            return None
        d = d.get(part)
    return d


def _fmt(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return f"{v:.4f}" if abs(v) < 1000 else f"{v:.1f}"
    return str(v)


def aggregate(results: list[dict]) -> dict:
    ok = [r for r in results if r.get("status") == "ok"]
    agg = {"scenes": len(results), "ok": len(ok), "failed": len(results) - len(ok)}
    for key in ("ate.rmse", "rpe_trans.rmse", "rpe_rot_deg.rmse", "tracking_rate", "fps"):
        vals = [v for r in ok if (v := _get(r, key)) is not None]
        agg[f"mean {key}"] = float(np.mean(vals)) if vals else None
    return agg


def write_reports(results: list[dict], out_dir: str | os.PathLike, config: dict | None = None) -> dict[str, Path]:
    """report.md (table), report.csv and report.json in ``out_dir``, each written atomically."""
    out_dir = Path(out_dir)
    agg = aggregate(results)
    header = [label for _, label in REPORT_COLUMNS]
    md = ["# ScanNet end-to-end evaluation", ""]
    if config:
        md += [", ".join(f"{k}: {v}" for k, v in config.items()), ""]
    md += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for r in results:
        md.append("| " + " | ".join(_fmt(_get(r, k)).replace("|", "/") for k, _ in REPORT_COLUMNS) + " |")
    md += ["", "Mean over successful scenes: " + ", ".join(f"{k} = {_fmt(v)}" for k, v in agg.items())]
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow([k for k, _ in REPORT_COLUMNS])
    for r in results:
        w.writerow([_fmt(_get(r, k)) for k, _ in REPORT_COLUMNS])
    paths = {"md": out_dir / "report.md", "csv": out_dir / "report.csv", "json": out_dir / "report.json"}
    write_text_atomic(paths["md"], "\n".join(md) + "\n")
    write_text_atomic(paths["csv"], buf.getvalue())
    write_text_atomic(paths["json"], json.dumps(_nan_to_none({"config": config or {}, "aggregate": agg,
                                                              "scenes": results}), indent=2, default=str))
    return paths


def make_jobs(scans_dir: str | os.PathLike, scenes: list[str], out_dir: str | os.PathLike, **kw) -> list[SceneJob]:
    scans_dir, out_dir = Path(scans_dir), Path(out_dir)
    return [SceneJob(scene=s, scene_dir=str(scans_dir / s), out_dir=str(out_dir / s / "run"), **kw) for s in scenes]


__all__ = ["SceneJob", "RunOutcome", "subprocess_runner", "run_command", "read_scannet_gt", "score_scene",
           "evaluate_scene", "run_scenes", "subsampled_view", "write_reports", "parse_scene_list", "make_jobs", "aggregate", "asdict"]
