"""SlimFormer layer (vector-based attention + RoPE + FFN on [U||M] + per-channel layer scale) and the interleaved
self/cross stack used at the coarse level and inside the Fine Matches Module.

Slim(U, R), U [B,Nu,C], R [B,Nr,C]:
    Q = Lin(U), K = Lin(R), V = Lin(U) (or Lin(R), ``v_source="source"``);  Q~, K~ = RoPE(Q, pos_U), RoPE(K, pos_R)
    a = softmax_Nu(Lin_C->1(Q~)/sqrt C);  q = sum a Q~;  P = q * K~
    b = softmax_Nr(Lin_C->1(P)/sqrt C);   k = sum b P;   Lam = k * V
    M = LN(Lin(Lam) + Q~);  out = U + xi * LN(FFN([U || M]))
Cost is linear in the number of tokens (16 C^2 MACs per token).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from matcher.rope import RoPE2D

Tables = tuple[torch.Tensor, torch.Tensor]


def _masked_softmax(logits: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    """Softmax over tokens (dim 1) of logits [B,N,1] in >= fp32; masked (False) tokens get weight 0."""
    if logits.dtype in (torch.float16, torch.bfloat16):
        logits = logits.float()
    if mask is not None:
        logits = logits.masked_fill(~mask.unsqueeze(-1), float("-inf"))
    return torch.softmax(logits, dim=1)


class SlimFormerLayer(nn.Module):
    """One SlimFormer layer Slim(U, R); a self layer when called with R = U."""

    def __init__(self, dim: int, ffn_ratio: int = 4, xi_init: float = 0.1, v_source: str = "query") -> None:
        super().__init__()
        self.dim = dim
        self.v_source = v_source
        self.q_proj = nn.Linear(dim, dim)
        self.k_proj = nn.Linear(dim, dim)
        self.v_proj = nn.Linear(dim, dim)
        self.q_imp = nn.Linear(dim, 1)
        self.k_imp = nn.Linear(dim, 1)
        self.mlp = nn.Linear(dim, dim)
        self.norm1 = nn.LayerNorm(dim)
        self.ffn = nn.Sequential(nn.Linear(2 * dim, ffn_ratio * dim), nn.GELU(), nn.Linear(ffn_ratio * dim, dim))
        self.norm2 = nn.LayerNorm(dim)
        self.xi = nn.Parameter(torch.full((dim,), float(xi_init)))
        self._scale = 1.0 / math.sqrt(dim)
        for m in self.modules():
            if isinstance(m, nn.Linear):
                nn.init.xavier_uniform_(m.weight)
                nn.init.zeros_(m.bias)

    def forward(
        self,
        u: torch.Tensor,
        r: torch.Tensor,
        rope_u: Tables,
        rope_r: Tables,
        mask_u: torch.Tensor | None = None,
        mask_r: torch.Tensor | None = None,
    ) -> torch.Tensor:
        q = RoPE2D.apply(self.q_proj(u), *rope_u)
        k = RoPE2D.apply(self.k_proj(r), *rope_r)
        v = self.v_proj(u if self.v_source == "query" else r)
        a = _masked_softmax(self.q_imp(q) * self._scale, mask_u).to(q.dtype)  # [B,Nu,1]
        g_q = torch.bmm(a.transpose(1, 2), q)  # [B,1,C] global query
        p = g_q * k  # [B,Nr,C]
        b = _masked_softmax(self.k_imp(p) * self._scale, mask_r).to(p.dtype)
        g_k = torch.bmm(b.transpose(1, 2), p)  # [B,1,C] global key
        m = self.norm1(self.mlp(g_k * v) + q)
        out = self.norm2(self.ffn(torch.cat([u, m], dim=-1)))
        return u + self.xi * out


class SlimFormerStack(nn.Module):
    """``num_units`` units, each: A <- S(A,A); B <- S(B,B); A <- X(A,B); B <- X(B,A') with A' the updated A.

    Self and cross layers are distinct (2 layers per unit); images A and B share them.
    """

    def __init__(self, dim: int, num_units: int, ffn_ratio: int, xi_init: float, v_source: str) -> None:
        super().__init__()
        self.self_layers = nn.ModuleList(
            SlimFormerLayer(dim, ffn_ratio, xi_init, "query") for _ in range(num_units)
        )
        self.cross_layers = nn.ModuleList(
            SlimFormerLayer(dim, ffn_ratio, xi_init, v_source) for _ in range(num_units)
        )

    def forward(
        self,
        a: torch.Tensor,
        b: torch.Tensor,
        rope_a: Tables,
        rope_b: Tables,
        mask_a: torch.Tensor | None = None,
        mask_b: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        same = a.shape == b.shape and rope_a[0].shape == rope_b[0].shape and (mask_a is None) == (mask_b is None)
        if same:
            rope_ab = _cat_tables(rope_a, rope_b, a.shape[0])
            mask_ab = None if mask_a is None else torch.cat([mask_a, mask_b], 0)
        for self_layer, cross_layer in zip(self.self_layers, self.cross_layers):
            if same:
                # A and B go through the same self layer independently: batch them (identical maths).
                ab = torch.cat([a, b], 0)
                a, b = self_layer(ab, ab, rope_ab, rope_ab, mask_ab, mask_ab).split([a.shape[0], b.shape[0]], 0)
            else:
                a = self_layer(a, a, rope_a, rope_a, mask_a, mask_a)
                b = self_layer(b, b, rope_b, rope_b, mask_b, mask_b)
            a = cross_layer(a, b, rope_a, rope_b, mask_a, mask_b)
            b = cross_layer(b, a, rope_b, rope_a, mask_b, mask_a)
        return a, b


def _cat_tables(ta: Tables, tb: Tables, batch: int) -> Tables:
    """Tables for a batch [A; B]: shared [N,C/2] tables stay shared when equal, else they are stacked per sample."""
    if ta[0].dim() == 2 and (ta[0] is tb[0] or torch.equal(ta[0], tb[0])):
        return ta
    def per_sample(t: torch.Tensor) -> torch.Tensor:
        return t.unsqueeze(0).expand(batch, -1, -1) if t.dim() == 2 else t
    return (
        torch.cat([per_sample(ta[0]), per_sample(tb[0])], 0),
        torch.cat([per_sample(ta[1]), per_sample(tb[1])], 0),
    )
