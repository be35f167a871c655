"""Fine Matches Module: 5x5 windows of the 1/2 fine map around each coarse match, L2 SlimFormer units on the window
tokens, and a 1x1-conv head that predicts the match confidence c and the normalised offset delta of kpt1.

``sample_windows`` takes the same window at any sub-pixel position (bilinear), for refinement passes that re-centre
the image-1 window on the previous estimate (see ``DeepMatcher.refine``).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from matcher.fusion import cached, module_key
from matcher.geometry import FINE_STRIDE, WINDOW, window_offsets, window_pixels


def crop_windows(feat_f: torch.Tensor | None, b_ids: torch.Tensor, ids: torch.Tensor, wc: int,
                 token_major: bool = False, padded: torch.Tensor | None = None) -> torch.Tensor:
    """5x5 windows (fine pixels [4x-1, 4x+3]) of tokens ``ids`` in images ``b_ids``: [B,Cf,Hf,Wf] -> [K,25,Cf]
    (``token_major``: [25,K,Cf]). ``padded``: ``pad_for_crops(feat_f)`` when the caller crops many times.

    Equals unfold(k=5, stride=4, padding=1); the zero padding only ever touches the top/left border.
    """
    padded = pad_for_crops(feat_f) if padded is None else padded
    cols, rows = window_pixels(ids, wc)
    if token_major:
        return padded[b_ids.unsqueeze(0), rows.t() + 1, cols.t() + 1]
    return padded[b_ids.unsqueeze(1), rows + 1, cols + 1]


def pad_for_crops(feat_f: torch.Tensor) -> torch.Tensor:
    """[B,Cf,Hf,Wf] -> [B,Hf+1,Wf+1,Cf] view, shifted by one so that the window index -1 becomes 0."""
    return F.pad(feat_f, (1, 0, 1, 0)).permute(0, 2, 3, 1)


def sample_windows(feat_f: torch.Tensor, b_ids: torch.Tensor, centers: torch.Tensor,
                   token_major: bool = False) -> torch.Tensor:
    """5x5 windows of the fine map centred on image points ``centers`` [K,2] (x, y, input px), bilinear:
    [B,Cf,Hf,Wf] -> [K,25,Cf] (``token_major``: [25,K,Cf]). At a token centre this equals ``crop_windows``; off
    the map the features are 0. Sampled in fp32 whatever the map's dtype: a bf16 sampling grid would put a window
    up to ~1 px away from its centre near the image border (8-bit mantissa over [-1, 1])."""
    _, c, hf, wf = feat_f.shape
    u = (centers.float()[:, None, :] - 0.5) / FINE_STRIDE + window_offsets(device=centers.device)[None]  # [K,25,2]
    grid = torch.stack([u[..., 0] * (2.0 / (wf - 1)) - 1.0, u[..., 1] * (2.0 / (hf - 1)) - 1.0], -1)
    shape = (WINDOW * WINDOW, len(centers), c) if token_major else (len(centers), WINDOW * WINDOW, c)
    out = feat_f.new_zeros(shape)
    for b in torch.unique(b_ids).tolist():
        s = b_ids == b
        o = F.grid_sample(feat_f[b : b + 1].float(), grid[s][None], mode="bilinear", padding_mode="zeros",
                          align_corners=True)[0]  # [Cf,Ks,25]
        if token_major:
            out[:, s] = o.permute(2, 1, 0).to(out.dtype)
        else:
            out[s] = o.permute(1, 2, 0).to(out.dtype)
    return out


class FineHead(nn.Module):
    """[K,25,2Cf] window tokens -> conv1x1 x2 -> global max-pool -> conv1x1 x2 -> (confidence logit [K], delta [K,2])."""

    def __init__(self, in_dim: int, dim: int) -> None:
        super().__init__()
        self.pre = nn.Sequential(nn.Conv2d(in_dim, dim, 1), nn.ReLU(inplace=True), nn.Conv2d(dim, dim, 1), nn.ReLU(inplace=True))
        self.post = nn.Sequential(nn.Conv2d(dim, dim, 1), nn.ReLU(inplace=True), nn.Conv2d(dim, dim, 1), nn.ReLU(inplace=True))
        self.conf = nn.Conv2d(dim, 1, 1)
        self.offset = nn.Conv2d(dim, 2, 1)

    def forward(self, tokens: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        k = tokens.shape[0]
        x = tokens.transpose(1, 2).reshape(k, tokens.shape[2], WINDOW, WINDOW)  # row-major tokens -> [K,2Cf,5,5]
        x = self.pre(x)
        x = torch.amax(x, dim=(2, 3), keepdim=True)
        x = self.post(x)
        return self.conf(x).reshape(k), self.offset(x).reshape(k, 2)

    def forward_fast(self, w0: torch.Tensor, w1: torch.Tensor, token_dim: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
        """``forward(cat([w0, w1], -1))`` for inference, on the tokens [K,25,Cf] (``token_dim=0``: [25,K,Cf])
        directly: the 1x1 convs are linear layers per token, the first one split over w0 | w1 (no concatenation,
        no [K,C,5,5] transpose)."""
        cf = w0.shape[-1]
        (w_in, b_in), pre2, post1, post2, conf, offset = self._fast_weights(w0.dtype)
        x = F.linear(w0, w_in[:, :cf], b_in).add_(F.linear(w1, w_in[:, cf:]))
        x = F.relu(F.linear(F.relu_(x), *pre2))
        x = torch.amax(x, dim=token_dim)  # [K,D] global max-pool over the window
        x = F.relu(F.linear(F.relu(F.linear(x, *post1)), *post2))
        return F.linear(x, *conf).reshape(-1), F.linear(x, *offset)

    def _fast_weights(self, dtype: torch.dtype) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """The 1x1 convs as linear layers' (weight [out,in], bias) in ``dtype``, cached."""
        def build():
            convs = (self.pre[0], self.pre[2], self.post[0], self.post[2], self.conf, self.offset)
            return [(m.weight.flatten(1).to(dtype).contiguous(), m.bias.to(dtype)) for m in convs]
        return cached(self, f"_fast_cache_{dtype}", module_key(self), build)
