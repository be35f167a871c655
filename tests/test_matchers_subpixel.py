"""Photometric sub-pixel refinement of matches (dm_vo.matchers.subpixel)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from dm_vo.errors import DmVoError
from dm_vo.matchers.base import Matches
from dm_vo.matchers.subpixel import SubpixelConfig, refine_matches


def _textured(seed: int = 0, size: tuple[int, int] = (240, 320)) -> np.ndarray:
    """Smooth random texture (blurred noise), rich enough for Lucas-Kanade everywhere."""
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.uniform(0, 255, size).astype(np.float32), (0, 0), 2.0)
    img = (img - img.min()) / (img.max() - img.min()) * 255
    return img.astype(np.uint8)


def _pair(shift=(1.37, -0.62)):
    """Image 1 = image 0 moved by ``shift`` pixels (sub-pixel, bicubic), and the true map from 0 to 1."""
    g0 = _textured()
    A = np.float32([[1, 0, shift[0]], [0, 1, shift[1]]])
    g1 = cv2.warpAffine(g0, A, (g0.shape[1], g0.shape[0]), flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)
    return g0, g1, np.asarray(shift)


def test_refinement_recovers_a_subpixel_shift_and_keeps_image0_points() -> None:
    g0, g1, shift = _pair()
    rng = np.random.default_rng(1)
    k0 = rng.uniform(30, [290, 210], (200, 2)).astype(np.float32)
    true1 = k0 + shift
    noisy = (true1 + rng.uniform(-1.0, 1.0, true1.shape)).astype(np.float32)  # a network's ~1 px placement error
    m = Matches(k0, noisy, np.ones(len(k0), np.float32))
    out, moved = refine_matches(g0, g1, m, SubpixelConfig())
    assert np.array_equal(out.kpts0, k0) and np.array_equal(out.confidence, m.confidence)
    assert moved.mean() > 0.9
    before = np.linalg.norm(noisy - true1, axis=1)
    after = np.linalg.norm(out.kpts1 - true1, axis=1)
    assert np.median(before) > 0.5 and np.median(after[moved]) < 0.05


def test_a_far_or_unverifiable_match_keeps_its_network_position() -> None:
    g0, g1, shift = _pair()
    flat = np.full_like(g0, 128)  # no texture: nothing to fit
    k0 = np.float32([[100, 100], [150, 120]])
    wrong = (k0 + shift + np.float32([[8.0, 0.0], [0.0, 0.0]])).astype(np.float32)  # 8 px off: beyond max_shift_px
    m = Matches(k0, wrong, np.ones(2, np.float32))
    out, moved = refine_matches(g0, g1, m, SubpixelConfig(max_shift_px=3.0))
    assert not moved[0] and np.array_equal(out.kpts1[0], wrong[0]) and moved[1]
    out, moved = refine_matches(flat, flat, m)
    assert not moved.any() and np.array_equal(out.kpts1, m.kpts1)


def test_images_of_different_sizes() -> None:
    g0, g1, shift = _pair()
    crop = g1[:200, :280]  # image 1 smaller than image 0
    k0 = np.float32([[100, 100], [150, 120]])
    m = Matches(k0, (k0 + shift + 0.8).astype(np.float32), np.ones(2, np.float32))
    out, moved = refine_matches(g0, crop, m)
    assert moved.all() and np.abs(out.kpts1 - (k0 + shift)).max() < 0.05
    out, moved = refine_matches(crop, g0, Matches(k0 + np.float32(shift), k0 + 0.8, np.ones(2, np.float32)))
    assert moved.all() and np.abs(out.kpts1 - k0).max() < 0.05


def test_disabled_or_empty_changes_nothing() -> None:
    g0, g1, _ = _pair()
    m = Matches(np.float32([[50, 60]]), np.float32([[51.5, 60.2]]), np.ones(1, np.float32))
    out, moved = refine_matches(g0, g1, m, SubpixelConfig(enabled=False))
    assert out is m and not moved.any()
    out, moved = refine_matches(g0, g1, Matches.empty())
    assert len(out) == 0 and moved.shape == (0,)


def test_settings_are_checked() -> None:
    with pytest.raises(DmVoError, match="odd"):
        SubpixelConfig(window_px=14)
    with pytest.raises(DmVoError, match="max_shift_px"):
        SubpixelConfig(max_shift_px=0)
