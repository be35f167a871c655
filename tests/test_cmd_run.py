"""``dm-vo run`` through the real entry point: folder, MCAP and 7-Scenes inputs, default output dir, bad input."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from apps.cli import main
from dm_vo.synth.generate import generate_sequence
from dm_vo.synth.writers import write_sequence
from dm_vo.trajectory_io import read_tum


@pytest.fixture(scope="module")
def seq_dirs(tmp_path_factory):
    frames = generate_sequence(14, size=(256, 192), seed=4)
    root = tmp_path_factory.mktemp("seqs")
    folder = write_sequence(frames, root / "folder_seq", "folder")
    mcap = write_sequence(frames, root / "seq.mcap", "mcap-foxglove", depth=False)
    return folder, mcap


def _err_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert err, "expected an error message"
    assert "Traceback" not in "\n".join(err)
    return err[-1]


def test_run_folder_with_depth(seq_dirs, tmp_path, capsys, monkeypatch):
    import dm_vo.matchers.auto as auto

    monkeypatch.setattr(auto, "VO_VALIDATED_WEIGHTS", frozenset())  # the default (auto) stays sift: a fast test
    folder, _ = seq_dirs
    out = tmp_path / "out"
    assert main(["run", str(folder), "--out", str(out), "--no-progress"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("matcher: sift (auto: ")  # the first line says what auto chose and why
    assert str(out) in lines[-1] and '"frames": 14' in lines[-1]
    s = json.loads((out / "summary.json").read_text())
    assert s["matcher"] == "sift" and s["matcher_choice"]["requested"] == "auto"
    assert s["matcher_choice"]["reason"] in lines[0]
    assert s["mode"] == "rgbd" and s["tracked_frames"] == 14 and s["ate"]["rmse"] < 0.02
    assert s["rolling_shutter"] == {"readout_ms": 0, "frames": 0}  # a global-shutter source
    assert len(read_tum(out / "trajectory.tum")) == 14


def test_run_rolling_shutter_flag(seq_dirs, tmp_path, capsys):
    """``--rolling-shutter MS`` gives the camera a readout: every frame after the first is rectified with its
    velocity; a negative value is a usage error before any work."""
    folder, _ = seq_dirs
    out = tmp_path / "rs"
    assert main(["run", str(folder), "--out", str(out), "--no-progress", "--matcher", "sift",
                 "--rolling-shutter", "20"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["rolling_shutter"]["readout_ms"] == 20.0
    assert s["tracked_frames"] == 14 and s["rolling_shutter"]["frames"] == 13
    capsys.readouterr()
    assert main(["run", str(folder), "--out", str(tmp_path / "bad"), "--rolling-shutter", "-1"]) == 2
    assert "--rolling-shutter" in _err_line(capsys)
    assert not (tmp_path / "bad").exists()


def test_run_mcap_monocular_default_out_dir(seq_dirs, tmp_path, monkeypatch):
    _, mcap = seq_dirs
    monkeypatch.chdir(tmp_path)
    cfg = tmp_path / "vo.yaml"
    cfg.write_text("frontend:\n  mono_init_parallax_deg: 1.0\nrerun:\n  image_every: 2\n")
    assert main(["run", str(mcap), "--config", str(cfg), "--no-progress", "--max-frames", "12", "--matcher", "sift"]) == 0
    out = tmp_path / "runs" / "seq"
    s = json.loads((out / "summary.json").read_text())
    assert s["mode"] == "monocular" and s["frames"] == 12 and s["tracked_frames"] >= 8


@pytest.mark.parametrize("case", ["missing", "empty", "truncated_mcap", "no_intrinsics", "unreadable", "bad_matcher", "bad_config"])
def test_bad_input_one_line_error_and_no_output(seq_dirs, tmp_path, capsys, case):
    folder, mcap = seq_dirs
    src = tmp_path / "src"
    extra: list[str] = []
    if case == "missing":
        src = tmp_path / "does_not_exist"
    elif case == "empty":
        src.mkdir()
    elif case == "truncated_mcap":
        src = tmp_path / "cut.mcap"
        data = Path(mcap).read_bytes()
        src.write_bytes(data[: len(data) // 3])
    elif case == "no_intrinsics":
        src.mkdir()
        for i in range(3):
            cv2.imwrite(str(src / f"{i:03d}.png"), np.random.default_rng(i).integers(0, 255, (64, 64, 3), dtype=np.uint8))
    elif case == "unreadable":
        src.mkdir()
        for i in range(3):
            (src / f"{i:03d}.png").write_bytes(b"not a png")
        extra = ["--intrinsics", "50,50,32,32"]
    elif case == "bad_matcher":
        src = folder
        extra = ["--matcher", "nosuchmatcher"]
    elif case == "bad_config":
        src = folder
        cfg = tmp_path / "bad.yaml"
        cfg.write_text("frontend:\n  no_such_key: 1\n")
        extra = ["--config", str(cfg)]
    out = tmp_path / "out"
    code = main(["run", str(src), "--out", str(out), "--no-progress", *extra])
    assert code != 0
    line = _err_line(capsys)
    assert line.startswith("dm-vo run: error:")
    assert not out.exists()


def test_run_a_7scenes_sequence(tmp_path, capsys):
    """A 7-Scenes ``seq-XX`` folder: colour at focal 525 (at 640 px), depth as the narrower depth camera (585) saw
    it, camera-to-world poses; ``dm-vo run`` registers the depth and evaluates against the poses."""
    from dm_vo.sources.sevenscenes import COLOR_FOCAL, DEPTH_FOCAL

    w, h = 320, 240
    frames = generate_sequence(12, size=(w, h), seed=2, focal_factor=COLOR_FOCAL / 640, textures="procedural")
    seq = tmp_path / "chess" / "seq-01"
    seq.mkdir(parents=True)
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    c = ((w - 1) / 2, (h - 1) / 2)
    uc = np.rint(c[0] + (u - c[0]) * COLOR_FOCAL / DEPTH_FOCAL).astype(int)  # where a depth pixel looks in colour
    vc = np.rint(c[1] + (v - c[1]) * COLOR_FOCAL / DEPTH_FOCAL).astype(int)
    for n, f in enumerate(frames):
        cv2.imwrite(str(seq / f"frame-{n:06d}.color.png"), f.image)
        cv2.imwrite(str(seq / f"frame-{n:06d}.depth.png"), np.rint(f.depth[vc, uc] * 1000).astype(np.uint16))
        np.savetxt(seq / f"frame-{n:06d}.pose.txt", f.gt_pose)
    out = tmp_path / "out"
    assert main(["run", str(seq), "--out", str(out), "--matcher", "sift", "--no-progress"]) == 0
    s = json.loads((out / "summary.json").read_text())
    # measured 2.3 mm (the generator's principal point sits 1 % off the centre the 7-Scenes camera assumes)
    assert s["mode"] == "rgbd" and s["tracked_frames"] == 12 and s["ate"]["rmse"] < 0.008


def test_run_a_video_file(tmp_path, capsys):
    """A video with its calibration and ground truth beside it: a monocular run, evaluated; its folder is refused
    as ``--out`` (it holds the video)."""
    from tests.test_sources_video import write_video
    from dm_vo.trajectory_io import Trajectory, write_tum

    frames = generate_sequence(20, size=(256, 192), seed=4, textures="procedural")
    video = write_video([f.image for f in frames], tmp_path / "walk.avi")
    K = frames[0].intrinsics
    (tmp_path / "walk.intrinsics.txt").write_text(f"{K.fx} {K.fy} {K.cx} {K.cy}\n")
    write_tum(tmp_path / "walk.groundtruth.tum",
              Trajectory(np.arange(len(frames)) / 10.0, np.stack([f.gt_pose for f in frames])))
    out = tmp_path / "out"
    assert main(["run", str(video), "--out", str(out), "--matcher", "sift", "--no-progress"]) == 0
    s = json.loads((out / "summary.json").read_text())
    # measured 20/20 tracked, Sim(3) 3.6 mm on 0.15 m of path
    assert s["mode"] == "monocular" and s["tracked_frames"] >= 18 and s["ate"]["rmse"] < 0.01
    assert len(read_tum(out / "trajectory.tum")) == s["tracked_frames"]
    capsys.readouterr()
    assert main(["run", str(video), "--out", str(tmp_path), "--matcher", "sift", "--no-progress"]) != 0
    assert "holds the input" in _err_line(capsys)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out", "walk.avi", "walk.groundtruth.tum",
                                                          "walk.intrinsics.txt"]
