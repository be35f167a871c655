"""Inference path of ``DeepMatcher.refine``: the FMM passes and both directions in chunks of matches, sharing work.

Same maths as the reference ``refine`` (forward passes, then the reverse direction, then the midpoint), organised
so that less is computed and the activations stay in the CPU cache:

- chunks of ``chunk`` matches run all passes before the next chunk starts (a 5x5 window's activations are small;
  all K of them are not);
- the first self layer sees each distinct window once: the two token-centred crops serve pass 1 of both
  directions and, as the fixed side, every further pass (only the re-centred windows are new); the first cross
  layer's fixed-side work is done in pass 1 and reused (``window_former.window_layer``'s ``u_cache``);
- with ``symmetric_fine`` the two directions run as one batch: A = [crop0; crop1], B = [crop1; crop0] gives the
  forward stack on the first half and the reverse stack on the second;
- the windows are token-major [25, K, C] with RoPE folded into the weights (``matcher/window_former.py``), and the
  FMM head runs on the tokens directly (``FineHead.forward_fast``).

The paper setting (one pass, one direction) does not come here: ``refine`` keeps its ``forward_fine`` call.
"""

from __future__ import annotations

import contextlib
from types import SimpleNamespace

import torch

from matcher.fine import crop_windows, pad_for_crops, sample_windows
from matcher.geometry import token_centers, window_offsets
from matcher.window_former import stack_weights, stack_windows, window_layer

FINE_CHUNK = 256  # matches per chunk (2-core Xeon, 1 thread: 256-512 within noise, 1024 5 % slower, all K 1.6x slower)


def refine_fast(net, coarse: dict, b_ids: torch.Tensor, i_ids: torch.Tensor, j_ids: torch.Tensor,
                chunk: int = FINE_CHUNK) -> dict:
    """``DeepMatcher.refine`` for inference (eval, no autograd): kpts0 [K,2], kpts1 [K,2], confidence [K].

    Runs in the autocast dtype when autocast is on (else the fine map's dtype), with autocast itself off."""
    f0, f1 = coarse["feat_f0"], coarse["feat_f1"]
    dev = f0.device
    dtype = net._table_dtype(f0)
    c0 = token_centers(coarse["hw0_c"], device=dev)[i_ids]
    c1 = token_centers(coarse["hw1_c"], device=dev)[j_ids]
    if len(b_ids) == 0:
        return {"kpts0": c0, "kpts1": c1.clone(), "confidence": c0.new_zeros(0)}
    pos = window_offsets(device=dev)
    ctx = SimpleNamespace(
        net=net, cfg=net.config, dtype=dtype, wc0=coarse["hw0_c"][1], wc1=coarse["hw1_c"][1],
        padded=(pad_for_crops(f0.to(dtype)), pad_for_crops(f1.to(dtype))),
        maps32=(f0.float(), f1.float()) if net.config.fine_passes > 1 else None,  # sampled in fp32 (fine.py)
        weights=stack_weights(net.fine_stack, net.fine_rope, pos, dtype),
    )
    with _no_autocast(dev.type):
        parts = [
            _refine_chunk(ctx, b_ids[s : s + chunk], i_ids[s : s + chunk], j_ids[s : s + chunk],
                          c0[s : s + chunk], c1[s : s + chunk])
            for s in range(0, len(b_ids), chunk)
        ]
    kpts0, kpts1, conf = (torch.cat(x) for x in zip(*parts))
    return {"kpts0": kpts0, "kpts1": kpts1, "confidence": conf}


def _refine_chunk(ctx: SimpleNamespace, b, i, j, c0: torch.Tensor, c1: torch.Tensor):
    """All passes and directions for one chunk of matches (token centres c0, c1): (kpts0, kpts1, confidence)."""
    cfg, n, sym = ctx.cfg, len(b), ctx.cfg.symmetric_fine
    crops = torch.cat([crop_windows(None, b, i, ctx.wc0, token_major=True, padded=ctx.padded[0]),
                       crop_windows(None, b, j, ctx.wc1, token_major=True, padded=ctx.padded[1])], 1)  # [25,2n,C]
    first = window_layer(ctx.weights[0][0], crops, None)  # [S(crop0) | S(crop1)]
    # the image-0 side of every pass (per direction), and the image-1 side of pass 1; contiguous for the matmuls
    fixed = first if sym else first[:, :n].contiguous()
    moving = torch.cat([first[:, n:], first[:, :n]], 1) if sym else first[:, n:].contiguous()
    fixed_cache: dict = {}  # what the first cross layer computes from the fixed side alone, for every pass
    logits, offset = _stack_head(ctx, fixed, moving, fixed_cache)
    s = cfg.offset_scale
    kpt1 = c1 + s * offset[:n]
    kpt0_b = c0 + s * offset[n:] if sym else None  # reverse direction: its image-0 estimate
    for _ in range(cfg.fine_passes - 1):
        windows = sample_windows(ctx.maps32[1], b, kpt1, token_major=True)
        if sym:
            windows = torch.cat([windows, sample_windows(ctx.maps32[0], b, kpt0_b, token_major=True)], 1)
        windows = window_layer(ctx.weights[0][0], windows.to(ctx.dtype), None)
        _, offset = _stack_head(ctx, fixed, windows, fixed_cache)
        kpt1 = kpt1 + s * offset[:n]
        if sym:
            kpt0_b = kpt0_b + s * offset[n:]
    conf = torch.sigmoid(logits[:n])
    if sym:
        return (*average_directions(c0, kpt1, kpt0_b, c1, cfg.symmetric_anchor), conf)
    return c0, kpt1, conf


def average_directions(c0: torch.Tensor, kpt1: torch.Tensor, kpt0_b: torch.Tensor, c1: torch.Tensor,
                       anchor: bool) -> tuple[torch.Tensor, torch.Tensor]:
    """The symmetric correspondence from the forward (c0 -> kpt1) and the reverse (kpt0_b <- c1) ones, [K,2] each.

    The midpoint ((c0 + kpt0_b) / 2, (kpt1 + c1) / 2); with ``anchor`` the same correspondence moved by
    (c0 - kpt0_b) / 2 so that kpt0 is the token centre c0 again: under a locally translational warp that is the mean
    of the two estimates of c0's match, kpt1 and c1 + (c0 - kpt0_b)."""
    if anchor:
        return c0, (kpt1 + c1 + c0 - kpt0_b) / 2
    return (c0 + kpt0_b) / 2, (kpt1 + c1) / 2


def _stack_head(ctx: SimpleNamespace, a: torch.Tensor, b: torch.Tensor, a_cache: dict):
    """The fine stack after its first self layer, then the head: (logits [M], offset [M,2]) in fp32."""
    a, b = stack_windows(ctx.weights, a, b, first_self_done=True, a_cache=a_cache)
    logits, offset = ctx.net.fine_head.forward_fast(a, b, token_dim=0)
    return logits.float(), offset.float()


def _no_autocast(device_type: str):
    if torch.amp.is_autocast_available(device_type):
        return torch.autocast(device_type=device_type, enabled=False)
    return contextlib.nullcontext()
