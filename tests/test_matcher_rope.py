"""2-D RoPE: norm preserving, relative-position only, identity at 0, axial channel split."""

from __future__ import annotations

import torch

from matcher.rope import RoPE2D


def test_norm_preserved_and_identity_at_zero():
    torch.manual_seed(0)
    rope = RoPE2D(32)
    x = torch.randn(3, 50, 32, dtype=torch.float64)
    pos = torch.randn(50, 2, dtype=torch.float64) * 20
    y = rope(x, pos)
    assert torch.allclose(y.norm(dim=-1), x.norm(dim=-1), atol=1e-12)
    assert torch.equal(rope(x, torch.zeros(50, 2, dtype=torch.float64)), x)
    assert not torch.allclose(y, x)


def test_inner_product_depends_only_on_relative_position():
    torch.manual_seed(1)
    rope = RoPE2D(64)
    q = torch.randn(20, 64, dtype=torch.float64)
    k = torch.randn(20, 64, dtype=torch.float64)
    p = torch.randn(20, 2, dtype=torch.float64) * 30
    p2 = torch.randn(20, 2, dtype=torch.float64) * 30
    base = (rope(q, p) * rope(k, p2)).sum(-1)
    for _ in range(3):
        t = torch.randn(1, 2, dtype=torch.float64) * 100
        shifted = (rope(q, p + t) * rope(k, p2 + t)).sum(-1)
        assert torch.allclose(base, shifted, atol=1e-9, rtol=0)
    # and it does depend on the relative position
    other = (rope(q, p) * rope(k, p2 + 1.0)).sum(-1)
    assert not torch.allclose(base, other, atol=1e-3)


def test_axial_split_x_first_half_y_second_half():
    rope = RoPE2D(16)
    x = torch.randn(1, 16, dtype=torch.float64)
    y_only = rope(x, torch.tensor([[0.0, 3.0]], dtype=torch.float64))
    x_only = rope(x, torch.tensor([[3.0, 0.0]], dtype=torch.float64))
    assert torch.equal(y_only[:, :8], x[:, :8]) and not torch.allclose(y_only[:, 8:], x[:, 8:])
    assert torch.equal(x_only[:, 8:], x[:, 8:]) and not torch.allclose(x_only[:, :8], x[:, :8])
    # pair 0 rotates by pos * theta_0 = 3 rad
    c, s = torch.cos(torch.tensor(3.0, dtype=torch.float64)), torch.sin(torch.tensor(3.0, dtype=torch.float64))
    assert torch.allclose(x_only[0, 0], x[0, 0] * c - x[0, 1] * s)
    assert torch.allclose(x_only[0, 1], x[0, 0] * s + x[0, 1] * c)
