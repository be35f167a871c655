"""Shared helpers of the matcher tests: non-trivial weights so that every folded or fused term is exercised."""

from __future__ import annotations

import torch

from matcher.slimformer import SlimFormerLayer


def randomise_norms(module: torch.nn.Module, gen: torch.Generator, var_spread: float = 1.5,
                    layer_scale: bool = False) -> None:
    """Non-zero biases, non-trivial BatchNorm statistics / affines and LayerNorm affines (all trivial at init);
    ``layer_scale`` also makes every SlimFormer layer scale large, so the whole stack matters."""
    with torch.no_grad():
        for m in module.modules():
            if isinstance(m, (torch.nn.Linear, torch.nn.Conv2d)) and m.bias is not None:
                m.bias.copy_((torch.rand(m.bias.shape, generator=gen) - 0.5) * 0.4)
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.copy_(torch.rand(m.running_mean.shape, generator=gen) - 0.5)
                m.running_var.copy_(torch.rand(m.running_var.shape, generator=gen) * var_spread + 0.5)
            if isinstance(m, (torch.nn.BatchNorm2d, torch.nn.LayerNorm)):
                m.weight.copy_(torch.rand(m.weight.shape, generator=gen) + 0.5)
                m.bias.copy_(torch.rand(m.bias.shape, generator=gen) - 0.5)
            if layer_scale and isinstance(m, SlimFormerLayer):
                m.xi.copy_(torch.rand(m.xi.shape, generator=gen) + 0.5)
