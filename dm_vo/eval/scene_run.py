"""One VO run of one evaluation scene, as ``dm-vo run`` makes it, in a child process of its own.

``run_scene`` is the library call (``dm_vo.vo_runner.run_sequence`` on the scene's source, outputs in ``out_dir``);
``python -m dm_vo.eval.scene_run '<job JSON>'`` runs it in a fresh interpreter, so a crash or a leak in one scene
cannot affect another (``dm_vo.eval.scannet_e2e.subprocess_runner``). A user error is one line on stderr, exit 1.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path


def run_scene(scene_dir: str | os.PathLike, out_dir: str | os.PathLike, matcher: str = "deepmatcher",
              max_frames: int | None = None, config: str | None = None, no_depth: bool = False,
              progress: bool = False) -> dict:
    """VO on ``scene_dir`` into ``out_dir`` (trajectory.tum, summary.json, ...) with ``matcher``, at most
    ``max_frames`` frames, the VO config file ``config`` merged over the defaults; returns the run summary."""
    from dm_vo.matchers.auto import choose_matcher
    from dm_vo.output_guard import check_output
    from dm_vo.sources import open_source
    from dm_vo.vo_runner import load_vo_config, run_sequence

    overrides: dict = {"matcher": matcher}
    if max_frames:
        overrides["max_frames"] = int(max_frames)
    if no_depth:
        overrides["frontend"] = {"use_depth": False}
    cfg = load_vo_config(config, overrides, "scene job")
    out = Path(out_dir)
    check_output(out, "run", inputs=[scene_dir, *([config] if config else [])])
    source = open_source(scene_dir)
    print(choose_matcher(cfg.matcher).line(), flush=True)  # run_sequence makes the same choice (summary.json)
    summary = run_sequence(source, out, config=cfg, progress=progress)
    line = {k: summary[k] for k in ("frames", "tracked_frames", "keyframes", "tracking_losses", "fps")}
    print(f"{out}: {json.dumps(line)}", flush=True)
    return summary


def child_command(job: dict) -> list[str]:
    """The command line that runs ``run_scene(**job)`` in a fresh interpreter."""
    return [sys.executable, "-m", "dm_vo.eval.scene_run", json.dumps(job)]


def main(argv: list[str] | None = None) -> int:
    """Child-process entry: one JSON object of ``run_scene`` keyword arguments."""
    from dm_vo.errors import DmVoError
    from matcher.errors import MatcherError

    argv = sys.argv[1:] if argv is None else argv
    try:
        job = json.loads(argv[0]) if len(argv) == 1 else None
        if not isinstance(job, dict):
            raise DmVoError("dm_vo.eval.scene_run: expected one JSON object of run_scene arguments")
        run_scene(**job)
    except (DmVoError, MatcherError) as e:
        print(f"dm_vo.eval.scene_run: error: {e}", file=sys.stderr)
        return getattr(e, "exit_code", 1)
    except (json.JSONDecodeError, TypeError) as e:
        print(f"dm_vo.eval.scene_run: error: bad job ({e}); pass one JSON object of run_scene arguments",
              file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
