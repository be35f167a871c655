"""Validation metrics: the GT warp at sub-pixel image-0 points (what refined correspondences are scored against)."""

from __future__ import annotations

import torch

from matcher.geometry import token_centers
from matcher.train.validate import warp_at


def _affine_warp(hw_c=(3, 4)):
    A = torch.tensor([[1.1, 0.2], [-0.1, 0.9]])
    t = torch.tensor([5.0, -3.0])
    c = token_centers(hw_c)
    return (c @ A.T + t)[None], torch.ones(1, c.shape[0], dtype=torch.bool), A, t


def test_warp_at_token_centres_is_the_table_and_bilinear_is_exact_for_an_affine_warp():
    w, v, A, t = _affine_warp()
    b = torch.zeros(12, dtype=torch.long)
    at, ok = warp_at(w, v, b, token_centers((3, 4)), (3, 4))
    assert ok.all() and torch.allclose(at, w[0])
    p = torch.tensor([[4.0, 5.0], [10.3, 12.9], [25.0, 18.2]])  # inside the grid of centres, off it
    at, ok = warp_at(w, v, b[:3], p, (3, 4))
    assert ok.all() and torch.allclose(at, p @ A.T + t, atol=1e-4)


def test_warp_at_is_invalid_next_to_an_invalid_token_or_outside_the_grid():
    w, v, _, _ = _affine_warp()
    v[0, 5] = False  # token (x=1, y=1), centre (11.5, 11.5)
    p = torch.tensor([[11.5, 11.5], [13.0, 13.0], [24.0, 4.0], [2.0, 4.0], [11.5, 3.5]])
    _, ok = warp_at(w, v, torch.zeros(5, dtype=torch.long), p, (3, 4))
    assert ok.tolist() == [False, False, True, False, True]
