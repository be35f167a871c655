"""Coarse Matches Module: dual-softmax assignment G (always fp32) and threshold + mutual-nearest-neighbour selection."""

from __future__ import annotations

import contextlib

import torch

_NEG = -1e9


def dual_softmax(
    feat0: torch.Tensor,
    feat1: torch.Tensor,
    temperature: float,
    mask0: torch.Tensor | None = None,
    mask1: torch.Tensor | None = None,
    fused: bool = False,
) -> torch.Tensor:
    """G = softmax_dim1(S) * softmax_dim2(S), S = <f0, f1> / (C tau); [B,N0,C] x [B,N1,C] -> [B,N0,N1] fp32.

    Entries involving a masked-out (padded) token are exactly 0. ``fused`` (inference, no autograd): the scale is
    applied to f0 instead of S and the product is taken in place (equal up to float rounding, one pass less).
    """
    dev_type = feat0.device.type
    no_autocast = (
        torch.autocast(device_type=dev_type, enabled=False)
        if torch.amp.is_autocast_available(dev_type)
        else contextlib.nullcontext()  # e.g. the meta device used for MAC counting
    )
    with no_autocast:
        f0, f1 = feat0.float(), feat1.float()
        if fused:
            sim = torch.bmm(f0 * (1.0 / (f0.shape[-1] * temperature)), f1.transpose(1, 2))
        else:
            sim = torch.einsum("bnc,bmc->bnm", f0, f1) / (f0.shape[-1] * temperature)
        valid = None
        if mask0 is not None or mask1 is not None:
            m0 = mask0 if mask0 is not None else torch.ones(sim.shape[:2], dtype=torch.bool, device=sim.device)
            m1 = mask1 if mask1 is not None else torch.ones(sim.shape[0::2], dtype=torch.bool, device=sim.device)
            valid = m0[:, :, None] & m1[:, None, :]
            sim = sim.masked_fill(~valid, _NEG)
        if fused:
            conf = torch.softmax(sim, 2).mul_(torch.softmax(sim, 1))
        else:
            conf = torch.softmax(sim, 1) * torch.softmax(sim, 2)
        if valid is not None:
            conf = conf.masked_fill(~valid, 0.0)
    return conf


def mutual_nearest(conf: torch.Tensor, threshold: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Matches (b, i, j) with j = argmax_j G[b,i,:], i = argmax_i G[b,:,j] and G[b,i,j] > threshold.

    Ties go to the first index, so every row and column is used at most once. Returns LongTensors [K].
    """
    j_star = conf.argmax(dim=2)  # [B,N0]
    i_star = conf.argmax(dim=1)  # [B,N1]
    rows = torch.arange(conf.shape[1], device=conf.device).unsqueeze(0)
    mutual = torch.gather(i_star, 1, j_star) == rows
    g = torch.gather(conf, 2, j_star.unsqueeze(-1)).squeeze(-1)
    keep = mutual & (g > threshold)
    b_ids, i_ids = keep.nonzero(as_tuple=True)
    return b_ids, i_ids, j_star[b_ids, i_ids]
