"""Inference refinement (matcher/refine.py, matcher/window_former.py) == the reference ``refine`` / SlimFormer layer.

The reference path is what training runs; ``fast_inference = False`` forces it in eval mode.
"""

from __future__ import annotations

import pytest
import torch

from matcher.config import load_preset
from matcher.fine import crop_windows, sample_windows
from matcher.geometry import token_centers, window_offsets
from matcher.model import DeepMatcher
from matcher.refine import refine_fast
from matcher.rope import RoPE2D
from matcher.slimformer import SlimFormerLayer
from matcher.window_former import window_layer, window_weights
from tests.matcher_support import randomise_norms

TINY = dict(stem_dim=8, backbone_widths=[8, 16, 24], coarse_dim=32, fine_dim=16, num_units=1, fine_units=1,
            fine_head_dim=32, match_threshold=0.0, confidence_threshold=0.0)


def _net(seed: int = 0, **kw) -> DeepMatcher:
    torch.manual_seed(seed)
    m = DeepMatcher(load_preset("deepmatcher-cpu", {**TINY, **kw})).eval()
    randomise_norms(m, torch.Generator().manual_seed(seed), var_spread=1.0, layer_scale=True)
    return m


def _coarse(m: DeepMatcher, batch: int = 2, hw0=(64, 96), hw1=(56, 80)):
    torch.manual_seed(1)
    with torch.inference_mode():
        c = m.forward_coarse(torch.rand(batch, 1, *hw0), torch.rand(batch, 1, *hw1))
        b, i, j = m.select_matches(c["conf_matrix"])
    assert len(b) > 10
    return c, b, i, j


def _reference(m: DeepMatcher, c, b, i, j) -> dict:
    with torch.inference_mode():
        m.fast_inference = False
        try:
            return m.refine(c, b, i, j)
        finally:
            m.fast_inference = True


@pytest.mark.parametrize("passes,symmetric,anchor", [(2, True, False), (2, False, False), (1, True, False),
                                                     (3, True, False), (2, True, True)])
def test_fast_refinement_equals_reference_within_1e3_px(passes, symmetric, anchor):
    m = _net(0, fine_passes=passes, symmetric_fine=symmetric, symmetric_anchor=anchor)
    c, b, i, j = _coarse(m)
    ref = _reference(m, c, b, i, j)
    with torch.inference_mode():
        fast = m.refine(c, b, i, j)
        f1 = m.forward_fine(c, b, i, j)
    moved = (ref["kpts1"] - token_centers(c["hw1_c"])[j]).norm(dim=1)
    assert float(moved.median()) > (0.05 if anchor else 0.2)  # the fine stage really moves the points
    for key in ("kpts0", "kpts1"):
        assert float((fast[key] - ref[key]).abs().max()) < 1e-3
    assert torch.allclose(fast["confidence"], ref["confidence"], atol=1e-5)
    if passes > 1:
        assert not torch.allclose(ref["kpts1"], token_centers(c["hw1_c"])[j] + 4 * f1["offset"], atol=1e-2)


def test_anchored_symmetric_keeps_kpt0_on_the_centre_and_moves_the_midpoint_with_it():
    plain = _net(0, fine_passes=2, symmetric_fine=True)
    anchored = _net(0, fine_passes=2, symmetric_fine=True, symmetric_anchor=True)
    c, b, i, j = _coarse(plain)
    with torch.inference_mode():
        p, a = plain.refine(c, b, i, j), anchored.refine(c, b, i, j)
    centres = token_centers(c["hw0_c"])[i]
    assert torch.equal(a["kpts0"], centres) and float((p["kpts0"] - centres).norm(dim=1).median()) > 0.1
    # the same correspondence displacement: kpt1 - kpt0 is kept
    assert torch.allclose(a["kpts1"] - a["kpts0"], p["kpts1"] - p["kpts0"], atol=1e-4)
    assert torch.equal(a["confidence"], p["confidence"])


def test_results_do_not_depend_on_the_chunk_size():
    m = _net(1, fine_passes=2, symmetric_fine=True)
    c, b, i, j = _coarse(m)
    with torch.inference_mode():
        whole = refine_fast(m, c, b, i, j, chunk=10_000)
        pieces = refine_fast(m, c, b, i, j, chunk=7)
    for key in ("kpts0", "kpts1", "confidence"):
        assert torch.allclose(whole[key], pieces[key], atol=1e-5, rtol=0)


def test_paper_setting_is_bit_identical_to_the_single_fmm_pass():
    m = _net(2)  # fine_passes 1, symmetric_fine false: the paper's FMM, not routed through refine_fast
    c, b, i, j = _coarse(m)
    with torch.inference_mode():
        r = m.refine(c, b, i, j)
        f = m.forward_fine(c, b, i, j)
    assert torch.equal(r["kpts1"], token_centers(c["hw1_c"])[j] + 4.0 * f["offset"])
    assert torch.equal(r["kpts0"], token_centers(c["hw0_c"])[i]) and torch.equal(r["confidence"], f["confidence"])


def test_no_matches():
    m = _net(3, fine_passes=2, symmetric_fine=True)
    c, _, _, _ = _coarse(m)
    empty = torch.zeros(0, dtype=torch.long)
    with torch.inference_mode():
        r = m.refine(c, empty, empty, empty)
    assert r["kpts0"].shape == (0, 2) and r["kpts1"].shape == (0, 2) and r["confidence"].shape == (0,)


def test_bf16_refinement_stays_close_to_fp32():
    m = _net(4, fine_passes=2, symmetric_fine=True)
    c, b, i, j = _coarse(m, batch=1)
    ref = _reference(m, c, b, i, j)
    with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
        fast = m.refine(c, b, i, j)
    err = (fast["kpts1"] - ref["kpts1"]).norm(dim=1)
    assert fast["kpts1"].dtype == torch.float32 and float(err.median()) < 0.05


@pytest.mark.parametrize("v_source", ["query", "source"])
def test_window_layer_equals_the_reference_layer_fp64(v_source):
    torch.manual_seed(5)
    c, k = 32, 6
    layer = SlimFormerLayer(c, 4, xi_init=0.5, v_source=v_source).double().eval()
    randomise_norms(layer, torch.Generator().manual_seed(5), var_spread=1.0, layer_scale=True)
    rope = RoPE2D(c)
    pos = window_offsets(dtype=torch.float64)
    u, r = torch.randn(k, 25, c, dtype=torch.float64), torch.randn(k, 25, c, dtype=torch.float64)
    tables = rope.tables(pos)
    w = window_weights(layer, rope, pos, torch.float64)
    with torch.no_grad():
        for ref, fast in [
            (layer(u, r, tables, tables), window_layer(w, u.transpose(0, 1), r.transpose(0, 1))),
            (layer(u, u, tables, tables), window_layer(w, u.transpose(0, 1).contiguous(), None)),
        ]:
            assert torch.allclose(fast.transpose(0, 1), ref, atol=1e-11, rtol=0)


def test_token_major_windows_are_the_transposed_windows():
    torch.manual_seed(6)
    feat = torch.randn(2, 3, 16, 20)
    b, ids = torch.tensor([0, 1, 1]), torch.tensor([0, 7, 19])
    crop = crop_windows(feat, b, ids, 5)
    assert torch.equal(crop_windows(feat, b, ids, 5, token_major=True), crop.transpose(0, 1))
    centres = token_centers((4, 5))[ids] + torch.tensor([0.7, -1.3])
    assert torch.equal(sample_windows(feat, b, centres, token_major=True), sample_windows(feat, b, centres).transpose(0, 1))


def test_bf16_map_is_sampled_at_the_exact_position_near_the_border():
    """A bf16 sampling grid has ~0.4 % resolution over [-1, 1]: ~1 input px at x = 600 in a 640 px image."""
    torch.manual_seed(7)
    feat = torch.randn(1, 4, 240, 320)
    centre = torch.tensor([[601.3, 455.7]])
    b = torch.zeros(1, dtype=torch.long)
    exact = sample_windows(feat, b, centre)
    half = sample_windows(feat.bfloat16(), b, centre)
    assert half.dtype == torch.bfloat16
    assert torch.allclose(half.float(), sample_windows(feat.bfloat16().float(), b, centre), atol=1e-2, rtol=1e-2)
    assert float((half.float() - exact).abs().max()) < 0.05
