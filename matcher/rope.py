"""2-D axial rotary position encoding (RoPE) for Q and K of the SlimFormer.

Channels [0, C/2) rotate with x, [C/2, C) with y. Within each half, channel pair (2m, 2m+1), m < C/4, is rotated by
the angle pos * theta_m with theta_m = base^(-4m/C). Rotations keep norms, and <R(q,p), R(k,p')> depends on p'-p only.
"""

from __future__ import annotations

import torch
from torch import nn


class RoPE2D(nn.Module):
    """Computes (cos, sin) tables for positions and applies the rotation. No learnable parameters."""

    def __init__(self, dim: int, base: float = 10000.0) -> None:
        super().__init__()
        if dim % 4:
            raise ValueError(f"RoPE2D: dim {dim} must be divisible by 4")
        self.dim = dim
        m = torch.arange(dim // 4, dtype=torch.float64)
        self.register_buffer("theta", (base ** (-4.0 * m / dim)), persistent=False)

    def tables(self, pos: torch.Tensor, dtype: torch.dtype | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """cos/sin tables [..., C/2] for positions pos [..., 2] (x, y); angle k < C/4 uses x, k >= C/4 uses y."""
        dtype = dtype or (torch.float64 if pos.dtype == torch.float64 else torch.float32)
        theta = self.theta.to(device=pos.device)
        pos = pos.to(torch.float64)
        ang = torch.cat([pos[..., :1] * theta, pos[..., 1:2] * theta], dim=-1)
        return torch.cos(ang).to(dtype), torch.sin(ang).to(dtype)

    @staticmethod
    def apply(x: torch.Tensor, cos: torch.Tensor, sin: torch.Tensor) -> torch.Tensor:
        """Rotate x [..., N, C] with tables [N, C/2] (or broadcastable) -> [..., N, C]."""
        x2 = x.unflatten(-1, (-1, 2))
        x0, x1 = x2[..., 0], x2[..., 1]
        cos = cos.to(x.dtype)
        sin = sin.to(x.dtype)
        return torch.stack([x0 * cos - x1 * sin, x0 * sin + x1 * cos], dim=-1).flatten(-2)

    def forward(self, x: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
        cos, sin = self.tables(pos, dtype=x.dtype if x.dtype == torch.float64 else torch.float32)
        return self.apply(x, cos, sin)
