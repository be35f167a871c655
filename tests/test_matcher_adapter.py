"""dm_vo adapter over the matcher API (registry name "deepmatcher") and the confidence-coloured drawing."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dm_vo.errors import DmVoError
from dm_vo.matchers import create_matcher
from dm_vo.viz.draw_matches import confidence_colors, draw_matches
from matcher.checkpoint import save_checkpoint
from matcher.config import load_preset
from matcher.model import DeepMatcher


@pytest.fixture
def ckpt(tmp_path):
    torch.manual_seed(0)
    net = DeepMatcher(load_preset("deepmatcher-cpu", dict(
        stem_dim=8, backbone_widths=[8, 16, 32], coarse_dim=32, fine_dim=16, num_units=1, fine_units=1,
        fine_head_dim=32, resolution=[96, 64], match_threshold=0.0, confidence_threshold=0.0)))
    return save_checkpoint(tmp_path / "tiny.pt", net)


def test_adapter_matches_interface(ckpt):
    m = create_matcher("deepmatcher", weights=str(ckpt), precision="fp32")
    rng = np.random.default_rng(0)
    a = rng.integers(0, 256, (70, 100, 3), dtype=np.uint8)
    b = rng.integers(0, 256, (64, 96), dtype=np.uint8)
    res = m.match(a, b)
    assert len(res) > 0 and res.kpts0.dtype == np.float32 and res.confidence.shape == (len(res),)
    again = m.match_features(m.extract(a), m.extract(b))
    assert np.array_equal(res.kpts1, again.kpts1) and np.array_equal(res.confidence, again.confidence)
    assert m.trained and m.preset == "deepmatcher-cpu"


def test_adapter_resolution_option_sets_the_network_input(ckpt):
    image = np.random.default_rng(1).integers(0, 256, (120, 160), dtype=np.uint8)
    preset = create_matcher("deepmatcher", weights=str(ckpt), precision="fp32")
    larger = create_matcher("deepmatcher", weights=str(ckpt), precision="fp32", resolution=[160, 120])
    assert preset.model.preprocess(image)[0].shape[-2:] == (64, 88)  # 160x120 fitted into the preset's 96x64
    assert larger.model.preprocess(image)[0].shape[-2:] == (120, 160)
    res = larger.match(image, image)
    assert len(res) > 0 and res.kpts0[:, 0].max() < 160 and res.kpts0[:, 1].max() < 120
    with pytest.raises(DmVoError, match="multiples of 8"):
        create_matcher("deepmatcher", weights=str(ckpt), resolution=[100, 75])


def test_adapter_refinement_options_reach_the_network(ckpt):
    plain = create_matcher("deepmatcher", weights=str(ckpt), precision="fp32")
    refined = create_matcher("deepmatcher", weights=str(ckpt), precision="fp32", fine_passes=2, symmetric_fine=True,
                             symmetric_anchor=False)
    anchored = create_matcher("deepmatcher", weights=str(ckpt), precision="fp32", fine_passes=2, symmetric_fine=True)
    assert (plain.model.net.config.fine_passes, plain.model.net.config.symmetric_fine) == (1, False)
    assert (refined.model.net.config.fine_passes, refined.model.net.config.symmetric_fine) == (2, True)
    assert anchored.model.net.config.symmetric_anchor and not refined.model.net.config.symmetric_anchor
    rng = np.random.default_rng(3)
    a = rng.integers(0, 256, (64, 96), dtype=np.uint8)
    r0, r1, r2 = plain.match(a, a), refined.match(a, a), anchored.match(a, a)
    assert len(r0) == len(r1) and not np.allclose(r0.kpts0, r1.kpts0)  # same matches, image-0 points refined too
    assert np.array_equal(r0.kpts0, r2.kpts0) and not np.allclose(r0.kpts1, r2.kpts1)  # anchored: image 1 moves
    with pytest.raises(DmVoError, match="fine_passes"):
        create_matcher("deepmatcher", weights=str(ckpt), fine_passes=0)


def test_adapter_errors_are_dmvo_errors(ckpt, tmp_path):
    with pytest.raises(DmVoError, match="not found"):
        create_matcher("deepmatcher", weights=str(tmp_path / "none.pt"))
    m = create_matcher("deepmatcher", weights=str(ckpt), precision="fp32")
    with pytest.raises(DmVoError):
        m.extract(np.zeros((3, 3), np.uint8))


def test_draw_matches_colours_by_confidence():
    a = np.zeros((40, 50), np.uint8)
    b = np.zeros((30, 60, 3), np.uint8)
    k0 = np.array([[10.0, 10.0], [30.0, 20.0]], np.float32)
    k1 = np.array([[5.0, 5.0], [40.0, 25.0]], np.float32)
    conf = np.array([0.1, 0.95], np.float32)
    img = draw_matches(a, b, k0, k1, conf)
    assert img.shape == (40, 110, 3)
    cols = confidence_colors(conf)
    assert not np.array_equal(cols[0], cols[1])
    assert np.array_equal(img[20, 30], cols[1])  # the high-confidence keypoint dot has its colour
    assert np.array_equal(img[5, 55], cols[0])  # the low-confidence one in image B (shifted by A's width)
    assert draw_matches(a, b, k0[:0], k1[:0], conf[:0]).sum() == 0


def test_adapter_reports_the_input_size_used(ckpt):
    m = create_matcher("deepmatcher", weights=str(ckpt), precision="fp32")
    m.extract(np.random.default_rng(4).integers(0, 256, (120, 160), dtype=np.uint8))
    info = m.run_info()
    assert info["input_sizes"] == [{"image": [160, 120], "network_input": [88, 64]}]
    assert info["resolution_box"] == [96, 64] and info["input_long_side"] is None and info["precision"] == "float32"
    assert m.input_size(160, 120) == (88, 64)
    assert info["input_scale"] == 1.0


def test_adapter_input_scale_option(ckpt):
    m = create_matcher("deepmatcher", weights=str(ckpt), precision="fp32", input_scale=1.5)
    m.extract(np.random.default_rng(4).integers(0, 256, (120, 160), dtype=np.uint8))
    info = m.run_info()
    assert info["input_scale"] == 1.5
    # the box's 88x64 x 1.5 = 132x96, rounded to the stride
    assert info["input_sizes"] == [{"image": [160, 120], "network_input": [128, 96]}]


def test_adapter_returns_freed_memory_after_each_matching(ckpt, monkeypatch):
    import platform

    import dm_vo.matchers.deepmatcher as dm

    calls = []
    monkeypatch.setattr(dm, "release_freed_memory", lambda: calls.append(1) or True)
    image = np.random.default_rng(5).integers(0, 256, (64, 96), dtype=np.uint8)
    create_matcher("deepmatcher", weights=str(ckpt), precision="fp32").match(image, image)
    create_matcher("deepmatcher", weights=str(ckpt), precision="fp32", release_memory=False).match(image, image)
    assert calls == [1]
    monkeypatch.undo()
    assert dm.release_freed_memory() is (platform.libc_ver()[0] == "glibc")


def test_keypoints_persist_without_the_symmetric_refinement(tmp_path):
    """``persistent_keypoints`` (what the monocular local BA's default needs): without the symmetric refinement, or
    with it anchored (the adapter's default), image 0's keypoints are its token centres, the same grid in every
    pair; with the plain midpoint they move per pair."""
    torch.manual_seed(0)
    net = DeepMatcher(load_preset("deepmatcher-cpu", dict(
        stem_dim=8, backbone_widths=[8, 16, 32], coarse_dim=32, fine_dim=16, num_units=1, fine_units=1,
        fine_head_dim=32, resolution=[96, 64], match_threshold=0.0, confidence_threshold=0.0, symmetric_fine=True)))
    path = save_checkpoint(tmp_path / "sym.pt", net)
    rng = np.random.default_rng(4)
    a, b, c = (rng.integers(0, 256, (64, 96), dtype=np.uint8) for _ in range(3))

    def on_grid(k: np.ndarray) -> bool:  # token centres (stride 8, original scale 1): (8 i + 3.5, 8 j + 3.5)
        return bool(np.allclose((k - 3.5) / 8.0, np.round((k - 3.5) / 8.0), atol=1e-4))

    sym = create_matcher("deepmatcher", weights=str(path), precision="fp32", symmetric_anchor=False)
    assert not sym.persistent_keypoints and not on_grid(sym.match(a, b).kpts0)
    grid = create_matcher("deepmatcher", weights=str(path), precision="fp32", symmetric_fine=False)
    assert grid.persistent_keypoints
    assert on_grid(grid.match(a, b).kpts0) and on_grid(grid.match(a, c).kpts0)
    anchored = create_matcher("deepmatcher", weights=str(path), precision="fp32")  # anchored by default
    assert anchored.persistent_keypoints and anchored.model.config.symmetric_fine
    assert on_grid(anchored.match(a, b).kpts0) and on_grid(anchored.match(a, c).kpts0)


def test_subpixel_option_refines_image1_points_only(ckpt):
    """``subpixel``: off by default; on, image 0's keypoints and the confidences are the network's, image 1's are
    moved by at most ``max_shift_px``; the run report says how many moved; bad settings are one-line errors."""
    import cv2

    rng = np.random.default_rng(7)
    a = cv2.GaussianBlur(rng.uniform(0, 255, (64, 96)).astype(np.float32), (0, 0), 1.5)
    a = cv2.normalize(a, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    b = np.roll(a, 1, axis=1)
    plain = create_matcher("deepmatcher", weights=str(ckpt), precision="fp32")
    assert not plain.subpixel.enabled and plain.run_info()["subpixel"]["refined_fraction"] is None
    refined = create_matcher("deepmatcher", weights=str(ckpt), precision="fp32", subpixel={"max_shift_px": 2.0})
    p, r = plain.match(a, b), refined.match(a, b)
    assert np.array_equal(p.kpts0, r.kpts0) and np.array_equal(p.confidence, r.confidence)
    shift = np.linalg.norm(r.kpts1 - p.kpts1, axis=1)
    assert shift.max() < 2.0 and (shift > 0).any()
    assert 0 < refined.run_info()["subpixel"]["refined_fraction"] <= 1
    with pytest.raises(DmVoError, match=r"subpixel: unknown key\(s\) window; valid: "):
        create_matcher("deepmatcher", weights=str(ckpt), subpixel={"window": 5})
    with pytest.raises(DmVoError, match="use true, false"):
        create_matcher("deepmatcher", weights=str(ckpt), subpixel="yes")
