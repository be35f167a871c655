"""2-D axial rotary position encoding (RoPE) for Q and K of the SlimFormer.

Channels [0, C/2) rotate with x, [C/2, C) with y. Within each half, channel pair (2m, 2m+1), m < C/4, is rotated by
the angle pos * theta_m with theta_m = base^(-4m/C). Rotations keep norms, and <R(q,p), R(k,p')> depends on p'-p only.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import nn

FastTable = torch.Tensor | tuple[torch.Tensor, torch.Tensor]
_MAX_CACHED = 32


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

    def fast_table(
        self, key: object, pos: Callable[[], torch.Tensor], device: torch.device, dtype: torch.dtype
    ) -> FastTable:
        """Inference table for ``rotate``, cached per (key, device, dtype); ``pos()`` gives the positions [N,2].

        fp32/fp64: complex cos + i sin [N,C/2] (one complex multiply rotates every pair). Other dtypes:
        (cos, sin) [N,C/2,2] as (cos, cos) and (-sin, sin) in that dtype, for a flip-based rotation.
        """
        cache = self.__dict__.setdefault("_fast_tables", {})
        ck = (key, torch.device(device), dtype)
        table = cache.get(ck)
        if table is None:
            with torch.inference_mode(False), torch.no_grad():
                cos, sin = self.tables(pos().to(device), dtype=torch.float64 if dtype == torch.float64 else torch.float32)
                if dtype in (torch.float32, torch.float64):
                    table = torch.complex(cos, sin)
                else:
                    table = (torch.stack([cos, cos], -1).to(dtype), torch.stack([-sin, sin], -1).to(dtype))
            if len(cache) >= _MAX_CACHED:
                cache.clear()
            cache[ck] = table
        return table

    def forward(self, x: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
        cos, sin = self.tables(pos, dtype=x.dtype if x.dtype == torch.float64 else torch.float32)
        return self.apply(x, cos, sin)


def rotate(x: torch.Tensor, table: FastTable) -> torch.Tensor:
    """``RoPE2D.apply`` with a ``fast_table``: x [..., C] (table broadcastable to [..., C/2]) -> contiguous [..., C].

    Pairs (2m, 2m+1) are read as complex numbers, so the rotation is one complex multiply (fp32/fp64) or, for
    half types, x * (cos, cos) + flip(x) * (-sin, sin) -- no gathers, no concatenation.
    """
    if isinstance(table, torch.Tensor):
        ok = x.stride(-1) == 1 and x.storage_offset() % 2 == 0 and all(s % 2 == 0 for s in x.stride()[:-1])
        xc = torch.view_as_complex((x if ok else x.contiguous()).unflatten(-1, (-1, 2)))
        return torch.view_as_real(xc * table).flatten(-2)
    cos, sin = table
    x2 = x.unflatten(-1, (-1, 2))
    out = x2.flip(-1).mul_(sin.to(x.dtype))
    return out.addcmul_(x2, cos.to(x.dtype)).flatten(-2)
