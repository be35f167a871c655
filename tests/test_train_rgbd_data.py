"""RGB-D pair sampling: covisibility, the frame-gap window of wide-baseline sampling, the occlusion check, and the
``rgbd_wide`` training source. A plane seen by a camera sliding sideways gives known overlaps and warps."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from matcher.train.config import load_train_config
from matcher.train.rgbd_data import RGBDConfig, Scene, rgbd_sample, scan_scenes, wide_rgbd_config
from matcher.train.trainer import build_data

W, H, F = 64, 48, 12
K = np.array([[50.0, 0, 31.5], [0, 50.0, 23.5], [0, 0, 1]])
STEP_X = 0.1  # metres per frame; the plane at 2 m spans 2.56 m of width, so overlap falls ~4 % per frame


def _scene(root: Path, frames: int = F) -> Path:
    for sub in ("color", "depth", "pose", "intrinsic"):
        (root / sub).mkdir(parents=True, exist_ok=True)
    np.savetxt(root / "intrinsic" / "intrinsic_color.txt", K)
    rng = np.random.default_rng(0)
    for i in range(frames):
        cv2.imwrite(str(root / "color" / f"{i}.jpg"), rng.integers(0, 255, (H, W), dtype=np.uint8))
        cv2.imwrite(str(root / "depth" / f"{i}.png"), np.full((H, W), 2000, np.uint16))
        T = np.eye(4)
        T[0, 3] = STEP_X * i
        np.savetxt(root / "pose" / f"{i}.txt", T)
    return root


def _gaps(cfg: RGBDConfig, root: Path) -> set[int]:
    return {int(b) - int(a) for a, b, _ in Scene(root, cfg).covisible_pairs()}


def test_default_sampling_is_by_overlap_only(tmp_path):
    root = _scene(tmp_path / "s")
    gaps = _gaps(RGBDConfig(overlap_range=(0.05, 1.0)), root)
    assert gaps == set(range(1, F))  # every gap still overlaps (11 × 4 % < 95 %)


def test_gap_range_keeps_only_pairs_in_the_window(tmp_path):
    root = _scene(tmp_path / "s")
    assert _gaps(RGBDConfig(overlap_range=(0.05, 1.0), gap_range=(3, 5)), root) == {3, 4, 5}
    # both limits apply: overlap at gap g is about 1 - 0.039 g, so (0.6, 1.0) keeps gaps up to 10 only
    assert _gaps(RGBDConfig(overlap_range=(0.6, 1.0), gap_range=(8, 60)), root) == {8, 9, 10}


def test_wide_config_turns_the_occlusion_check_on(tmp_path):
    cfg = wide_rgbd_config()
    assert cfg.gap_range == (10, 60) and cfg.depth_check is not None
    root = _scene(tmp_path / "s", frames=14)
    # an occluder strip in frame 12 (1 m instead of 2 m, columns 8-16) hides part of the plane frame 0 sees there
    d = np.full((H, W), 2000, np.uint16)
    d[:, 8:17] = 1000
    cv2.imwrite(str(root / "depth" / "12.png"), d)
    rec = next(r for r in scan_scenes([root], cfg) if r.color0.stem == "0" and r.color1.stem == "12")
    checked = rgbd_sample(rec, (H, W), cfg, None, "rgbd_wide")
    unchecked = rgbd_sample(rec, (H, W), RGBDConfig(depth_check=None), None, "rgbd")
    lost = unchecked["valid01"] & ~checked["valid01"]
    assert int(checked["valid01"].sum()) > 0 and int(lost.sum()) > 0
    # exactly the labels that land on the occluder are dropped; the others keep the same warp
    u = unchecked["w01"][lost][:, 0]
    assert bool(((u > 7.5) & (u < 16.5)).all())
    keep = checked["valid01"]
    assert np.allclose(checked["w01"][keep].numpy(), unchecked["w01"][keep].numpy())


def test_rgbd_wide_source_in_the_training_mix(tmp_path):
    root = _scene(tmp_path / "scenes" / "a", frames=16)
    cfg_path = tmp_path / "c.yaml"
    cfg_path.write_text(
        "data:\n  size: [64, 48]\n  batch_size: 2\n  photos_root: null\n"
        f"  rgbd_wide_roots: [{root.parent}]\n  rgbd_wide_val_roots: [{root.parent}]\n"
        "  mix: {rgbd_wide: 1.0}\n  rgbd_wide: {overlap_range: [0.05, 1.0], gap_range: [10, 12]}\n"
        "train: {val_pairs: 2}\n"
    )
    cfg = load_train_config(cfg_path)
    assert cfg.data.rgbd_wide.depth_check == wide_rgbd_config().depth_check  # unset keys keep the wide defaults
    mix, val = build_data(cfg, log=lambda s: None)
    assert mix.names == ["rgbd_wide"] and set(val) == {"rgbd_wide"}
    gaps = {abs(int(r.color1.stem) - int(r.color0.stem)) for r in mix.sources["rgbd_wide"].records}
    assert gaps == {10, 11, 12}
    b = mix.batch(0, 0, 1, 2)
    assert b["source"] == ["rgbd_wide", "rgbd_wide"] and b["image0"].shape[-2:] == (H, W)
