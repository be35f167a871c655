"""Fine Matches Module: 5x5 windows of the 1/2 fine map around each coarse match, L2 SlimFormer units on the window
tokens, and a 1x1-conv head that predicts the match confidence c and the normalised offset delta of kpt1.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from matcher.geometry import WINDOW, window_pixels


def crop_windows(feat_f: torch.Tensor, b_ids: torch.Tensor, ids: torch.Tensor, wc: int) -> torch.Tensor:
    """5x5 windows (fine pixels [4x-1, 4x+3]) of tokens ``ids`` in images ``b_ids``: [B,Cf,Hf,Wf] -> [K,25,Cf].

    Equals unfold(k=5, stride=4, padding=1); the zero padding only ever touches the top/left border.
    """
    padded = F.pad(feat_f, (1, 0, 1, 0))  # shift by one so index -1 becomes 0
    cols, rows = window_pixels(ids, wc)
    return padded.permute(0, 2, 3, 1)[b_ids.unsqueeze(1), rows + 1, cols + 1]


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
