"""DeepMatcher losses (spec §5): focal matching loss, L2 offset regression, BCE confidence. L = Lm + β·Lr + φ·Lc."""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from matcher.geometry import token_centers


@dataclass
class LossConfig:
    """Loss weights and focal parameters (paper values)."""

    alpha: float = 0.25
    gamma: float = 2.0
    beta: float = 0.2  # weight of Lr
    phi: float = 0.2  # weight of Lc
    clamp: float = 1e-6


def epipolar_unknowns(conf_gt: torch.Tensor, F01: torch.Tensor, band_px: torch.Tensor, hw0_c: tuple[int, int],
                      hw1_c: tuple[int, int]) -> torch.Tensor | None:
    """Bool ``[B,N0,N1]``: entries (i, j) whose label the pair does not know, or None when no pair has a band.

    Both tokens unlabelled (no GT match in ``conf_gt [B,N0,N1]``), and j's centre within ``band_px [B]`` of the
    epipolar line ``F01 [B,3,3]`` (network-input pixels) of i's centre: the pair's true geometry allows them to
    match, so a sparse-label pair must not teach them as a negative. A pair with ``band_px`` 0 marks nothing.
    """
    dev = conf_gt.device
    banded = torch.nonzero(band_px.to(dev) > 0, as_tuple=True)[0]
    if len(banded) == 0:
        return None
    c0 = token_centers(hw0_c, device=dev, dtype=torch.float64)
    c1 = token_centers(hw1_c, device=dev, dtype=torch.float64)
    h0 = torch.cat([c0, torch.ones_like(c0[:, :1])], 1)  # [N0,3]
    h1 = torch.cat([c1, torch.ones_like(c1[:, :1])], 1)
    lines = torch.einsum("bkl,nl->bnk", F01.to(dev).double()[banded], h0)  # [b,N0,3] epipolar lines in image 1
    norm = lines[..., :2].norm(dim=-1).clamp(min=1e-12)
    dist = (torch.einsum("bnk,mk->bnm", lines, h1)).abs() / norm[..., None]  # [b,N0,N1] px
    band = band_px.to(dev).double()[banded][:, None, None]
    gt = conf_gt[banded]
    free0 = ~gt.any(dim=2)  # [b,N0] no GT match
    free1 = ~gt.any(dim=1)  # [b,N1]
    out = torch.zeros_like(conf_gt)  # only the pairs with a band are computed (the others mark nothing)
    out[banded] = (dist <= band) & free0[:, :, None] & free1[:, None, :]
    return out


def focal_matching_loss(
    conf: torch.Tensor,
    conf_gt: torch.Tensor,
    mask: torch.Tensor | None = None,
    alpha: float = 0.25,
    gamma: float = 2.0,
    eps: float = 1e-6,
    unknown: torch.Tensor | None = None,
) -> torch.Tensor:
    """Dense focal loss over G ``[B,N0,N1]``.

    Lm = −(1/|E|)·Σ_E α(1−G)^η log G − (1/Nneg)·Σ_{∉E} (1−α) G^η log(1−G); entries where ``mask`` is False
    (padded tokens) or ``unknown`` is True (``epipolar_unknowns``) count in neither sum nor denominator. An empty E
    or empty negative set contributes 0.
    """
    g = conf.float().clamp(eps, 1.0 - eps)
    pos = conf_gt.bool()
    if mask is not None:
        mask = mask if unknown is None else mask & ~(unknown & ~pos)
        pos = pos & mask
        neg = ~pos & mask
        n_pos, n_neg = pos.sum(), neg.sum()
        term_pos = (-alpha) * (1.0 - g).pow(gamma) * torch.log(g) * pos.float()
        term_neg = (-(1.0 - alpha)) * g.pow(gamma) * torch.log1p(-g) * neg.float()
        return term_pos.sum() / n_pos.clamp(min=1) + term_neg.sum() / n_neg.clamp(min=1)
    # No mask (the training case): E is sparse, so sum the negative term densely over all entries with a fused
    # custom op and correct it at the |E| positive entries (dense masked autograd costs ~1 s per step on 2 cores).
    idx = torch.nonzero(pos.flatten(), as_tuple=True)[0]
    gp = g.flatten()[idx]
    n_pos = torch.tensor(float(len(idx)), device=g.device)
    n_neg = g.numel() - n_pos
    s_all = _NegFocalSum.apply(g, gamma)
    s_pos_as_neg = (gp.pow(gamma) * torch.log1p(-gp)).sum()
    if unknown is not None:  # their negative terms come out of the dense sum as the positives' do
        gu = g.flatten()[torch.nonzero((unknown & ~pos).flatten(), as_tuple=True)[0]]
        s_pos_as_neg = s_pos_as_neg + (gu.pow(gamma) * torch.log1p(-gu)).sum()
        n_neg = n_neg - len(gu)
    ln = -(1.0 - alpha) * (s_all - s_pos_as_neg) / n_neg.clamp(min=1)
    lp = (-alpha * (1.0 - gp).pow(gamma) * torch.log(gp)).sum() / n_pos.clamp(min=1)
    return lp + ln


class _NegFocalSum(torch.autograd.Function):
    """Σ g^γ·log(1−g) over a dense tensor, with an analytic backward that keeps no intermediates."""

    @staticmethod
    def forward(ctx, g: torch.Tensor, gamma: float) -> torch.Tensor:  # type: ignore[override]
        ctx.save_for_backward(g)
        ctx.gamma = gamma
        gg = g * g if gamma == 2.0 else g.pow(gamma)
        return (gg * torch.log1p(-g)).sum()

    @staticmethod
    def backward(ctx, go: torch.Tensor):  # type: ignore[override]
        (g,) = ctx.saved_tensors
        gm = ctx.gamma
        if gm == 2.0:
            grad = 2.0 * g * torch.log1p(-g) - g * g / (1.0 - g)
        else:
            grad = gm * g.pow(gm - 1.0) * torch.log1p(-g) - g.pow(gm) / (1.0 - g)
        return go * grad, None


def offset_loss(offset: torch.Tensor, delta_gt_px: torch.Tensor, label: torch.Tensor) -> torch.Tensor:
    """Lr = (1/K⁺) Σ_{y=1} ‖δ − Δgt/4‖² in normalised units (A15); 0 when there are no positives."""
    pos = label.bool()
    if pos.sum() == 0:
        return offset.sum() * 0.0
    diff = offset[pos].float() - delta_gt_px[pos].float() / 4.0
    return (diff**2).sum(-1).mean()


def confidence_loss(logits: torch.Tensor, label: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Lc = mean BCE(c, y) over labelled samples (invalid warps are unlabelled); 0 when none."""
    v = valid.bool()
    if v.sum() == 0:
        return logits.sum() * 0.0
    return F.binary_cross_entropy_with_logits(logits[v].float(), label[v].float())


def total_loss(
    conf: torch.Tensor,
    conf_gt: torch.Tensor,
    mask: torch.Tensor | None,
    offset: torch.Tensor,
    logits: torch.Tensor,
    delta_gt_px: torch.Tensor,
    valid: torch.Tensor,
    label: torch.Tensor,
    cfg: LossConfig = LossConfig(),
    unknown: torch.Tensor | None = None,
) -> dict[str, torch.Tensor]:
    """All three terms and their weighted sum as a dict (``loss``, ``loss_m``, ``loss_r``, ``loss_c``)."""
    lm = focal_matching_loss(conf, conf_gt, mask, cfg.alpha, cfg.gamma, cfg.clamp, unknown)
    lr = offset_loss(offset, delta_gt_px, label & valid)
    lc = confidence_loss(logits, label, valid)
    return {"loss": lm + cfg.beta * lr + cfg.phi * lc, "loss_m": lm, "loss_r": lr, "loss_c": lc}
