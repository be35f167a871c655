"""apps.eval_fine: one row per validation source and refinement setting, JSON written, bad input is one line."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import torch
import yaml

from apps.eval_fine import main
from matcher.checkpoint import save_checkpoint
from matcher.config import load_preset
from matcher.model import DeepMatcher

TINY = dict(stem_dim=8, backbone_widths=[8, 16, 32], coarse_dim=32, fine_dim=16, num_units=1, fine_units=1,
            fine_head_dim=32, match_threshold=0.0, confidence_threshold=0.0)


def _setup(tmp_path: Path) -> tuple[Path, Path]:
    photos = tmp_path / "photos"
    photos.mkdir()
    rng = np.random.default_rng(0)
    for k in range(6):  # p0..p5: at least one lands in validation at val_fraction 0.5
        cv2.imwrite(str(photos / f"p{k}.png"), cv2.GaussianBlur(rng.integers(0, 255, (96, 128)).astype(np.uint8), (0, 0), 1.5))
    cfg = tmp_path / "train.yaml"
    cfg.write_text(yaml.safe_dump({
        "model": {"preset": "deepmatcher-cpu", "overrides": TINY},
        "data": {"size": [64, 48], "batch_size": 1, "photos_root": str(photos), "val_fraction": 0.5,
                 "mix": {"homography": 1.0}},
        "train": {"device": "cpu", "amp": "none"},
    }))
    torch.manual_seed(0)
    return cfg, save_checkpoint(tmp_path / "tiny.pt", DeepMatcher(load_preset("deepmatcher-cpu", TINY)))


def test_eval_fine_reports_every_setting(tmp_path, capsys):
    cfg, ckpt = _setup(tmp_path)
    out = tmp_path / "fine.json"
    assert main(["--config", str(cfg), "--checkpoint", str(ckpt), "--val-pairs", "2", "--threads", "1",
                 "--out", str(out)]) == 0
    rows = json.loads(out.read_text())["rows"]
    assert [(r["fine_passes"], r["symmetric_fine"]) for r in rows] == [(1, False), (2, False), (1, True), (2, True)]
    assert all(r["source"] == "homography" and r["pairs"] == 2 for r in rows)
    assert len({r["fine_err_median"] for r in rows}) > 1  # the settings change the estimates
    assert "passes 2 symmetric True" in capsys.readouterr().out


def test_eval_fine_bad_passes_is_one_line(tmp_path, capsys):
    cfg, ckpt = _setup(tmp_path)
    assert main(["--config", str(cfg), "--checkpoint", str(ckpt), "--passes", "two"]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--passes" in err[0]
