"""Figure of one local bundle adjustment window for docs/vo.md: runs the frontend with ``local_ba`` on a synthetic
RGB-D sequence (exact ground truth) and plots the last window solve.

    python -m apps.local_ba_figure --out docs/img/local_ba_window.png
"""

from __future__ import annotations

import argparse

from dm_vo.local_ba import LocalBAConfig
from dm_vo.matchers import create_matcher
from dm_vo.synth.generate import generate_sequence
from dm_vo.tracking.frontend import Frontend
from dm_vo.viz.local_ba_plot import plot_window


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="docs/img/local_ba_window.png")
    p.add_argument("--frames", type=int, default=80)
    p.add_argument("--seed", type=int, default=3)
    p.add_argument("--no-depth", action="store_true", help="monocular run")
    a = p.parse_args(argv)
    frames = generate_sequence(a.frames, size=(320, 240), seed=a.seed, speed=1.0, textures="procedural")
    fe = Frontend(create_matcher("sift", contrast_threshold=0.01), local_ba=LocalBAConfig(enabled=True))
    if a.no_depth:
        fe.cfg.use_depth = False
    gt_of_kf: dict[int, object] = {}
    for f in frames:
        for ev in fe.process(f).keyframes:
            gt_of_kf[ev.kf_id] = f.gt_pose
    res = fe.local_ba.last
    if res is None:
        print("no local BA solve in this run (too few keyframes)")
        return 1
    # The VO map frame is the first keyframe's camera: ground truth moved into it.
    import numpy as np

    from dm_vo.geometry.transforms import invert_pose

    g0 = invert_pose(gt_of_kf[min(gt_of_kf)])
    gt = {k: g0 @ g for k, g in gt_of_kf.items() if g is not None}
    plot_window(a.out, res, gt if not a.no_depth else None,
                title=f"local BA window after keyframe {max(res.poses)} (synthetic RGB-D, seed {a.seed})")
    err_b = [np.linalg.norm(res.start_poses[k][:3, 3] - gt[k][:3, 3]) for k in res.poses if k in gt]
    err_a = [np.linalg.norm(res.poses[k][:3, 3] - gt[k][:3, 3]) for k in res.poses if k in gt]
    print(f"wrote {a.out}: {len(res.poses)} optimised, {len(res.fixed)} fixed keyframes, {res.stats}; window position "
          f"error before/after BA (no alignment) {1000 * np.mean(err_b):.2f} / {1000 * np.mean(err_a):.2f} mm")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
