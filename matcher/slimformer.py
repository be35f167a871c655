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
from types import SimpleNamespace

import torch
import torch.nn.functional as F
from torch import nn

from matcher.fusion import cached, module_key
from matcher.rope import FastTable, RoPE2D, rotate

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

    # ---- inference path (eval, no autograd): same maths, fused weights, fewer passes over [B,N,C] ----------------
    def _fused(self) -> SimpleNamespace:
        return cached(self, "_fused_cache", module_key(self), self._build_fused)

    def _build_fused(self) -> SimpleNamespace:
        """Derived weights. With P = g_q*K~: Lin(P) = K~ (g_q w_k) and sum b P = g_q * sum b K~; with Lam = g_k*V,
        V = X Wv^T + bv: Lin(Lam) = X (Wv^T diag(g_k) Wm^T) + (bv diag(g_k) Wm^T + bm), one [C,C] weight per
        sample, so P, Lam and V are never formed. FFN([U||M]) = W1u U + W1m M (no concat; W1u U joins the Q/K
        projection), 1/sqrt(C) is folded into the importance weights and xi into the second LayerNorm."""
        c, s = self.dim, self._scale
        w1, b1 = self.ffn[0].weight, self.ffn[0].bias
        wq, wk, bq, bk = self.q_proj.weight, self.k_proj.weight, self.q_proj.bias, self.k_proj.bias
        return SimpleNamespace(
            w_self=torch.cat([wq, wk, w1[:, :c]]), b_self=torch.cat([bq, bk, b1]),  # U = R: q | k | W1u U + b1
            w_u=torch.cat([wq, w1[:, :c]]), b_u=torch.cat([bq, b1]), w_r=wk, b_r=bk,
            wv_t=self.v_proj.weight.t().contiguous(), bv=self.v_proj.bias,
            wa=(self.q_imp.weight[0] * s).contiguous(), ba=self.q_imp.bias * s,
            wk=self.k_imp.weight[0] * s, bk=(self.k_imp.bias * s).reshape(1, 1, 1),
            wm_t=self.mlp.weight.t().contiguous(), bm=self.mlp.bias,
            w1m_t=w1[:, c:].t().contiguous(), w2=self.ffn[2].weight, b2=self.ffn[2].bias,
            ln1=(self.norm1.weight, self.norm1.bias, self.norm1.eps),
            ln2=(self.xi * self.norm2.weight, self.xi * self.norm2.bias, self.norm2.eps),
        )

    def forward_fast(
        self,
        u: torch.Tensor,
        r: torch.Tensor,
        rope_u: FastTable,
        rope_r: FastTable,
        mask_u: torch.Tensor | None = None,
        mask_r: torch.Tensor | None = None,
        out: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """``forward`` for inference with ``RoPE2D.fast_table`` tables; a self layer when ``r is u``. ``out`` may be
        ``u`` itself (the update is then written in place)."""
        f = self._fused()
        bsz, nu, c = u.shape
        if r is u:
            proj = F.linear(u, f.w_self, f.b_self)  # [B,N,6C]
            qk = rotate(proj[..., : 2 * c].unflatten(-1, (2, c)), _per_pair(rope_u))  # [B,N,2,C]
            q, k, h_u = qk[:, :, 0], qk[:, :, 1], proj[..., 2 * c :]
        else:
            pu = F.linear(u, f.w_u, f.b_u)
            q, k, h_u = rotate(pu[..., :c], rope_u), rotate(F.linear(r, f.w_r, f.b_r), rope_r), pu[..., c:]
        v_in = u if self.v_source == "query" else r
        dt = q.dtype
        la = torch.addmv(f.ba.to(dt).expand(bsz * nu), q.reshape(bsz * nu, c), f.wa.to(dt)).view(bsz, nu, 1)
        a = _masked_softmax(la, mask_u).to(dt)
        g_q = torch.bmm(a.transpose(1, 2), q)  # [B,1,C]
        lb = torch.baddbmm(f.bk.to(dt), k, (g_q * f.wk.to(dt)).transpose(1, 2))  # [B,Nr,1] = Lin(P)/sqrt C
        b = _masked_softmax(lb, mask_r).to(dt)
        g_k = g_q * torch.bmm(b.transpose(1, 2), k)  # [B,1,C] = sum b P
        w_lam = torch.matmul(f.wv_t.to(dt) * g_k, f.wm_t.to(dt))  # [B,C,C]
        b_lam = torch.matmul(f.bv.to(dt) * g_k, f.wm_t.to(dt)) + f.bm.to(dt)  # [B,1,C]
        x = torch.baddbmm(q, v_in.to(dt), w_lam)  # Q~ + Lin(Lam) - b_lam
        m = F.layer_norm(x.add_(b_lam), (c,), *f.ln1[:2], f.ln1[2])
        h = h_u.reshape(bsz * nu, h_u.shape[-1])
        h = h.addmm_(m.reshape(bsz * nu, c).to(h.dtype), f.w1m_t.to(h.dtype))  # in place: W1u U + b1 + W1m M
        y = F.layer_norm(F.linear(F.gelu(h), f.w2, f.b2), (c,), *f.ln2[:2], f.ln2[2]).view(bsz, nu, c)
        return torch.add(u, y, out=out) if out is not None else u + y


def _per_pair(table: FastTable) -> FastTable:
    """A [N, ...] table broadcast over the q|k axis of [B,N,2,C]."""
    if isinstance(table, torch.Tensor):
        return table.unsqueeze(-2)
    return table[0].unsqueeze(-3), table[1].unsqueeze(-3)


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


    def forward_fast(
        self,
        a: torch.Tensor,
        b: torch.Tensor,
        rope_a: FastTable,
        rope_b: FastTable,
        mask_a: torch.Tensor | None = None,
        mask_b: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``forward`` for inference (``SlimFormerLayer.forward_fast``): same-size A and B live in one [2B,N,C]
        buffer that the cross layers update in place, so no per-unit concatenation."""
        nb = a.shape[0]
        batch = a.shape == b.shape and rope_a is rope_b and (mask_a is None) == (mask_b is None)
        if batch:
            ab = torch.cat([a, b], 0)
            mask_ab = None if mask_a is None else torch.cat([mask_a, mask_b], 0)
            a, b = ab[:nb], ab[nb:]
        else:
            a, b = a.contiguous().clone(), b.contiguous().clone()  # updated in place: never the caller's tensors
        for self_layer, cross_layer in zip(self.self_layers, self.cross_layers):
            if batch:
                ab = self_layer.forward_fast(ab, ab, rope_a, rope_a, mask_ab, mask_ab)
                a, b = ab[:nb], ab[nb:]
            else:
                a = self_layer.forward_fast(a, a, rope_a, rope_a, mask_a, mask_a)
                b = self_layer.forward_fast(b, b, rope_b, rope_b, mask_b, mask_b)
            cross_layer.forward_fast(a, b, rope_a, rope_b, mask_a, mask_b, out=a)
            cross_layer.forward_fast(b, a, rope_b, rope_a, mask_b, mask_a, out=b)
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
