"""SlimFormer: permutation equivariance (self), invariance to permuting the other image (cross), literal unit
order, masking, and linear cost in the number of tokens."""

from __future__ import annotations

import pytest
import torch
from torch.utils.flop_counter import FlopCounterMode

from matcher.rope import RoPE2D
from matcher.slimformer import SlimFormerLayer, SlimFormerStack

C = 32


def _layer(seed=0, v_source="query") -> SlimFormerLayer:
    torch.manual_seed(seed)
    layer = SlimFormerLayer(C, 4, xi_init=0.5, v_source=v_source).double().eval()
    with torch.no_grad():  # non-trivial norms so the test sees every term
        for m in layer.modules():
            if isinstance(m, torch.nn.LayerNorm):
                m.weight.uniform_(0.5, 1.5)
                m.bias.uniform_(-0.5, 0.5)
    return layer


def _tables(pos):
    return RoPE2D(C).tables(pos)


def test_self_layer_is_permutation_equivariant():
    layer = _layer()
    u = torch.randn(1, 40, C, dtype=torch.float64)
    pos = torch.randn(40, 2, dtype=torch.float64) * 5
    perm = torch.randperm(40)
    t = _tables(pos)
    tp = _tables(pos[perm])
    out = layer(u, u, t, t)
    out_p = layer(u[:, perm], u[:, perm], tp, tp)
    assert torch.allclose(out[:, perm], out_p, atol=1e-12)


def test_cross_layer_invariant_to_permuting_other_image():
    layer = _layer(1)
    u = torch.randn(2, 30, C, dtype=torch.float64)
    r = torch.randn(2, 45, C, dtype=torch.float64)  # Nu != Nr is fine with V from U
    pu, pr = torch.randn(30, 2, dtype=torch.float64), torch.randn(45, 2, dtype=torch.float64) * 4
    perm = torch.randperm(45)
    a = layer(u, r, _tables(pu), _tables(pr))
    b = layer(u, r[:, perm], _tables(pu), _tables(pr[perm]))
    assert torch.allclose(a, b, atol=1e-12)
    # ... but not to changing the other image
    c = layer(u, r * 2, _tables(pu), _tables(pr))
    assert not torch.allclose(a, c, atol=1e-6)


def test_masked_tokens_do_not_influence_valid_outputs():
    layer = _layer(2)
    u = torch.randn(1, 20, C, dtype=torch.float64)
    r = torch.randn(1, 25, C, dtype=torch.float64)
    mask_r = torch.ones(1, 25, dtype=torch.bool)
    mask_r[:, 20:] = False
    t_u, t_r = _tables(torch.randn(20, 2, dtype=torch.float64)), _tables(torch.randn(25, 2, dtype=torch.float64))
    a = layer(u, r, t_u, t_r, None, mask_r)
    r2 = r.clone()
    r2[:, 20:] = 100.0
    b = layer(u, r2, t_u, t_r, None, mask_r)
    assert torch.allclose(a, b, atol=1e-12)


def test_layer_scale_vector_and_residual():
    layer = _layer(3)
    assert layer.xi.shape == (C,)
    with torch.no_grad():
        layer.xi.zero_()
    u = torch.randn(1, 10, C, dtype=torch.float64)
    t = _tables(torch.zeros(10, 2, dtype=torch.float64))
    assert torch.equal(layer(u, u, t, t), u)


def test_unit_order_is_literal():
    """B's cross update sees the A updated by the same unit's cross layer (paper eq. for the l-th unit)."""
    torch.manual_seed(4)
    stack = SlimFormerStack(C, 1, 4, 0.5, "query").double().eval()
    a = torch.randn(1, 12, C, dtype=torch.float64)
    b = torch.randn(1, 12, C, dtype=torch.float64)
    t = _tables(torch.randn(12, 2, dtype=torch.float64))
    s, x = stack.self_layers[0], stack.cross_layers[0]
    a1, b1 = s(a, a, t, t), s(b, b, t, t)
    a2 = x(a1, b1, t, t)
    b2 = x(b1, a2, t, t)
    oa, ob = stack(a, b, t, t)
    assert torch.allclose(oa, a2, atol=1e-12) and torch.allclose(ob, b2, atol=1e-12)
    assert not torch.allclose(ob, x(b1, a1, t, t), atol=1e-6)


@pytest.mark.parametrize("factor", [2, 4])
def test_linear_cost(factor):
    layer = SlimFormerLayer(192)

    def macs(n):
        u = torch.randn(1, n, 192)
        t = RoPE2D(192).tables(torch.zeros(n, 2))
        with FlopCounterMode(display=False) as fc:
            layer(u, u, t, t)
        return fc.get_total_flops() / 2

    base = macs(300)
    assert macs(300 * factor) == factor * base
    assert base == pytest.approx(16 * 192**2 * 300, rel=0.01)
