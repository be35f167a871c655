"""Exponential moving average of the model weights (Polyak averaging).

On this project's small CPU runs the pose AUC of consecutive checkpoints moved by ±4 points on the real evaluation
sets (session-3 measurements in docs/model_card.md), as much as the gaps we try to measure. Averaging the weights
over the last few hundred steps removes most of that step-to-step noise, so the EMA weights are what validation
scores, what ``best.pt`` keeps and what ``matcher.train.export`` ships when a run has them.
"""

from __future__ import annotations

import copy

import torch
from torch import nn


class ModelEMA:
    """``ema = d * ema + (1 - d) * w`` after every optimiser step, with ``d = min(decay, (1 + n) / (10 + n))``.

    The warm-up term keeps the first updates from being dominated by the initial weights (n = updates so far).
    Integer buffers are copied, not averaged.
    """

    def __init__(self, model: nn.Module, decay: float) -> None:
        if not 0.0 < decay < 1.0:
            raise ValueError(f"EMA decay must be in (0, 1), got {decay}")
        self.decay = float(decay)
        self.updates = 0
        self.module = copy.deepcopy(model).eval()
        for p in self.module.parameters():
            p.requires_grad_(False)

    def current_decay(self) -> float:
        return min(self.decay, (1.0 + self.updates) / (10.0 + self.updates))

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        d = self.current_decay()
        src = model.state_dict()
        for name, e in self.module.state_dict().items():
            w = src[name].detach()
            if e.dtype.is_floating_point:
                e.mul_(d).add_(w.to(e.dtype), alpha=1.0 - d)
            else:
                e.copy_(w)
        self.updates += 1

    def state_dict(self) -> dict:
        return {"decay": self.decay, "updates": self.updates, "weights": self.module.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.module.load_state_dict(state["weights"])
        self.updates = int(state["updates"])


def training_weights(ck: dict) -> dict:
    """The weights a training checkpoint stands for: its EMA when the run kept one, else the raw model."""
    ema = ck.get("ema")
    return ema["weights"] if isinstance(ema, dict) else ck["model"]
