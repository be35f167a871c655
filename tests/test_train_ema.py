"""EMA of the weights: the update rule, integer buffers, and which weights a training checkpoint stands for."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from matcher.train.ema import ModelEMA, training_weights


def _net() -> nn.Module:
    torch.manual_seed(0)
    return nn.Sequential(nn.Linear(3, 2), nn.BatchNorm1d(2))


def test_update_follows_warmed_up_decay():
    net = _net()
    ema = ModelEMA(net, 0.9)
    w0 = net[0].weight.detach().clone()
    with torch.no_grad():
        net[0].weight.add_(1.0)
    net[1].num_batches_tracked.fill_(7)
    ema.update(net)  # n = 0: d = min(0.9, 1/10) = 0.1
    assert torch.allclose(ema.module[0].weight, 0.1 * w0 + 0.9 * (w0 + 1.0))
    assert int(ema.module[1].num_batches_tracked) == 7
    assert ema.current_decay() == pytest.approx(2 / 11)
    ema.updates = 10_000
    assert ema.current_decay() == 0.9


def test_ema_weights_are_frozen_and_independent_of_the_model():
    net = _net()
    ema = ModelEMA(net, 0.99)
    assert not any(p.requires_grad for p in ema.module.parameters())
    with torch.no_grad():
        net[0].bias.add_(5.0)
    assert not torch.equal(ema.module[0].bias, net[0].bias)


def test_state_round_trip_and_training_weights():
    net = _net()
    ema = ModelEMA(net, 0.5)
    with torch.no_grad():
        net[0].weight.mul_(3.0)
    ema.update(net)
    other = ModelEMA(_net(), 0.5)
    other.load_state_dict(ema.state_dict())
    assert other.updates == 1 and torch.equal(other.module[0].weight, ema.module[0].weight)
    ck = {"model": net.state_dict(), "ema": ema.state_dict()}
    assert training_weights(ck) is ck["ema"]["weights"]
    raw = {"model": net.state_dict(), "ema": None}
    assert training_weights(raw) is raw["model"]
    with pytest.raises(ValueError):
        ModelEMA(net, 1.0)
