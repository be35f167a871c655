"""Coordinate conventions: token centres, window crop, offset scale, resize back to original pixels."""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from matcher.config import load_preset
from matcher.fine import crop_windows
from matcher.geometry import cell_index, rescale_points, token_centers, window_offsets, window_pixels
from matcher.model import DeepMatcher


def test_token_centers_row_major():
    p = token_centers((3, 4))
    assert p.shape == (12, 2)
    assert p[0].tolist() == [3.5, 3.5] and p[1].tolist() == [11.5, 3.5] and p[4].tolist() == [3.5, 11.5]
    assert torch.equal(cell_index(p, (3, 4)), torch.arange(12))
    assert cell_index(torch.tensor([[-1.0, 0.0], [32.0, 0.0]]), (3, 4)).tolist() == [-1, -1]


def test_window_covers_cell_and_equals_unfold():
    hc, wc = 4, 6
    feat = torch.randn(2, 3, 4 * hc, 4 * wc)
    ids = torch.arange(hc * wc)
    b = torch.ones_like(ids)
    win = crop_windows(feat, b, ids, wc)  # [K,25,C]
    unf = F.unfold(feat, kernel_size=5, stride=4, padding=1)  # [B, C*25, N]
    ref = unf[1].reshape(3, 25, hc * wc).permute(2, 1, 0)
    assert torch.equal(win, ref)
    cols, rows = window_pixels(ids, wc)
    for n in range(hc * wc):
        x, y = n % wc, n // wc
        # the cell's fine pixels 4x..4x+3 (image pixels 8x..8x+7) all lie in the window
        assert set(range(4 * x, 4 * x + 4)) <= set(cols[n].tolist())
        assert set(range(4 * y, 4 * y + 4)) <= set(rows[n].tolist())
    # window offsets are relative to the cell centre (fine 4x + 1.5)
    off = window_offsets()
    assert torch.allclose(cols[7].float() - (4 * (7 % wc) + 1.5), off[:, 0])
    assert torch.allclose(rows[7].float() - (4 * (7 // wc) + 1.5), off[:, 1])
    # fine pixel u has image centre 2u + 0.5: the cell centre (fine 4x + 1.5) is the token centre 8x + 3.5
    cell_centre_fine = cols[7].float() - off[:, 0]
    assert torch.allclose(2 * cell_centre_fine + 0.5, token_centers((hc, wc))[7, 0].expand(25))


def test_offset_scale_and_cell_centre():
    torch.manual_seed(0)
    cfg = load_preset("deepmatcher-cpu", dict(stem_dim=8, backbone_widths=[8, 16, 32], coarse_dim=32, fine_dim=16,
                                              num_units=1, fine_units=1, fine_head_dim=16, confidence_threshold=0.5))
    m = DeepMatcher(cfg).eval()
    hc, wc = 3, 4
    g = torch.zeros(1, 12, 12)
    g[0, 1, 5] = 0.9
    g[0, 6, 2] = 0.7
    coarse = {"conf_matrix": g, "feat_f0": torch.randn(1, 16, 12, 16), "feat_f1": torch.randn(1, 16, 12, 16),
              "hw0_c": (hc, wc), "hw1_c": (hc, wc)}
    with torch.no_grad():
        for conv in (m.fine_head.conf, m.fine_head.offset):
            conv.weight.zero_()
        m.fine_head.conf.bias.fill_(5.0)
        m.fine_head.offset.bias.copy_(torch.tensor([0.25, -0.5]))
        out = m.match_coarse(coarse)
    assert out["i_ids"].tolist() == [1, 6] and out["j_ids"].tolist() == [5, 2]
    centers = token_centers((hc, wc))
    assert torch.equal(out["kpts0"], centers[[1, 6]])
    assert torch.allclose(out["kpts1"], centers[[5, 2]] + 4 * torch.tensor([0.25, -0.5]))
    assert torch.allclose(out["mconf"], torch.tensor([0.9, 0.7]))
    assert torch.allclose(out["score"], out["mconf"] * torch.sigmoid(torch.tensor(5.0)))
    with torch.no_grad():
        m.fine_head.offset.bias.zero_()
        m.fine_head.conf.bias.fill_(-5.0)  # c < 0.5: every match dropped
        assert len(m.match_coarse(coarse)["kpts0"]) == 0
        m.fine_head.conf.bias.fill_(5.0)
        assert torch.equal(m.match_coarse(coarse)["kpts1"], centers[[5, 2]])  # delta = 0: the cell centre


def test_rescale_round_trip_exact():
    p = np.array([[0.0, 0.0], [3.5, 11.5], [319.0, 239.0]])
    s = (640 / 320, 480 / 240)
    q = rescale_points(p, s)
    assert np.allclose(q, (p + 0.5) * np.array(s) - 0.5)
    back = rescale_points(q, (1 / s[0], 1 / s[1]))
    assert np.allclose(back, p, atol=1e-12)
    # the image corners' pixel edges map onto each other: -0.5 -> -0.5, w-0.5 -> W-0.5
    assert np.allclose(rescale_points(np.array([[-0.5, -0.5], [319.5, 239.5]]), s), [[-0.5, -0.5], [639.5, 479.5]])
    t = rescale_points(torch.tensor(p, dtype=torch.float64), s)
    assert np.allclose(t.numpy(), q)
