"""One training forward pass (coarse → GT → FMM samples → fine → losses) as a module, so DDP can wrap it."""

from __future__ import annotations

import torch
from torch import nn

from matcher.geometry import token_centers
from matcher.model import swap_fine_inputs
from matcher.train.losses import LossConfig, epipolar_unknowns, offset_loss, total_loss
from matcher.train.supervision import coarse_gt, fine_gt, fine_samples


def collate(samples: list[dict]) -> dict:
    """Stack sample dicts (all pairs of a batch share image sizes); keys not in every sample (e.g. K of RGB-D
    pairs in a batch mixed with homography pairs) are dropped."""
    out: dict = {}
    common = set(samples[0]).intersection(*samples[1:])
    for k in [k for k in samples[0] if k in common]:
        v = [s[k] for s in samples]
        out[k] = torch.stack(v) if isinstance(v[0], torch.Tensor) else v
    return out


class TrainStep(nn.Module):
    """Wraps a DeepMatcher; ``forward(batch, generator)`` returns the loss dict plus counters."""

    def __init__(self, model: nn.Module, loss_cfg: LossConfig | None = None, fine_percent: float = 0.2,
                 fine_pad_min: int = 200, psi: float = 8.0, refine_passes: int = 0,
                 symmetric_fine: bool = False, coarse_only_sources: frozenset[str] | set[str] = frozenset()) -> None:
        super().__init__()
        self.model = model
        self.loss_cfg = loss_cfg or LossConfig()
        self.fine_percent = fine_percent
        self.fine_pad_min = fine_pad_min
        self.psi = psi
        self.refine_passes = refine_passes  # extra FMM passes trained on re-centred windows (DeepMatcher.refine)
        self.symmetric_fine = symmetric_fine  # also train the image-1 -> image-0 direction (w10)
        self.coarse_only_sources = frozenset(coarse_only_sources)

    def forward(self, batch: dict, generator: torch.Generator | None = None) -> dict:
        m = self.model
        coarse = m.forward_coarse(batch["image0"], batch["image1"])
        conf = coarse["conf_matrix"]
        hw0_c, hw1_c = tuple(coarse["hw0_c"]), tuple(coarse["hw1_c"])
        gt, match01 = coarse_gt(batch["w01"], batch["valid01"], batch["w10"], batch["valid10"], hw0_c, hw1_c)
        with torch.no_grad():
            pred = m.select_matches(conf.detach())
        b_ids, i_ids, j_ids = fine_samples(pred, match01, conf.shape[2], self.fine_percent, self.fine_pad_min, generator)
        dev = conf.device
        b_ids, i_ids, j_ids = b_ids.to(dev), i_ids.to(dev), j_ids.to(dev)
        fine = m.forward_fine(coarse, b_ids, i_ids, j_ids)
        delta, valid, label = fine_gt(batch["w01"], batch["valid01"], b_ids, i_ids, j_ids, hw1_c, self.psi)
        fine_ok = self._fine_supervised(batch, b_ids)
        valid, label = valid & fine_ok, label & fine_ok
        unknown = None
        if "F01" in batch and "epipolar_band" in batch:
            unknown = epipolar_unknowns(gt, batch["F01"], batch["epipolar_band"], hw0_c, hw1_c)
        losses = total_loss(conf, gt, None, fine["offset"], fine["confidence_logits"], delta, valid, label,
                            self.loss_cfg, unknown)
        if self.refine_passes or self.symmetric_fine:
            self._refinement_losses(losses, coarse, batch, b_ids, i_ids, j_ids, fine["offset"], delta, label, fine_ok)
        losses["n_gt"] = gt.sum().detach().float() / gt.shape[0]
        losses["n_pred"] = torch.tensor(float(len(pred[0])) / gt.shape[0])
        losses["n_fine"] = torch.tensor(float(len(b_ids)))
        losses["n_unknown"] = torch.tensor(0.0 if unknown is None else float(unknown.sum()) / gt.shape[0])
        losses["frac_pos"] = label.float().mean().detach() if len(label) else torch.tensor(0.0)
        return losses

    def _fine_supervised(self, batch: dict, b_ids: torch.Tensor) -> torch.Tensor:
        """Bool ``[S]``: fine sample s comes from a pair whose source supervises the fine stage."""
        sources = batch.get("source")
        if not self.coarse_only_sources or sources is None:
            return torch.ones(len(b_ids), dtype=torch.bool, device=b_ids.device)
        keep = torch.tensor([s not in self.coarse_only_sources for s in sources], dtype=torch.bool, device=b_ids.device)
        return keep[b_ids]

    def _refinement_losses(self, losses: dict, coarse: dict, batch: dict, b_ids, i_ids, j_ids, offset0, delta0,
                           label0, fine_ok: torch.Tensor) -> None:
        """Add the offset losses of the refinement passes and of the reverse direction (``loss_r2``) in place.

        Pass k > 1 sees the image-1 window re-centred on the detached estimate of pass k - 1 and regresses the
        remaining offset to the ground truth, which is what ``DeepMatcher.refine`` runs at inference. Samples whose
        remaining offset exceeds psi are left out, like the first pass's negatives.
        """
        m = self.model
        s = float(m.config.offset_scale)
        terms = []
        runs = [(coarse, i_ids, j_ids, offset0, delta0, label0)]
        if self.symmetric_fine:
            swapped = swap_fine_inputs(coarse)
            back = m.forward_fine(swapped, b_ids, j_ids, i_ids)
            d_b, v_b, l_b = fine_gt(batch["w10"], batch["valid10"], b_ids, j_ids, i_ids, tuple(coarse["hw0_c"]), self.psi)
            v_b, l_b = v_b & fine_ok, l_b & fine_ok
            terms.append(offset_loss(back["offset"], d_b, l_b & v_b))
            runs.append((swapped, j_ids, i_ids, back["offset"], d_b, l_b & v_b))
        for co, ii, jj, off, delta, lab in runs:
            centres = token_centers(co["hw1_c"], device=jj.device)[jj]  # of the windows in the moving image
            target = (centres + delta).detach()  # ground-truth kpt there
            kpt = centres + s * off.detach()
            for _ in range(self.refine_passes):
                nxt = m.forward_fine(co, b_ids, ii, jj, centers1=kpt)
                rest = target - kpt
                terms.append(offset_loss(nxt["offset"], rest, lab & (rest.norm(dim=-1) <= self.psi)))
                kpt = kpt + s * nxt["offset"].detach()
        lr2 = torch.stack(terms).mean()
        losses["loss_r2"] = lr2
        losses["loss"] = losses["loss"] + self.loss_cfg.beta * lr2

