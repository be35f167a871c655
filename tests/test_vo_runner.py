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
from dm_vo.vo_runner import REPO_CONFIG, VOConfig, config_to_dict, load_vo_config, run_sequence


@pytest.fixture(scope="module")
def frames():
    return generate_sequence(20, size=(256, 192), seed=2)


def test_outputs_rgbd(frames, tmp_path):
    out = tmp_path / "run"
    s = run_sequence(frames, out, progress=False)
    assert sorted(p.name for p in out.iterdir()) == [
        "keyframes.tum", "map.db", "recording.rrd", "summary.json", "trajectory.png", "trajectory.tum"
    ]
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary leftovers
    traj = read_tum(out / "trajectory.tum")
    kfs = read_tum(out / "keyframes.tum")
    assert len(traj) == s["tracked_frames"] == len(frames) and len(kfs) == s["keyframes"]
    assert np.all(np.diff(traj.timestamps) > 0)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["mode"] == "rgbd" and summary["matcher"] == "sift" and summary["fps"] > 0
    assert summary["ate"]["alignment"] == "se3" and summary["ate"]["rmse"] < 0.01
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
    assert yaml.safe_load(REPO_CONFIG.read_text()) == config_to_dict(VOConfig())
    assert load_vo_config(REPO_CONFIG) == VOConfig()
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
        cfg = {"loop_closure": {"enabled": on}, "rerun": {"enabled": False}, "frontend": {"relocalize": False}}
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
