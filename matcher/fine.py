"""Fine Matches Module: 5x5 windows of the 1/2 fine map around each coarse match, L2 SlimFormer units on the window
tokens, and a 1x1-conv head that predicts the match confidence c and the normalised offset delta of kpt1.

``sample_windows`` takes the same window at any sub-pixel position (bilinear), for refinement passes that re-centre
the image-1 window on the previous estimate (see ``DeepMatcher.refine``).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from matcher.geometry import FINE_STRIDE, WINDOW, window_offsets, window_pixels


def crop_windows(feat_f: torch.Tensor, b_ids: torch.Tensor, ids: torch.Tensor, wc: int) -> torch.Tensor:
    """5x5 windows (fine pixels [4x-1, 4x+3]) of tokens ``ids`` in images ``b_ids``: [B,Cf,Hf,Wf] -> [K,25,Cf].

    Equals unfold(k=5, stride=4, padding=1); the zero padding only ever touches the top/left border.
    """
    padded = F.pad(feat_f, (1, 0, 1, 0))  # shift by one so index -1 becomes 0
    cols, rows = window_pixels(ids, wc)
    return padded.permute(0, 2, 3, 1)[b_ids.unsqueeze(1), rows + 1, cols + 1]


def sample_windows(feat_f: torch.Tensor, b_ids: torch.Tensor, centers: torch.Tensor) -> torch.Tensor:
    """5x5 windows of the fine map centred on image points ``centers`` [K,2] (x, y, input px), bilinear:
    [B,Cf,Hf,Wf] -> [K,25,Cf]. At a token centre this equals ``crop_windows``; off the map the features are 0."""
    _, c, hf, wf = feat_f.shape
    u = (centers.float()[:, None, :] - 0.5) / FINE_STRIDE + window_offsets(device=centers.device)[None]  # [K,25,2]
    grid = torch.stack([u[..., 0] * (2.0 / (wf - 1)) - 1.0, u[..., 1] * (2.0 / (hf - 1)) - 1.0], -1)
    out = feat_f.new_zeros(len(centers), WINDOW * WINDOW, c)
    for b in torch.unique(b_ids).tolist():
        s = b_ids == b
        g = grid[s][None].to(feat_f.dtype)  # [1,Ks,25,2]
        o = F.grid_sample(feat_f[b : b + 1], g, mode="bilinear", padding_mode="zeros", align_corners=True)
        out[s] = o[0].permute(1, 2, 0).to(out.dtype)  # [1,Cf,Ks,25] -> [Ks,25,Cf]
    return out


class FineHead(nn.Module):
    """[K,25,2Cf] window tokens -> conv1x1 x2 -> global max-pool -> conv1x1 x2 -> (confidence logit [K], delta [K,2])."""

    def __init__(self, in_dim: int, dim: int) -> None:
        super().__init__()
        self.pre = nn.Sequential(nn.Conv2d(in_dim, dim, 1), nn.ReLU(inplace=True), nn.Conv2d(dim, dim, 1), nn.ReLU(inplace=True))
        self.post = nn.Sequential(nn.Conv2d(dim, dim, 1), nn.ReLU(inplace=True), nn.Conv2d(dim, dim, 1), nn.ReLU(inplace=True))
        self.conf = nn.Conv2d(dim, 1, 1)
        self.offset = nn.Conv2d(dim, 2, 1)

    def forward(self, tokens: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        k = tokens.shape[0]
        x = tokens.transpose(1, 2).reshape(k, tokens.shape[2], WINDOW, WINDOW)  # row-major tokens -> [K,2Cf,5,5]
        x = self.pre(x)
        x = torch.amax(x, dim=(2, 3), keepdim=True)
        x = self.post(x)
        return self.conf(x).reshape(k), self.offset(x).reshape(k, 2)
