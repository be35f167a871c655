"""FMM windows: the bilinear ``sample_windows`` agrees with the integer ``crop_windows`` and interpolates between them."""

from __future__ import annotations

import torch

from matcher.fine import crop_windows, sample_windows
from matcher.geometry import token_centers


def _feat(b: int = 2, c: int = 3, hc: int = 4, wc: int = 5) -> torch.Tensor:
    torch.manual_seed(0)
    return torch.randn(b, c, 4 * hc, 4 * wc)


def test_sample_windows_at_token_centres_equals_the_crop_including_borders():
    feat = _feat()
    hw_c = (4, 5)
    ids = torch.arange(20).repeat(2)  # every token, top/left border (zero padding) included
    b = torch.arange(2).repeat_interleave(20)
    centres = token_centers(hw_c)[ids]
    assert torch.allclose(sample_windows(feat, b, centres), crop_windows(feat, b, ids, hw_c[1]), atol=1e-5)


def test_sample_windows_moves_with_the_centre_and_interpolates_between_fine_pixels():
    feat = _feat()
    b = torch.tensor([0, 1])
    ids = torch.tensor([6, 13])
    centres = token_centers((4, 5))[ids]
    crop = crop_windows(feat, b, ids, 5)
    # 2 input px = 1 fine px: the window of the right-hand neighbour pixel column
    shifted = sample_windows(feat, b, centres + torch.tensor([2.0, 0.0]))
    right = crop.reshape(2, 5, 5, 3)[:, :, 1:]
    assert torch.allclose(shifted.reshape(2, 5, 5, 3)[:, :, :4], right, atol=1e-5)
    # 1 input px down = half a fine pixel: the mean of the two rows
    half = sample_windows(feat, b, centres + torch.tensor([0.0, 1.0])).reshape(2, 5, 5, 3)
    rows = crop.reshape(2, 5, 5, 3)
    assert torch.allclose(half[:, :4], (rows[:, :4] + rows[:, 1:]) / 2, atol=1e-5)


def test_sample_windows_with_no_points():
    out = sample_windows(_feat(), torch.zeros(0, dtype=torch.long), torch.zeros(0, 2))
    assert out.shape == (0, 25, 3)
