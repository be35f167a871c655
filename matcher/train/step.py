"""One training forward pass (coarse → GT → FMM samples → fine → losses) as a module, so DDP can wrap it."""

from __future__ import annotations

import torch
from torch import nn

from matcher.train.losses import LossConfig, total_loss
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
                 fine_pad_min: int = 200, psi: float = 8.0) -> None:
        super().__init__()
        self.model = model
        self.loss_cfg = loss_cfg or LossConfig()
        self.fine_percent = fine_percent
        self.fine_pad_min = fine_pad_min
        self.psi = psi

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
        losses = total_loss(conf, gt, None, fine["offset"], fine["confidence_logits"], delta, valid, label, self.loss_cfg)
        losses["n_gt"] = gt.sum().detach().float() / gt.shape[0]
        losses["n_pred"] = torch.tensor(float(len(pred[0])) / gt.shape[0])
        losses["n_fine"] = torch.tensor(float(len(b_ids)))
        losses["frac_pos"] = label.float().mean().detach() if len(label) else torch.tensor(0.0)
        return losses
