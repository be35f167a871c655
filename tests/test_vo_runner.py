"""run_sequence end to end on synthetic frames: outputs, map contents, summary/ATE, atomic failure, config."""

from __future__ import annotations

import dataclasses
import json

import cv2
import numpy as np
import pytest
import yaml

from dm_vo.errors import DmVoError
from dm_vo.mapdb import MapReader
from dm_vo.synth.generate import generate_sequence
from dm_vo.trajectory_io import read_tum
from dm_vo.vo_runner import DEFAULT_CONFIG_FILE, VOConfig, config_to_dict, load_vo_config, run_sequence


@pytest.fixture(scope="module")
def frames():
    return generate_sequence(20, size=(256, 192), seed=2)


def test_outputs_rgbd(frames, tmp_path):
    out = tmp_path / "run"
    s = run_sequence(frames, out, matcher="sift", progress=False)
    assert sorted(p.name for p in out.iterdir()) == [
        ".dm-vo-result.json", "keyframes.tum", "map.db", "recording.rrd", "summary.json", "trajectory.png",
        "trajectory.tum",
    ]  # the marker lets a later run replace this result (dm_vo/output_guard.py)
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary leftovers
    traj = read_tum(out / "trajectory.tum")
    kfs = read_tum(out / "keyframes.tum")
    assert len(traj) == s["tracked_frames"] == len(frames) and len(kfs) == s["keyframes"]
    assert np.all(np.diff(traj.timestamps) > 0)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["mode"] == "rgbd" and summary["matcher"] == "sift" and summary["fps"] > 0
    assert summary["matcher_choice"] == {"requested": "sift", "matcher": "sift", "reason": "asked for", "options": {}}
    assert summary["ate"]["alignment"] == "se3" and summary["ate"]["rmse"] < 0.01
    assert summary["ate"]["rmse_standing_still"] > 10 * summary["ate"]["rmse"]
    assert summary["ate"]["motion_ratio"] == {"windows": 0, "window_frames": 30}  # 20 frames: no 30-frame window
    assert set(summary["seconds"]) >= {"decode", "matcher", "geometry", "graph", "total"}
    with MapReader(out / "map.db") as m:
        assert len(m) == s["keyframes"] and m.meta["pose_source"] == "vo"
        kf = m.keyframe(m.keyframe_ids()[-1])
        assert kf.depth is not None and kf.descriptor is not None and kf.image.shape[:2] == (192, 256)
        # Map poses are the optimised keyframe poses written to keyframes.tum.
        assert np.allclose(kf.pose[:3, 3], kfs.poses[-1][:3, 3], atol=1e-6)
    assert (out / "recording.rrd").stat().st_size > 1000
    png = cv2.imread(str(out / "trajectory.png"))
    assert png is not None and png.shape[0] > 200 and png.shape[1] > 400


def test_outputs_monocular_store_points(frames, tmp_path):
    cfg = {"frontend": {"use_depth": False, "mono_init_parallax_deg": 1.0}}
    s = run_sequence(frames, tmp_path / "mono", config=cfg, progress=False)
    assert s["mode"] == "monocular" and s["ate"]["alignment"] == "sim3"
    with MapReader(tmp_path / "mono" / "map.db") as m:
        kid = m.keyframe_ids()[0]
        uv, z = m.points(kid)
        assert len(z) >= 20 and np.all(z > 0) and m.keyframe(kid).depth is None


def _bad(frames, i, **change):
    seq = list(frames[:8])
    seq[i] = dataclasses.replace(seq[i], **change)
    return seq


@pytest.mark.parametrize(
    "case, expect",
    [
        ("size", "intrinsics are for"),
        ("time", "not after the previous"),
        ("dtype", "not a uint8"),
        ("empty", "no frames"),
    ],
)
def test_bad_input_leaves_nothing(frames, tmp_path, case, expect):
    out = tmp_path / "bad"
    if case == "size":
        seq = _bad(frames, 5, image=np.zeros((100, 120, 3), np.uint8))
    elif case == "time":
        seq = _bad(frames, 5, timestamp=frames[2].timestamp)
    elif case == "dtype":
        seq = _bad(frames, 3, image=frames[3].image.astype(np.float32))
    else:
        seq = []
    with pytest.raises(DmVoError, match=expect):
        run_sequence(seq, out, progress=False)
    assert not out.exists() and not list(tmp_path.iterdir())


def test_failure_keeps_previous_result(frames, tmp_path):
    out = tmp_path / "r"
    run_sequence(frames[:6], out, progress=False, config={"rerun": {"enabled": False}})
    before = (out / "trajectory.tum").read_text()
    with pytest.raises(DmVoError):
        run_sequence(_bad(frames, 5, timestamp=-1.0), out, progress=False)
    assert (out / "trajectory.tum").read_text() == before and not (out / "recording.rrd").exists()


def test_untrackable_sequence_is_an_error(frames, tmp_path):
    blank = [dataclasses.replace(f, image=np.full_like(f.image, 128)) for f in frames[:5]]
    with pytest.raises(DmVoError, match="no frame could be tracked"):
        run_sequence(blank, tmp_path / "x", progress=False)
    assert not (tmp_path / "x").exists()


def test_config_file_matches_defaults_and_rejects_unknown_keys(tmp_path):
    assert yaml.safe_load(DEFAULT_CONFIG_FILE.read_text()) == config_to_dict(VOConfig())
    assert load_vo_config(DEFAULT_CONFIG_FILE) == VOConfig()
    p = tmp_path / "c.yaml"
    p.write_text("frontend:\n  kf_min_inliers: 50\n")
    assert load_vo_config(p).frontend.kf_min_inliers == 50
    p.write_text("frontend:\n  kf_min_inlier: 50\n")
    with pytest.raises(DmVoError, match="unknown key"):
        load_vo_config(p)
    p.write_text("graph: [1, 2\n")
    with pytest.raises(DmVoError, match="invalid YAML"):
        load_vo_config(p)
    with pytest.raises(DmVoError, match="expected a number"):
        load_vo_config(None, {"two_view": {"threshold_px": "big"}})
    with pytest.raises(DmVoError, match="no such config"):
        load_vo_config(tmp_path / "missing.yaml")


def _ate_on_off(frames, tmp_path) -> tuple[dict, dict]:
    out = {}
    for on in (False, True):
        # Relocalization off: its retrieval reconnection of a re-initialised segment would hide the loop detector's effect.
        # RGB-D local BA off: its edges, tighter than this 160x120 run's drift, fail every detector loop's consistency
        # check here (95.6 mm with or without them; 57.2 mm with the loops and no BA; docs/vo.md).
        cfg = {"loop_closure": {"enabled": on}, "rerun": {"enabled": False}, "frontend": {"relocalize": False},
               "local_ba": {"rgbd": False}}
        out[on] = run_sequence(frames, tmp_path / f"lc_{on}", config=cfg, progress=False)
    return out[False], out[True]


def test_loop_closure_lowers_ate_on_a_loop(tmp_path):
    # Regression: loops used to be rejected by GNC on the Gaussian graph (or bend a weakly linked segment) and
    # raise the ATE. 160x120, 120 frames at 10 fps ending where they started: drift the loop must remove.
    frames = generate_sequence(120, size=(160, 120), seed=11, loop=True, textures="procedural", fps=10)
    off, on = _ate_on_off(frames, tmp_path)
    assert off["loop_closures"] == 0 and on["loop_closures"] >= 1
    assert on["ate"]["rmse"] < 0.8 * off["ate"]["rmse"]


def test_loop_closure_does_not_raise_ate_without_a_loop(tmp_path):
    frames = generate_sequence(80, size=(160, 120), seed=11, loop=False, textures="procedural", fps=10)
    off, on = _ate_on_off(frames, tmp_path)
    assert on["ate"]["rmse"] <= 1.05 * off["ate"]["rmse"] + 1e-3


# ----- invalid depth, evaluation failures, frame size (issue #16, classes 4 and 5) --------------------------------
_OUTPUTS = {"keyframes.tum", "map.db", "summary.json", "trajectory.png", "trajectory.tum"}


@pytest.mark.parametrize("kind, expect", [("zero", "0 everywhere"), ("inf", "NaN/inf"), ("mm", "beyond depth_max")])
def test_invalid_depth_runs_monocular_and_writes_everything(frames, tmp_path, kind, expect):
    fill = {"zero": lambda d: np.zeros_like(d), "inf": lambda d: np.full_like(d, np.inf), "mm": lambda d: d * 1000.0}
    seq = [dataclasses.replace(f, depth=fill[kind](f.depth)) for f in frames]
    cfg = {"rerun": {"enabled": False}, "frontend": {"mono_init_parallax_deg": 1.0}}
    s = run_sequence(seq, tmp_path / "r", config=cfg, progress=False)
    assert _OUTPUTS <= {p.name for p in (tmp_path / "r").iterdir()}
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert summary == s and s["mode"] == "monocular" and s["invalid_depth_frames"] == len(frames)
    assert s["tracked_frames"] == len(frames) and s["untracked_frames"] == 0
    assert expect in s["warnings"][0] and "monocular" in s["warnings"][1]
    assert s["ate"]["alignment"] == "sim3" and s["ate"]["rmse"] < 0.1 * s["ate"]["path_length_m"]
    traj = read_tum(tmp_path / "r" / "trajectory.tum")
    assert np.ptp(traj.poses[:, :3, 3], axis=0).max() > 1e-3  # not parked at the identity
    with MapReader(tmp_path / "r" / "map.db") as m:
        kid = m.keyframe_ids()[0]
        assert m.keyframe(kid).depth is None and len(m.points(kid)[1]) >= 20


def test_untrackable_invalid_depth_names_the_depth_problem(frames, tmp_path):
    seq = [dataclasses.replace(f, depth=f.depth * 1000.0) for f in frames[:4]]  # too short to initialise
    expect = ("4 waiting for monocular initialisation of 4 frames; 4 without usable depth, frame 0: every depth "
              "value is beyond depth_max.*: give a longer sequence or lower frontend.mono_init_parallax_deg, or fix "
              "the depth$")
    with pytest.raises(DmVoError, match=expect):
        run_sequence(seq, tmp_path / "x", progress=False, config={"rerun": {"enabled": False}})
    assert not list(tmp_path.iterdir())


def test_frames_before_the_first_usable_depth_are_reported_untracked(frames, tmp_path):
    seq = [dataclasses.replace(f, depth=np.full_like(f.depth, np.nan)) if i < 3 else f
           for i, f in enumerate(frames[:10])]
    s = run_sequence(seq, tmp_path / "r", progress=False, config={"rerun": {"enabled": False}})
    assert s["mode"] == "rgbd" and s["tracked_frames"] == 7 and s["untracked_frames"] == 3
    assert sum(s["untracked_reasons"].values()) == 3 and s["ate"]["rmse"] < 0.01
    assert any("first frame with usable depth" in w for w in s["warnings"])


@pytest.mark.parametrize("gt", ["still", "nan"])
def test_failed_evaluation_is_a_warning_not_a_lost_run(frames, tmp_path, gt):
    # Ground truth that stands still (the ATE alignment is degenerate) or has a NaN coordinate: the run's outputs
    # must survive it.
    def bad(i, f):
        if gt == "still":
            return np.eye(4)
        g = f.gt_pose.copy()
        g[0, 3] = np.nan if i == 3 else g[0, 3]
        return g

    seq = [dataclasses.replace(f, gt_pose=bad(i, f)) for i, f in enumerate(frames[:8])]
    s = run_sequence(seq, tmp_path / "r", progress=False, config={"rerun": {"enabled": False}})
    assert s["tracked_frames"] == 8 and len(s["warnings"]) == 1
    if gt == "still":
        assert s["ate"] is None and s["warnings"][0].startswith("ATE not computed (alignment: positions are degenerate")
        assert "--align none" not in s["warnings"][0].split(")")[-1]  # no advice about flags `run` does not have
    else:  # the frame with NaN ground truth is left out of the ATE
        assert s["ate"]["pairs"] == 7 and np.isfinite(s["ate"]["path_length_m"]) and s["ate"]["rmse"] < 0.01
        assert s["warnings"][0] == "1 ground-truth poses hold NaN or inf; the ATE leaves those frames out"
    assert _OUTPUTS <= {p.name for p in (tmp_path / "r").iterdir()}
    assert len(read_tum(tmp_path / "r" / "trajectory.tum")) == 8


def test_large_frames_are_downscaled_with_intrinsics_and_depth(frames, tmp_path):
    def up(f):
        w, h = 2 * f.intrinsics.width, 2 * f.intrinsics.height
        return dataclasses.replace(f, image=cv2.resize(f.image, (w, h), interpolation=cv2.INTER_LINEAR),
                                   depth=cv2.resize(f.depth, (w, h), interpolation=cv2.INTER_NEAREST_EXACT),
                                   intrinsics=f.intrinsics.scaled(w, h))

    seq = [up(f) for f in frames[:10]]
    cfg = {"rerun": {"enabled": False}, "max_image_side": 256}
    s = run_sequence(seq, tmp_path / "r", config=cfg, progress=False)
    assert s["downscaled_frames"] == 10 and "downscaled from 512x384 to 256x192" in s["warnings"][0]
    assert s["tracked_frames"] == 10 and s["mode"] == "rgbd" and s["ate"]["rmse"] < 0.01
    with MapReader(tmp_path / "r" / "map.db") as m:
        kf = m.keyframe(m.keyframe_ids()[0])
        assert kf.image.shape[:2] == (192, 256) and kf.intrinsics == frames[0].intrinsics  # scaled back exactly
    with pytest.raises(DmVoError, match="max_image_side"):
        run_sequence(seq, tmp_path / "bad", config={"max_image_side": -1}, progress=False)


def test_absurd_frame_size_is_refused(frames, tmp_path):
    huge = np.zeros((10001, 10001), np.uint8)  # untouched zeros: no memory committed
    f = dataclasses.replace(frames[0], image=huge, depth=None, intrinsics=frames[0].intrinsics.scaled(10001, 10001))
    with pytest.raises(DmVoError, match="image is 10001x10001 \\(100 MPix\\), above the 100 MPix limit"):
        run_sequence([f], tmp_path / "x", progress=False)
    assert not list(tmp_path.iterdir())


def test_config_file_that_is_not_text_or_has_odd_keys(tmp_path):
    # Found by tests/test_fuzz_config.py: a binary file gave a UnicodeDecodeError traceback; a key with a newline
    # split the "unknown key" message over two lines.
    p = tmp_path / "vo.yaml"
    p.write_bytes(b"\x80\xff binary")
    with pytest.raises(DmVoError, match="not a text file"):
        load_vo_config(p)
    p.write_text('"fron\\ntend": {}\n')
    with pytest.raises(DmVoError, match=r"unknown key\(s\) fron\\ntend") as e:
        load_vo_config(p)
    assert "\n" not in str(e.value)
