"""Inference-time weight fusion: cached derived weights that never change a module's parameters or state dict.

Used only in eval mode with autograd off (``use_fast_path``). A cache entry is rebuilt whenever any source
tensor is replaced (storage pointer) or modified in place (version counter: optimizer steps, ``load_state_dict``),
so a network that is trained further or reloaded never runs on stale fused weights.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Iterable

import torch
import torch.nn.functional as F
from torch import nn


def use_fast_path(module: nn.Module) -> bool:
    """True when ``module`` may run its fused inference path: eval mode, no autograd, fast path enabled, and not
    being traced by ``torch.compile`` (which does its own fusion on the reference graph)."""
    return (
        getattr(module, "fast_inference", True)
        and not module.training
        and not torch.is_grad_enabled()
        and not torch.compiler.is_compiling()
    )


def tensors_key(tensors: Iterable[torch.Tensor]) -> tuple:
    """Identity of the current values of ``tensors`` (pointer, in-place version, dtype, device, shape)."""
    return tuple((t.data_ptr(), t._version, t.dtype, t.device, tuple(t.shape)) for t in tensors)


def module_key(module: nn.Module) -> tuple:
    return tensors_key(list(module.parameters()) + list(module.buffers()))


def cached(owner: nn.Module, name: str, key: tuple, build: Callable[[], object]) -> object:
    """``build()`` once per ``key``, stored on ``owner`` outside its parameters/buffers/submodules."""
    entry = owner.__dict__.get(name)
    if entry is None or entry[0] != key:
        with torch.inference_mode(False), torch.no_grad():  # ordinary tensors, usable outside inference mode too
            entry = (key, build())
        owner.__dict__[name] = entry
    return entry[1]


def fold_conv_bn(conv: nn.Conv2d, bn: nn.BatchNorm2d) -> nn.Conv2d:
    """A copy of ``conv`` with the eval-mode ``bn`` folded in: bn(conv(x)) == fused(x) up to float rounding."""
    fused = copy.deepcopy(conv)
    scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
    bias = conv.bias if conv.bias is not None else torch.zeros_like(bn.running_mean)
    fused.weight = nn.Parameter(conv.weight * scale.reshape(-1, 1, 1, 1), requires_grad=False)
    fused.bias = nn.Parameter(bn.bias + (bias - bn.running_mean) * scale, requires_grad=False)
    return fused


def _mkldnn_pointwise_ok() -> bool:
    """Whether oneDNN's fused conv+activation op (used by torch.compile on CPU) exists in this torch build."""
    try:
        torch.ops.mkldnn._convolution_pointwise.default  # noqa: B018
        torch.ops.mkldnn._convolution_pointwise.binary  # noqa: B018
        return torch.backends.mkldnn.is_available()
    except (AttributeError, RuntimeError):
        return False


_POINTWISE = _mkldnn_pointwise_ok()


class ConvAct(nn.Module):
    """conv (BatchNorm already folded) + optional residual add + activation ("relu", "leaky_relu" or "none").

    On the CPU in fp32 the activation (and the add) run inside oneDNN's convolution; elsewhere (CUDA, autocast,
    other dtypes) as separate ops. Both give the same values.
    """

    def __init__(self, conv: nn.Conv2d, act: str = "none", slope: float = 0.01) -> None:
        super().__init__()
        self.weight = nn.Parameter(conv.weight.detach().clone(), requires_grad=False)
        self.bias = None if conv.bias is None else nn.Parameter(conv.bias.detach().clone(), requires_grad=False)
        self.stride, self.padding, self.dilation, self.groups = conv.stride, conv.padding, conv.dilation, conv.groups
        self.act, self.slope = act, slope

    def _activate(self, y: torch.Tensor) -> torch.Tensor:
        if self.act == "relu":
            return F.relu(y)
        if self.act == "leaky_relu":
            return F.leaky_relu(y, self.slope)
        return y

    def forward(self, x: torch.Tensor, residual: torch.Tensor | None = None) -> torch.Tensor:
        """act(conv(x) [+ residual]); ``residual`` has the output's shape."""
        onednn = (
            _POINTWISE
            and x.device.type == "cpu"
            and x.dtype == self.weight.dtype == torch.float32
            and not torch.is_autocast_enabled("cpu")
            and (residual is None or self.act in ("relu", "none"))  # oneDNN fuses add + relu, not add + leaky
        )
        if onednn:
            args = (list(self.padding), list(self.stride), list(self.dilation), self.groups)
            scalars = [self.slope] if self.act == "leaky_relu" else []
            if residual is None:
                return torch.ops.mkldnn._convolution_pointwise(x, self.weight, self.bias, *args, self.act, scalars, "")
            fmt = torch.channels_last if x.is_contiguous(memory_format=torch.channels_last) else torch.contiguous_format
            return torch.ops.mkldnn._convolution_pointwise.binary(
                x, residual.contiguous(memory_format=fmt), self.weight, self.bias, *args, "add", None,
                None if self.act == "none" else self.act, scalars, "",
            )
        y = F.conv2d(x, self.weight, self.bias, self.stride, self.padding, self.dilation, self.groups)
        return self._activate(y if residual is None else y + residual)
