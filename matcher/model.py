"""DeepMatcher network (Xie et al.): CNN+FPN -> FTM -> L interleaved SlimFormer units -> CMM -> FMM.

Images are float [B,1,H,W] in [0,1] with H, W multiples of 8; A and B may differ in size. See docs/matcher.md.
"""

from __future__ import annotations

import torch
from torch import nn

from matcher.backbone import FusedResNetFPN, ResNetFPN
from matcher.coarse import dual_softmax, mutual_nearest
from matcher.config import MatcherConfig
from matcher.errors import MatcherError
from matcher.fine import FineHead, crop_windows, sample_windows
from matcher.ftm import FeatureTransition
from matcher.fusion import cached, module_key, use_fast_path
from matcher.geometry import token_centers, token_grid, window_offsets
from matcher.refine import average_directions, refine_fast
from matcher.rope import RoPE2D
from matcher.slimformer import SlimFormerStack

FINE_BUCKET = 32  # inference pads the match count to a multiple of this (match_coarse)


class DeepMatcher(nn.Module):
    """See the module docstring. In eval mode with autograd off (``torch.inference_mode`` / ``no_grad``) the network
    runs a fused inference path (BatchNorm folded into the convs, channels-last backbone, fused SlimFormer weights,
    cached RoPE tables) that equals the reference path up to float rounding; ``fast_inference = False`` turns it off.
    Training (train mode or autograd on) always runs the reference path."""

    fast_inference: bool = True
    channels_last: bool = True

    def __init__(self, config: MatcherConfig) -> None:
        super().__init__()
        self.config = c = config
        self.backbone = ResNetFPN(c.stem_dim, c.backbone_widths, c.coarse_dim, c.fine_dim)
        self.ftm = FeatureTransition(c.coarse_dim, c.ftm_kernels)
        self.coarse_rope = RoPE2D(c.coarse_dim, c.rope_base)
        self.coarse_stack = SlimFormerStack(
            c.coarse_dim, c.num_units, c.ffn_ratio, c.xi_init(2 * c.num_units), c.v_source
        )
        self.fine_rope = RoPE2D(c.fine_dim, c.rope_base)
        self.fine_stack = SlimFormerStack(c.fine_dim, c.fine_units, c.ffn_ratio, c.xi_init(2 * c.fine_units), c.v_source)
        self.fine_head = FineHead(2 * c.fine_dim, c.fine_head_dim)

    # ---- stage 1: per-image features (cacheable) ----------------------------------------------------------------
    def encode(self, image: torch.Tensor) -> dict:
        """Backbone + FTM: {'feat_c': [B,N,C] tokens before the SlimFormer, 'feat_f': [B,Cf,H/2,W/2], hw_c, hw_i}."""
        if image.dim() != 4 or image.shape[1] != 1 or image.shape[2] % 8 or image.shape[3] % 8:
            raise MatcherError(f"DeepMatcher: expected images [B,1,H,W] with H, W multiples of 8; got {list(image.shape)}")
        if use_fast_path(self):
            backbone = self._fused_backbone()
            fmt = torch.channels_last if self.channels_last else torch.contiguous_format
            coarse, fine = backbone(image.contiguous(memory_format=fmt))
        else:
            coarse, fine = self.backbone(image)
        coarse = self.ftm(coarse)
        hc, wc = coarse.shape[2:]
        return {
            "feat_c": coarse.flatten(2).transpose(1, 2).contiguous(),
            "feat_f": fine,
            "hw_c": (int(hc), int(wc)),
            "hw_i": (int(image.shape[2]), int(image.shape[3])),
        }

    def _fused_backbone(self) -> nn.Module:
        """Eval copy of the backbone with BatchNorm folded into the convs (rebuilt when any weight/stat changes)."""
        def build() -> nn.Module:
            fused = FusedResNetFPN(self.backbone)
            return fused.to(memory_format=torch.channels_last) if self.channels_last else fused
        return cached(self, "_fused_backbone_cache", (module_key(self.backbone), self.channels_last), build)

    def _table_dtype(self, x: torch.Tensor) -> torch.dtype:
        """dtype the SlimFormer projections produce for input x (the autocast dtype when autocast is on)."""
        dev = x.device.type
        if torch.amp.is_autocast_available(dev) and torch.is_autocast_enabled(dev):
            return torch.get_autocast_dtype(dev)
        return x.dtype

    def _grid_table(self, hw: tuple[int, int], x: torch.Tensor):
        return self.coarse_rope.fast_table(
            ("grid", hw), lambda: token_grid(hw, device=x.device), x.device, self._table_dtype(x)
        )

    def _encode_pair(self, image0: torch.Tensor, image1: torch.Tensor) -> tuple[dict, dict]:
        if image0.shape == image1.shape:
            e = self.encode(torch.cat([image0, image1], 0))
            b = image0.shape[0]
            e0 = {"feat_c": e["feat_c"][:b], "feat_f": e["feat_f"][:b], "hw_c": e["hw_c"], "hw_i": e["hw_i"]}
            e1 = {"feat_c": e["feat_c"][b:], "feat_f": e["feat_f"][b:], "hw_c": e["hw_c"], "hw_i": e["hw_i"]}
            return e0, e1
        return self.encode(image0), self.encode(image1)

    # ---- stage 2: coarse interaction and assignment ---------------------------------------------------------------
    def coarse_from_encoded(
        self, enc0: dict, enc1: dict, mask0: torch.Tensor | None = None, mask1: torch.Tensor | None = None
    ) -> dict:
        """SlimFormer stack + dual softmax on two ``encode`` outputs. Masks [B,N] (True = valid token) are optional."""
        dev = enc0["feat_c"].device
        if use_fast_path(self):
            t0 = self._grid_table(enc0["hw_c"], enc0["feat_c"])
            t1 = self._grid_table(enc1["hw_c"], enc1["feat_c"])
            feat_c0, feat_c1 = self.coarse_stack.forward_fast(enc0["feat_c"], enc1["feat_c"], t0, t1, mask0, mask1)
            conf = dual_softmax(feat_c0, feat_c1, self.config.temperature, mask0, mask1, fused=True)
        else:
            rope0 = self.coarse_rope.tables(token_grid(enc0["hw_c"], device=dev))
            rope1 = (
                rope0 if enc1["hw_c"] == enc0["hw_c"] else self.coarse_rope.tables(token_grid(enc1["hw_c"], device=dev))
            )
            feat_c0, feat_c1 = self.coarse_stack(enc0["feat_c"], enc1["feat_c"], rope0, rope1, mask0, mask1)
            conf = dual_softmax(feat_c0, feat_c1, self.config.temperature, mask0, mask1)
        return {
            "feat_c0": feat_c0,
            "feat_c1": feat_c1,
            "feat_f0": enc0["feat_f"],
            "feat_f1": enc1["feat_f"],
            "conf_matrix": conf,
            "hw0_c": enc0["hw_c"],
            "hw1_c": enc1["hw_c"],
            "hw0_i": enc0["hw_i"],
            "hw1_i": enc1["hw_i"],
        }

    def forward_coarse(
        self,
        image0: torch.Tensor,
        image1: torch.Tensor,
        mask0: torch.Tensor | None = None,
        mask1: torch.Tensor | None = None,
    ) -> dict:
        """Backbone, FTM, coarse SlimFormer stack and dual softmax (see the module contract in docs/matcher.md)."""
        enc0, enc1 = self._encode_pair(image0, image1)
        return self.coarse_from_encoded(enc0, enc1, mask0, mask1)

    def select_matches(
        self, conf_matrix: torch.Tensor, threshold: float | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Threshold (default lambda) + mutual nearest neighbour on G: (b_ids, i_ids, j_ids) LongTensors [K]."""
        t = self.config.match_threshold if threshold is None else threshold
        return mutual_nearest(conf_matrix, t)

    # ---- stage 3: fine matches -------------------------------------------------------------------------------------
    def forward_fine(
        self, coarse: dict, b_ids: torch.Tensor, i_ids: torch.Tensor, j_ids: torch.Tensor,
        centers1: torch.Tensor | None = None,
    ) -> dict:
        """5x5 windows around the matches, fine SlimFormer units and the FMM head; works with K = 0.

        The image-1 window sits at token ``j_ids``, or bilinearly at ``centers1`` [K,2] (input px) when given.
        Returns confidence_logits [K], confidence [K] (sigmoid) and offset [K,2] (normalised delta, (x, y);
        the pixel offset is offset_scale * delta in network-input pixels, from the window's centre).
        """
        w0 = crop_windows(coarse["feat_f0"], b_ids, i_ids, coarse["hw0_c"][1])
        if centers1 is None:
            w1 = crop_windows(coarse["feat_f1"], b_ids, j_ids, coarse["hw1_c"][1])
        else:
            w1 = sample_windows(coarse["feat_f1"], b_ids, centers1)
        if use_fast_path(self):
            rope_f = self.fine_rope.fast_table(
                "window", lambda: window_offsets(device=w0.device), w0.device, self._table_dtype(w0)
            )
            w0, w1 = self.fine_stack.forward_fast(w0, w1, rope_f, rope_f)
        else:
            rope = self.fine_rope.tables(window_offsets(device=w0.device))
            w0, w1 = self.fine_stack(w0, w1, rope, rope)
        logits, offset = self.fine_head(torch.cat([w0, w1], dim=-1))
        logits, offset = logits.float(), offset.float()
        return {"confidence_logits": logits, "confidence": torch.sigmoid(logits), "offset": offset}

    def refine(self, coarse: dict, b_ids: torch.Tensor, i_ids: torch.Tensor, j_ids: torch.Tensor) -> dict:
        """Sub-pixel correspondences for coarse matches: kpts0 [K,2], kpts1 [K,2], confidence [K] (first pass).

        Pass 1 is the paper's FMM (kpt0 = token centre, kpt1 = token centre + offset). Each further pass
        (``fine_passes``) re-centres the image-1 window on the current kpt1 and adds the predicted residual. With
        ``symmetric_fine`` the same runs from image 1 to image 0 and the two correspondences are averaged: under a
        locally affine warp the midpoint of two correspondences is one too, and the two estimates' errors partly
        cancel; ``symmetric_anchor`` keeps kpt0 on its token centre (``average_directions``). Inference-time only;
        see docs/matcher.md ("Refinement passes") for what it measured.
        """
        c = self.config
        if (c.fine_passes > 1 or c.symmetric_fine) and use_fast_path(self):
            return refine_fast(self, coarse, b_ids, i_ids, j_ids)  # same maths, shared work (matcher/refine.py)
        fine = self.forward_fine(coarse, b_ids, i_ids, j_ids)
        kpts0, kpts1 = self._fine_passes(coarse, b_ids, i_ids, j_ids, fine["offset"])
        if c.symmetric_fine:
            swapped = swap_fine_inputs(coarse)
            back = self.forward_fine(swapped, b_ids, j_ids, i_ids)
            kpts1_b, kpts0_b = self._fine_passes(swapped, b_ids, j_ids, i_ids, back["offset"])
            kpts0, kpts1 = average_directions(kpts0, kpts1, kpts0_b, kpts1_b, c.symmetric_anchor)
        return {"kpts0": kpts0, "kpts1": kpts1, "confidence": fine["confidence"]}

    def _fine_passes(self, coarse: dict, b_ids, i_ids, j_ids, offset: torch.Tensor):
        """(token centres of ``i_ids`` in image 0, their kpt in image 1 after ``fine_passes`` passes), [K,2] each."""
        c = self.config
        dev = offset.device
        anchor = token_centers(coarse["hw0_c"], device=dev)[i_ids]
        kpt = token_centers(coarse["hw1_c"], device=dev)[j_ids] + c.offset_scale * offset
        for _ in range(c.fine_passes - 1):
            kpt = kpt + c.offset_scale * self.forward_fine(coarse, b_ids, i_ids, j_ids, centers1=kpt)["offset"]
        return anchor, kpt

    def forward(self, image0: torch.Tensor, image1: torch.Tensor) -> dict:
        """Inference: coarse -> select -> fine; keypoints in network-input pixels, matches with c < tau_c dropped."""
        return self.match_coarse(self.forward_coarse(image0, image1))

    def match_coarse(self, coarse: dict) -> dict:
        """Selection, fine refinement and the final outputs from a ``forward_coarse``/``coarse_from_encoded`` dict."""
        c = self.config
        b_ids, i_ids, j_ids = self.select_matches(coarse["conf_matrix"])
        k = len(b_ids)
        if use_fast_path(self) and k % FINE_BUCKET:
            # Inference: every match count makes new matmul shapes in the fine stage, and oneDNN / torch keep
            # kernels per shape (bf16 on AMX: ~0.3-0.6 MB each, RSS grew ~12 MB per VO frame). Repeating the last
            # match up to a multiple of FINE_BUCKET bounds the shapes; windows are refined independently, so the
            # first k results are unchanged.
            pad = FINE_BUCKET - k % FINE_BUCKET
            fine = self.refine(coarse, *(torch.cat([t, t[-1:].expand(pad)]) for t in (b_ids, i_ids, j_ids)))
            fine = {name: v[:k] for name, v in fine.items()}
        else:
            fine = self.refine(coarse, b_ids, i_ids, j_ids)
        mconf = coarse["conf_matrix"][b_ids, i_ids, j_ids]
        keep = fine["confidence"] >= c.confidence_threshold
        conf = fine["confidence"]
        return {
            "b_ids": b_ids[keep],
            "i_ids": i_ids[keep],
            "j_ids": j_ids[keep],
            "kpts0": fine["kpts0"][keep],
            "kpts1": fine["kpts1"][keep],
            "mconf": mconf[keep],
            "confidence": conf[keep],
            "score": (mconf * conf)[keep],
        }


def swap_fine_inputs(coarse: dict) -> dict:
    """The fine-stage inputs of a coarse dict with images 0 and 1 exchanged (for the reverse FMM direction)."""
    return {**coarse, "feat_f0": coarse["feat_f1"], "feat_f1": coarse["feat_f0"],
            "hw0_c": coarse["hw1_c"], "hw1_c": coarse["hw0_c"]}


def count_parameters(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())
