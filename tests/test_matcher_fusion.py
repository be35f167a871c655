"""Fused inference path (matcher/fusion.py and the forward_fast methods) == reference path up to float rounding.

The reference path is what training runs (train mode or autograd on); ``fast_inference = False`` forces it in eval.
"""

from __future__ import annotations

import pytest
import torch

import matcher.fusion as fusion
from matcher.config import load_preset
from matcher.geometry import token_grid
from matcher.model import DeepMatcher
from matcher.rope import RoPE2D, rotate
from matcher.slimformer import SlimFormerLayer, SlimFormerStack
from tests.matcher_support import randomise_norms

TINY = dict(stem_dim=8, backbone_widths=[8, 16, 24], coarse_dim=32, fine_dim=16, num_units=2, fine_units=1,
            fine_head_dim=32, match_threshold=0.0, confidence_threshold=0.0)


def net(seed: int = 0, **kw) -> DeepMatcher:
    torch.manual_seed(seed)
    m = DeepMatcher(load_preset("deepmatcher-cpu", {**TINY, **kw})).eval()
    randomise_norms(m, torch.Generator().manual_seed(seed))
    return m


def _both(m: DeepMatcher, fn):
    """fn() on the reference path, then on the fast path (under inference_mode)."""
    with torch.inference_mode():
        m.fast_inference = False
        ref = fn()
        m.fast_inference = True
        fast = fn()
    return ref, fast


def _close(a: torch.Tensor, b: torch.Tensor, tol: float = 1e-5) -> None:
    assert a.shape == b.shape and a.dtype == b.dtype
    scale = max(1.0, float(a.abs().max())) if a.numel() else 1.0
    err = float((a - b).abs().max()) if a.numel() else 0.0
    assert err <= tol * scale, f"max abs diff {err:.3g} (scale {scale:.3g})"


@pytest.mark.parametrize("hw0,hw1,batch", [((64, 96), (64, 96), 2), ((64, 96), (48, 80), 1), ((48, 64), (64, 48), 1)])
def test_coarse_fast_equals_reference(hw0, hw1, batch):
    m = net()
    x0, x1 = torch.rand(batch, 1, *hw0), torch.rand(batch, 1, *hw1)
    ref, fast = _both(m, lambda: m.forward_coarse(x0, x1))
    for key in ("feat_c0", "feat_c1", "feat_f0", "feat_f1", "conf_matrix"):
        _close(ref[key], fast[key])
    assert float(ref["conf_matrix"].max()) > 0
    # the fast path really ran: fused copies exist, parameters and state-dict keys are untouched
    assert "_fused_backbone_cache" in m.__dict__ and "_fused_cache" in m.coarse_stack.self_layers[0].__dict__
    assert set(m.state_dict()) == set(net().state_dict())


def test_fine_and_full_forward_fast_equals_reference():
    m = net(1)
    x0, x1 = torch.rand(1, 1, 64, 96), torch.rand(1, 1, 56, 80)
    with torch.inference_mode():
        m.fast_inference = False
        coarse = m.forward_coarse(x0, x1)
        b, i, j = m.select_matches(coarse["conf_matrix"])
    assert len(b) > 5
    ref, fast = _both(m, lambda: m.forward_fine(coarse, b, i, j))
    for key in ("confidence_logits", "offset"):
        _close(ref[key], fast[key])
    ref, fast = _both(m, lambda: m(x0, x1))
    assert torch.equal(ref["i_ids"], fast["i_ids"]) and torch.equal(ref["j_ids"], fast["j_ids"])
    for key in ("kpts1", "score"):
        _close(ref[key], fast[key])
    empty = torch.zeros(0, dtype=torch.long)
    _, f0 = _both(m, lambda: m.forward_fine(coarse, empty, empty, empty))
    assert f0["offset"].shape == (0, 2)


def test_refinement_passes_fast_equal_reference():
    m = net(1, fine_passes=2, symmetric_fine=True)
    x0, x1 = torch.rand(1, 1, 64, 96), torch.rand(1, 1, 56, 80)
    ref, fast = _both(m, lambda: m(x0, x1))
    assert torch.equal(ref["i_ids"], fast["i_ids"]) and len(ref["i_ids"]) > 0
    for key in ("kpts0", "kpts1", "score"):
        _close(ref[key], fast[key])


def test_masked_coarse_fast_equals_reference():
    m = net(2)
    x0, x1 = torch.rand(2, 1, 48, 64), torch.rand(2, 1, 48, 64)
    n = 6 * 8
    mask0 = torch.ones(2, n, dtype=torch.bool)
    mask1 = torch.ones(2, n, dtype=torch.bool)
    mask0[0, 30:] = False
    mask1[1, :10] = False

    def run():
        e0, e1 = m.encode(x0), m.encode(x1)
        return m.coarse_from_encoded(e0, e1, mask0, mask1)

    ref, fast = _both(m, run)
    for key in ("feat_c0", "feat_c1", "conf_matrix"):
        _close(ref[key], fast[key])
    assert torch.all(fast["conf_matrix"][0, 30:] == 0) and torch.all(fast["conf_matrix"][1, :, :10] == 0)


def test_fused_weights_follow_parameter_updates():
    """Optimizer steps and load_state_dict modify weights in place; the cached fused copies must be rebuilt."""
    m = net(3)
    x = torch.rand(1, 1, 48, 64)
    _both(m, lambda: m.forward_coarse(x, x))  # build the caches
    with torch.no_grad():
        m.coarse_stack.cross_layers[0].mlp.weight.mul_(1.7)
        m.backbone.layer1[0].bn1.running_var.mul_(3.0)
    m.load_state_dict({k: v.clone() for k, v in m.state_dict().items()})
    ref, fast = _both(m, lambda: m.forward_coarse(x, x))
    for key in ("feat_c0", "feat_f0", "conf_matrix"):
        _close(ref[key], fast[key])


def test_training_and_autograd_use_the_reference_path():
    m = net(4)
    x = torch.rand(1, 1, 32, 32)
    out = m.forward_coarse(x, x)  # eval, autograd on: reference path, differentiable
    assert out["feat_c0"].requires_grad and "_fused_backbone_cache" not in m.__dict__
    m.train()
    with torch.no_grad():
        m.forward_coarse(x, x)
    assert "_fused_backbone_cache" not in m.__dict__


@pytest.mark.parametrize("v_source", ["query", "source"])
def test_layer_fast_equals_reference_fp64(v_source):
    torch.manual_seed(5)
    c = 32
    layer = SlimFormerLayer(c, 4, xi_init=0.5, v_source=v_source).double().eval()
    randomise_norms(layer, torch.Generator().manual_seed(5))
    rope = RoPE2D(c)
    u, r = torch.randn(2, 24, c, dtype=torch.float64), torch.randn(2, 24, c, dtype=torch.float64)
    pu, pr = token_grid((4, 6)).double(), token_grid((6, 4)).double()
    mu = torch.rand(2, 24) > 0.2
    fu = rope.fast_table("u", lambda: pu, u.device, torch.float64)
    fr = rope.fast_table("r", lambda: pr, u.device, torch.float64)
    with torch.no_grad():
        for args_ref, args_fast in [
            ((u, r, rope.tables(pu), rope.tables(pr), mu, None), (u, r, fu, fr, mu, None)),
            ((u, u, rope.tables(pu), rope.tables(pu)), (u, u, fu, fu)),
        ]:
            ref = layer(*args_ref)
            fast = layer.forward_fast(*args_fast)
            assert torch.allclose(ref, fast, atol=1e-11, rtol=0)
        buf = u.clone()
        layer.forward_fast(buf, r, fu, fr, out=buf)  # in-place update gives the same result
        assert torch.allclose(buf, layer(u, r, rope.tables(pu), rope.tables(pr)), atol=1e-11, rtol=0)


def test_stack_fast_different_sizes_keeps_inputs():
    torch.manual_seed(6)
    stack = SlimFormerStack(32, 2, 4, 0.5, "query").double().eval()
    rope = RoPE2D(32)
    a, b = torch.randn(1, 12, 32, dtype=torch.float64), torch.randn(1, 20, 32, dtype=torch.float64)
    a0, b0 = a.clone(), b.clone()
    pa, pb = token_grid((3, 4)).double(), token_grid((4, 5)).double()
    with torch.no_grad():
        ra, rb = stack(a, b, rope.tables(pa), rope.tables(pb))
        fa, fb = stack.forward_fast(
            a, b, rope.fast_table("a", lambda: pa, a.device, torch.float64),
            rope.fast_table("b", lambda: pb, a.device, torch.float64),
        )
    assert torch.allclose(ra, fa, atol=1e-11, rtol=0) and torch.allclose(rb, fb, atol=1e-11, rtol=0)
    assert torch.equal(a, a0) and torch.equal(b, b0)  # the caller's tensors are not updated in place


def test_rotate_matches_apply_in_fp32_and_bf16():
    rope = RoPE2D(16)
    pos = token_grid((5, 7))
    x = torch.randn(3, 35, 16)
    ref = RoPE2D.apply(x, *rope.tables(pos))
    t32 = rope.fast_table("g", lambda: pos, x.device, torch.float32)
    assert torch.allclose(rotate(x, t32), ref, atol=1e-5, rtol=0)
    assert torch.allclose(rotate(x[..., :16].transpose(0, 1).contiguous().transpose(0, 1), t32), ref, atol=1e-5)
    xb = x.bfloat16()
    tb = rope.fast_table("g", lambda: pos, x.device, torch.bfloat16)
    refb = RoPE2D.apply(xb, *rope.tables(pos))
    assert torch.allclose(rotate(xb, tb).float(), refb.float(), atol=3e-2, rtol=0)
    assert rope.fast_table("g", lambda: pos, x.device, torch.float32) is t32  # cached per (key, device, dtype)


def test_conv_act_onednn_and_fallback_agree(monkeypatch):
    torch.manual_seed(7)
    conv = torch.nn.Conv2d(8, 12, 3, padding=1)
    x = torch.randn(2, 8, 10, 12).contiguous(memory_format=torch.channels_last)
    res = torch.randn(2, 12, 10, 12)
    outs = []
    for flag in (True, False):
        monkeypatch.setattr(fusion, "_POINTWISE", flag and fusion._POINTWISE)
        with torch.inference_mode():
            outs.append([fusion.ConvAct(conv, act)(x, r) for act in ("relu", "leaky_relu", "none") for r in (None, res)])
    for a, b in zip(*outs):
        assert torch.allclose(a, b, atol=1e-5, rtol=0)
    with torch.inference_mode():
        y = conv(x)
    assert torch.allclose(outs[1][5], y + res, atol=1e-5) and torch.allclose(outs[1][0], torch.relu(y), atol=1e-5)


def test_bf16_autocast_fast_path_close_to_reference():
    m = net(8, num_units=1)
    x0, x1 = torch.rand(1, 1, 32, 48), torch.rand(1, 1, 32, 48)

    def run():
        with torch.autocast("cpu", dtype=torch.bfloat16):
            return m.forward_coarse(x0, x1)

    ref, fast = _both(m, run)
    assert fast["conf_matrix"].dtype == torch.float32
    assert torch.allclose(ref["feat_c0"].float(), fast["feat_c0"].float(), atol=0.1, rtol=0.05)
