"""Coarse Matches Module: dual-softmax symmetry, exact MNN + threshold on a hand-built matrix, masking."""

from __future__ import annotations

import torch

from matcher.coarse import dual_softmax, mutual_nearest


def test_dual_softmax_symmetric_under_transpose():
    torch.manual_seed(0)
    a, b = torch.randn(2, 7, 16), torch.randn(2, 9, 16)
    g = dual_softmax(a, b, 0.1)
    gt = dual_softmax(b, a, 0.1)
    assert torch.allclose(g, gt.transpose(1, 2), atol=1e-7)
    s = torch.einsum("bnc,bmc->bnm", a, b) / (16 * 0.1)
    assert torch.allclose(g, s.softmax(1) * s.softmax(2), atol=1e-7)


def test_dual_softmax_fp32_under_bf16_autocast():
    a, b = torch.randn(1, 5, 8), torch.randn(1, 6, 8)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        g = dual_softmax(a.bfloat16(), b.bfloat16(), 0.1)
    assert g.dtype == torch.float32


def test_mnn_threshold_exact_on_hand_built_matrix():
    g = torch.tensor(
        [
            [0.90, 0.01, 0.02, 0.00, 0.03],  # (0,0) mutual, kept
            [0.05, 0.10, 0.60, 0.00, 0.00],  # (1,2) mutual, kept
            [0.00, 0.15, 0.00, 0.00, 0.01],  # (2,1) mutual but 0.15 < 0.2: dropped
            [0.00, 0.00, 0.00, 0.40, 0.40],  # tie: first index j=3; column 3's max is row 3 -> (3,3) kept
        ]
    )[None]
    b, i, j = mutual_nearest(g, 0.2)
    assert b.tolist() == [0, 0, 0] and i.tolist() == [0, 1, 3] and j.tolist() == [0, 2, 3]
    assert b.dtype == torch.long
    # column 4: its max (0.40 at row 3) is not row 3's first argmax, so 4 is never used; every row/col at most once
    assert len(set(i.tolist())) == len(i) and len(set(j.tolist())) == len(j)
    b, i, j = mutual_nearest(g, 0.1)
    assert list(zip(i.tolist(), j.tolist())) == [(0, 0), (1, 2), (2, 1), (3, 3)]


def test_mnn_column_max_elsewhere_rejected():
    g = torch.tensor([[0.5, 0.3], [0.6, 0.1]])[None]  # row 0's best is col 0, but col 0's best is row 1
    b, i, j = mutual_nearest(g, 0.2)
    assert list(zip(i.tolist(), j.tolist())) == [(1, 0)]


def test_masked_entries_are_zero():
    a, b = torch.randn(1, 4, 8), torch.randn(1, 5, 8)
    m0 = torch.tensor([[True, True, False, True]])
    m1 = torch.tensor([[True, False, True, True, True]])
    g = dual_softmax(a, b, 0.1, m0, m1)
    assert torch.all(g[0, 2] == 0) and torch.all(g[0, :, 1] == 0)
    valid = g[0][m0[0]][:, m1[0]]
    ref = dual_softmax(a[:, m0[0]], b[:, m1[0]], 0.1)[0]
    assert torch.allclose(valid, ref, atol=1e-6)
