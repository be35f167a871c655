"""The fine SlimFormer stack on FMM windows for inference, token-major: windows as [25, K, C] (token t of every window
together), with the RoPE rotation folded into per-token projection weights.

All K windows share the same 25 token positions, so q~_t = R_t (Wq u_t + bq) = (R_t Wq) u_t + R_t bq: one batched
matmul over the 25 tokens with pre-rotated weights gives Q~ | K~ | V (another the FFN's W1u U), and no rotation
runs per window. V is projected (3 x 25 C^2 per window) instead of forming Wv^T diag(g_k) Wm^T per window (C^3:
the fused coarse path's choice, good for thousands of tokens, not for 25). Everything runs in one dtype (the
autocast dtype, or the input's), weights cast once and cached; the two softmaxes run in fp32.

Same maths as ``SlimFormerLayer.forward`` (tests/test_matcher_refine.py compares them).
"""

from __future__ import annotations

from types import SimpleNamespace

import torch
import torch.nn.functional as F

from matcher.fusion import cached, module_key
from matcher.rope import RoPE2D
from matcher.slimformer import SlimFormerLayer, SlimFormerStack


def window_weights(layer: SlimFormerLayer, rope: RoPE2D, pos: torch.Tensor, dtype: torch.dtype) -> SimpleNamespace:
    """Per-token weights of ``layer`` for token positions ``pos`` [T,2], cached per (weights, dtype, positions)."""
    key = (module_key(layer), dtype, pos.device, tuple(pos.flatten().tolist()))
    return cached(layer, f"_window_cache_{dtype}", key, lambda: _build(layer, rope, pos, dtype))


def _build(layer: SlimFormerLayer, rope: RoPE2D, pos: torch.Tensor, dtype: torch.dtype) -> SimpleNamespace:
    c, s = layer.dim, layer._scale
    cos, sin = rope.tables(pos.to(layer.q_proj.weight.device))  # [T,C/2]

    def rotated(w: torch.Tensor, b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(R_t W)^T [T,Cin,C] and R_t b [T,1,C] for a Linear's weight W [C,Cin] and bias b [C]."""
        wt = RoPE2D.apply(w.t().unsqueeze(0).expand(len(pos), -1, -1), cos[:, None], sin[:, None])
        return wt, RoPE2D.apply(b.reshape(1, 1, c).expand(len(pos), 1, c), cos[:, None], sin[:, None])

    t = len(pos)
    wq, bq = rotated(layer.q_proj.weight, layer.q_proj.bias)
    wk, bk = rotated(layer.k_proj.weight, layer.k_proj.bias)
    w1, b1 = layer.ffn[0].weight, layer.ffn[0].bias

    def shared(w: torch.Tensor, b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return w.t().unsqueeze(0).expand(t, -1, -1), b.reshape(1, 1, -1).expand(t, 1, -1)

    wv, bv = shared(layer.v_proj.weight, layer.v_proj.bias)
    wh, bh = shared(w1[:, :c], b1)
    v_from_r = layer.v_source != "query"
    u_parts = [(wq, bq), (wk, bk), (wv, bv)]  # self layer: q | k | v
    x_parts = [(wq, bq)] + ([] if v_from_r else [(wv, bv)])  # cross, U side
    r_parts = [(wk, bk)] + ([(wv, bv)] if v_from_r else [])  # cross, R side

    def cat(parts):
        return (torch.cat([p[0] for p in parts], -1).to(dtype).contiguous(),
                torch.cat([p[1] for p in parts], -1).to(dtype).contiguous())

    return SimpleNamespace(
        self_w=cat(u_parts), cross_u=cat(x_parts), cross_r=cat(r_parts), h=cat([(wh, bh)]), v_from_r=v_from_r,
        wa=(layer.q_imp.weight[0] * s).to(dtype), ba=float(layer.q_imp.bias[0] * s),
        wk=(layer.k_imp.weight[0] * s).to(dtype), bk=float(layer.k_imp.bias[0] * s),
        wm_t=layer.mlp.weight.t().to(dtype).contiguous(), bm=layer.mlp.bias.to(dtype),
        w1m_t=w1[:, c:].t().to(dtype).contiguous(), w2=layer.ffn[2].weight.to(dtype), b2=layer.ffn[2].bias.to(dtype),
        ln1=(layer.norm1.weight.to(dtype), layer.norm1.bias.to(dtype), layer.norm1.eps),
        ln2=((layer.xi * layer.norm2.weight).to(dtype), (layer.xi * layer.norm2.bias).to(dtype), layer.norm2.eps),
    )


def window_layer(w: SimpleNamespace, u: torch.Tensor, r: torch.Tensor | None,
                 u_cache: dict | None = None) -> torch.Tensor:
    """Slim(U, R) with ``window_weights`` w on token-major windows u, r [T,K,C] (``r is None``: the self layer
    Slim(U, U)). ``u_cache`` (cross layers): a dict that keeps what depends on U alone (Q~, V, W1u U,
    the global query), filled on the first call and reused by later calls with the same U and another R."""
    t, k, c = u.shape
    if r is None:
        h = torch.baddbmm(w.h[1], u, w.h[0])  # [T,K,4C] W1u U + b1, contiguous: W1m M is added in place
        qkv = torch.baddbmm(w.self_w[1], u, w.self_w[0])  # [T,K,3C] Q~ | K~ | V
        q, kk, v = qkv[..., :c], qkv[..., c : 2 * c], qkv[..., 2 * c :]
        g_q = _pool(q, w.wa, w.ba)
    else:
        if u_cache:
            q, v, h, g_q = u_cache["q"], u_cache["v"], u_cache["h"], u_cache["g_q"]
        else:
            pu = torch.baddbmm(w.cross_u[1], u, w.cross_u[0])
            q, v, h = pu[..., :c], (None if w.v_from_r else pu[..., c:]), torch.baddbmm(w.h[1], u, w.h[0])
            g_q = _pool(q, w.wa, w.ba)
            if u_cache is not None:
                u_cache.update(q=q, v=v, h=h, g_q=g_q)
        pr = torch.baddbmm(w.cross_r[1], r, w.cross_r[0])
        kk = pr[..., :c]
        if w.v_from_r:
            v = pr[..., c:]
    lb = _wide((kk * (g_q * w.wk)).sum(-1)).add_(w.bk)
    b = torch.softmax(lb, 0).to(u.dtype)
    g_k = (kk * b.unsqueeze(-1)).sum(0).mul_(g_q)  # [K,C] = sum_t b_t P_t
    x = torch.addmm(w.bm, (v * g_k).reshape(t * k, c), w.wm_t)
    m = F.layer_norm(x.view(t, k, c).add_(q), (c,), *w.ln1[:2], w.ln1[2])  # M = LN(Q~ + Lin(Lambda))
    hf, mf = h.view(t * k, -1), m.view(t * k, c)
    hid = torch.addmm(hf, mf, w.w1m_t) if u_cache is not None else hf.addmm_(mf, w.w1m_t)  # W1u U + b1 + W1m M
    y = F.layer_norm(F.linear(F.gelu(hid), w.w2, w.b2), (c,), *w.ln2[:2], w.ln2[2]).view(t, k, c)
    return u + y


def _pool(q: torch.Tensor, wa: torch.Tensor, ba: float) -> torch.Tensor:
    """Global query sum_t a_t Q~_t [K,C], a = softmax_t(Lin(Q~) / sqrt C)."""
    a = torch.softmax(_wide((q * wa).sum(-1)).add_(ba), 0).to(q.dtype)  # [T,K] importance of each token
    return (q * a.unsqueeze(-1)).sum(0)


def _wide(x: torch.Tensor) -> torch.Tensor:
    """Softmax logits in at least fp32."""
    return x.float() if x.dtype in (torch.float16, torch.bfloat16) else x


def stack_windows(weights: list[tuple[SimpleNamespace, SimpleNamespace]], a: torch.Tensor, b: torch.Tensor,
                  first_self_done: bool = False,
                  a_cache: dict | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """``SlimFormerStack.forward`` on token-major windows a, b [T,K,C]; ``weights``: ``stack_weights``.
    ``first_self_done``: a and b are already the first self layer's outputs (shared across FMM passes);
    ``a_cache``: the first cross layer's U-side cache for this ``a`` (``window_layer``). Inputs are not modified."""
    for unit, (ws, wx) in enumerate(weights):
        if not (unit == 0 and first_self_done):
            a, b = window_layer(ws, a, None), window_layer(ws, b, None)
        a = window_layer(wx, a, b, u_cache=a_cache if unit == 0 and first_self_done else None)
        b = window_layer(wx, b, a)
    return a, b


def stack_weights(stack: SlimFormerStack, rope: RoPE2D, pos: torch.Tensor, dtype: torch.dtype):
    """Per-unit (self, cross) window weights of ``stack``."""
    return [(window_weights(sl, rope, pos, dtype), window_weights(xl, rope, pos, dtype))
            for sl, xl in zip(stack.self_layers, stack.cross_layers)]
