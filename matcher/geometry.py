"""Coordinate conventions shared by the network, the inference API and the training code.

Pixel centres sit at integer coordinates. A coarse token (x, y) covers image pixels [8x, 8x+7] x [8y, 8y+7], so its
centre is (8x+3.5, 8y+3.5). A fine (1/2) pixel u covers image pixels 2u and 2u+1 (centre 2u+0.5). The FMM window of
token (x, y) is fine pixels [4x-1, 4x+3] (5x5, covering the whole 8x8 cell).
"""

from __future__ import annotations

import numpy as np
import torch

COARSE_STRIDE = 8
FINE_STRIDE = 2
WINDOW = 5


def token_centers(hw_c: tuple[int, int], device=None, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """Image coordinates (x, y) of every coarse token centre, row-major (n = y*Wc + x): [Hc*Wc, 2]."""
    hc, wc = int(hw_c[0]), int(hw_c[1])
    ys, xs = torch.meshgrid(
        torch.arange(hc, device=device, dtype=dtype), torch.arange(wc, device=device, dtype=dtype), indexing="ij"
    )
    return torch.stack([xs.reshape(-1), ys.reshape(-1)], dim=-1) * COARSE_STRIDE + (COARSE_STRIDE - 1) / 2


def token_grid(hw_c: tuple[int, int], device=None, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """Token positions (x, y) in token units, row-major: [Hc*Wc, 2] (the coarse RoPE positions)."""
    hc, wc = int(hw_c[0]), int(hw_c[1])
    ys, xs = torch.meshgrid(
        torch.arange(hc, device=device, dtype=dtype), torch.arange(wc, device=device, dtype=dtype), indexing="ij"
    )
    return torch.stack([xs.reshape(-1), ys.reshape(-1)], dim=-1)


def cell_index(p: torch.Tensor, hw_c: tuple[int, int]) -> torch.Tensor:
    """Coarse token index of image points p [...,2]: floor((p_y+0.5)/8)*Wc + floor((p_x+0.5)/8).

    Points outside the grid get -1.
    """
    hc, wc = int(hw_c[0]), int(hw_c[1])
    cx = torch.floor((p[..., 0] + 0.5) / COARSE_STRIDE).long()
    cy = torch.floor((p[..., 1] + 0.5) / COARSE_STRIDE).long()
    inside = (cx >= 0) & (cx < wc) & (cy >= 0) & (cy < hc)
    return torch.where(inside, cy * wc + cx, torch.full_like(cx, -1))


def window_offsets(device=None, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """Positions of the 25 window pixels relative to the cell centre, in fine pixels, row-major: [25, 2] (x, y).

    Window pixel (dx, dy), dx, dy in 0..4, is fine pixel (4x-1+dx, 4y-1+dy); the cell centre is at fine 4x+1.5,
    so the offsets are dx - 2.5 in {-2.5, ..., 1.5}.
    """
    r = torch.arange(WINDOW, device=device, dtype=dtype) - 2.5
    ys, xs = torch.meshgrid(r, r, indexing="ij")
    return torch.stack([xs.reshape(-1), ys.reshape(-1)], dim=-1)


def window_pixels(i_ids: torch.Tensor, wc: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Fine-map pixel indices (cols, rows) [K, 25] of the 5x5 windows of tokens ``i_ids`` (may be -1 at top/left)."""
    x = (i_ids % wc).unsqueeze(1)
    y = torch.div(i_ids, wc, rounding_mode="floor").unsqueeze(1)
    d = torch.arange(WINDOW, device=i_ids.device)
    dy, dx = torch.meshgrid(d, d, indexing="ij")
    cols = 4 * x - 1 + dx.reshape(1, -1)
    rows = 4 * y - 1 + dy.reshape(1, -1)
    return cols, rows


def rescale_points(p, scale_xy):
    """Map points from a resized image back to the original: p_orig = (p + 0.5) * s - 0.5, s = orig / resized.

    Works on numpy arrays and torch tensors [..., 2]; ``scale_xy`` is (sx, sy).
    """
    sx, sy = float(scale_xy[0]), float(scale_xy[1])
    if isinstance(p, torch.Tensor):
        s = torch.tensor([sx, sy], dtype=p.dtype, device=p.device)
    else:
        p = np.asarray(p)
        s = np.array([sx, sy], dtype=p.dtype if p.dtype.kind == "f" else np.float64)
    return (p + 0.5) * s - 0.5
