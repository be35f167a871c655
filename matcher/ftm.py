"""Feature Transition Module: multi-receptive-field depthwise convs, each squeezed to C/4 by a 1x1 conv, concatenated.

FTM(F) = [C1(DW1(F)) || C1(DW3(F)) || C1(DW5(F)) || C1(DW7(F))] (paper eq. 1; no norm, activation or residual).
"""

from __future__ import annotations

import torch
from torch import nn


class FeatureTransition(nn.Module):
    def __init__(self, dim: int, kernels: tuple[int, ...] = (1, 3, 5, 7)) -> None:
        super().__init__()
        out = dim // len(kernels)
        self.branches = nn.ModuleList(
            nn.Sequential(nn.Conv2d(dim, dim, k, padding=k // 2, groups=dim), nn.Conv2d(dim, out, 1))
            for k in kernels
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.cat([b(x) for b in self.branches], dim=1)
