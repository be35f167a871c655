"""Figure of the motion prior for docs/vo.md: one run of the frontend on a sequence with ground truth, every
frame's position error before and after ``smoothing``, each under its own alignment.

    python -m apps.smoothing_figure ../shared/data/tum_fr1_xyz --out docs/img/smoothing_fr1.png
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

from dm_vo.eval.trajectory_metrics import evaluate_ape
from dm_vo.sources import open_source
from dm_vo.tracking.results import FrameObserver, FrontendReport
from dm_vo.trajectory_io import Trajectory
from dm_vo.viz.plots import plot_smoothing
from dm_vo.vo_runner import run_sequence


class _Report(FrameObserver):
    """Keeps the run's final report (its trajectory has the poses before and after the prior)."""

    report: FrontendReport | None = None

    def on_finish(self, report: FrontendReport) -> None:
        self.report = report


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("source")
    p.add_argument("--out", default="docs/img/smoothing_fr1.png")
    p.add_argument("--matcher", default="sift")
    p.add_argument("--max-frames", type=int, default=0)
    a = p.parse_args(argv)
    grab = _Report()
    with tempfile.TemporaryDirectory() as tmp:  # the same run as `dm-vo run SOURCE --matcher M` (outputs dropped)
        run_sequence(open_source(a.source), Path(tmp) / "run", matcher=a.matcher,
                     config={"max_frames": a.max_frames, "rerun": {"enabled": False}}, progress=False,
                     observers=[grab])
    report = grab.report
    traj = report.trajectory
    have = [i for i, g in enumerate(traj.gt_poses) if g is not None]
    if traj.unsmoothed_poses is None or len(have) < 3:
        print(f"{a.source}: no ground truth or nothing smoothed", file=sys.stderr)
        return 1
    t = traj.timestamps[have]
    ref = Trajectory(t, np.stack([traj.gt_poses[i] for i in have]))
    mode = "sim3" if report.mono else "se3"
    errs = {}
    for name, poses in (("before", traj.unsmoothed_poses[have]), ("after", traj.poses[have])):
        res = evaluate_ape(ref, Trajectory(t, poses), align_mode=mode, sync=False)  # each under its own alignment
        errs[name] = res.est.positions - res.ref.positions
        print(f"{name}: ATE {mode} {1000 * res.stats['rmse']:.2f} mm")
    is_kf = np.isin(t, traj.kf_timestamps)
    kind = "monocular Sim(3)" if report.mono else "RGB-D SE(3)"
    plot_smoothing(a.out, t, errs["before"], errs["after"], is_kf,
                   f"{Path(a.source).name}: {a.matcher}, {kind}, {len(have)} frames")
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
