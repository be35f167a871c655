"""Loss values (spec §5) against hand-computed numbers on constructed inputs."""

from __future__ import annotations

import math

import torch

from matcher.train.losses import LossConfig, confidence_loss, focal_matching_loss, offset_loss, total_loss


def test_focal_loss_hand_computed_with_denominators():
    G = torch.tensor([[[0.8, 0.1, 0.05], [0.2, 0.6, 0.1]]])
    E = torch.tensor([[[True, False, False], [False, True, False]]])
    a, g = 0.25, 2.0
    pos = [0.8, 0.6]
    neg = [0.1, 0.05, 0.2, 0.1]
    lp = sum(-a * (1 - x) ** g * math.log(x) for x in pos) / 2  # |E| = 2
    ln = sum(-(1 - a) * x**g * math.log(1 - x) for x in neg) / 4  # Nneg = 6 - 2
    assert math.isclose(float(focal_matching_loss(G, E)), lp + ln, rel_tol=1e-6)


def test_focal_loss_mask_excludes_padded_entries():
    G = torch.tensor([[[0.8, 0.1, 0.9], [0.2, 0.6, 0.9]]])
    E = torch.tensor([[[True, False, False], [False, True, False]]])
    mask = torch.tensor([[[True, True, False], [True, True, False]]])  # column 2 padded
    a, g = 0.25, 2.0
    lp = sum(-a * (1 - x) ** g * math.log(x) for x in (0.8, 0.6)) / 2
    ln = sum(-(1 - a) * x**g * math.log(1 - x) for x in (0.1, 0.2)) / 2
    assert math.isclose(float(focal_matching_loss(G, E, mask)), lp + ln, rel_tol=1e-6)


def test_focal_loss_empty_E_is_negatives_only():
    G = torch.tensor([[[0.5, 0.5]]])
    E = torch.zeros(1, 1, 2, dtype=torch.bool)
    ln = -(0.75) * 0.25 * math.log(0.5)
    assert math.isclose(float(focal_matching_loss(G, E)), ln, rel_tol=1e-6)


def test_offset_loss_uses_positives_and_normalised_units():
    off = torch.tensor([[0.5, 0.0], [1.0, 1.0], [9.0, 9.0]])
    dgt = torch.tensor([[4.0, 0.0], [0.0, 4.0], [0.0, 0.0]])  # /4 -> (1,0), (0,1)
    y = torch.tensor([True, True, False])
    expect = ((0.5 - 1) ** 2 + 0 + (1 - 0) ** 2 + (1 - 1) ** 2) / 2  # K+ = 2
    assert math.isclose(float(offset_loss(off, dgt, y)), expect, rel_tol=1e-6)
    assert float(offset_loss(off, dgt, torch.zeros(3, dtype=torch.bool))) == 0.0


def test_confidence_loss_mean_over_labelled():
    logits = torch.tensor([0.0, 2.0, -1.0, 5.0])
    y = torch.tensor([True, False, False, True])
    valid = torch.tensor([True, True, True, False])
    sig = lambda z: 1 / (1 + math.exp(-z))  # noqa: E731
    expect = -(math.log(sig(0.0)) + math.log(1 - sig(2.0)) + math.log(1 - sig(-1.0))) / 3
    assert math.isclose(float(confidence_loss(logits, y, valid)), expect, rel_tol=1e-6)


def test_total_weights_beta_phi():
    G = torch.tensor([[[0.8, 0.2], [0.3, 0.7]]])
    E = torch.eye(2, dtype=torch.bool)[None]
    off = torch.tensor([[0.1, 0.2]])
    logits = torch.tensor([0.3])
    d = torch.tensor([[1.0, 1.0]])
    v = torch.tensor([True])
    y = torch.tensor([True])
    out = total_loss(G, E, None, off, logits, d, v, y, LossConfig())
    expect = out["loss_m"] + 0.2 * out["loss_r"] + 0.2 * out["loss_c"]
    assert torch.isclose(out["loss"], expect)
    assert math.isclose(float(out["loss_r"]), (0.1 - 0.25) ** 2 + (0.2 - 0.25) ** 2, rel_tol=1e-5)


def test_fused_focal_path_matches_dense_masked_path():
    torch.manual_seed(0)
    G = torch.rand(2, 30, 40).clamp(0.01, 0.99).requires_grad_()
    E = torch.rand(2, 30, 40) > 0.97
    l1 = focal_matching_loss(G, E)
    (g1,) = torch.autograd.grad(l1, G)
    l2 = focal_matching_loss(G, E, torch.ones_like(E))
    (g2,) = torch.autograd.grad(l2, G)
    assert torch.allclose(l1, l2, atol=1e-6) and torch.allclose(g1, g2, rtol=1e-4, atol=1e-7)


def test_unknown_entries_leave_the_negatives_on_both_paths():
    torch.manual_seed(1)
    G = torch.rand(2, 30, 40).clamp(0.01, 0.99).requires_grad_()
    E = torch.rand(2, 30, 40) > 0.97
    U = torch.rand(2, 30, 40) > 0.8
    fast = focal_matching_loss(G, E, unknown=U)
    dense = focal_matching_loss(G, E, ~(U & ~E))  # the same entries out through the mask
    assert torch.allclose(fast, dense, atol=1e-6)
    (gu,) = torch.autograd.grad(fast, G)
    # unknown entries get no gradient (up to the rounding of the fused sum's correction)
    assert gu[U & ~E].abs().max() < 1e-4 * gu[~U & ~E].abs().max()
    assert torch.allclose(focal_matching_loss(G, E, unknown=torch.zeros_like(U)), focal_matching_loss(G, E))


def test_epipolar_unknowns_are_the_unlabelled_entries_near_the_lines():
    from matcher.train.losses import epipolar_unknowns

    hw = (4, 5)  # token centres (8x + 3.5, 8y + 3.5)
    n = hw[0] * hw[1]
    F = torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # x-translation: lines are rows
    gt = torch.zeros(2, n, n, dtype=torch.bool)
    gt[:, 6, 7] = True  # token 6 (row 1) matched to 7: row 6 and column 7 are labelled
    band = torch.tensor([4.0, 0.0])  # the second pair has no band
    u = epipolar_unknowns(gt, torch.stack([F, F]), band, hw, hw)
    row = torch.arange(n) // hw[1]
    near = row[:, None] == row[None, :]
    free = torch.ones(n, dtype=torch.bool)
    free0, free1 = free.clone(), free.clone()
    free0[6], free1[7] = False, False
    assert torch.equal(u[0], near & free0[:, None] & free1[None, :])
    assert not u[1].any()
    assert epipolar_unknowns(gt, torch.stack([F, F]), torch.zeros(2), hw, hw) is None
