"""Validation metrics on held-out pairs with known warps (homography or depth + pose).

Per source: number of coarse mutual-NN matches, fraction within one coarse cell of the GT cell (and exact cell),
final matches after the FMM (c ≥ τ_c), their reprojection error against the GT warp (median, fraction < 1/3/5 px),
and the same error of the bare cell centres, which shows what the FMM adds. Fine matches come from
``DeepMatcher.refine``, so refinement passes and the symmetric mode are measured as inference runs them.
"""

from __future__ import annotations

import numpy as np
import torch

from matcher.train.supervision import STRIDE, cell_index


def _xy(idx: torch.Tensor, wc: int) -> torch.Tensor:
    return torch.stack([idx % wc, torch.div(idx, wc, rounding_mode="floor")], -1)


def warp_at(w01: torch.Tensor, valid01: torch.Tensor, b: torch.Tensor, p: torch.Tensor, hw0_c: tuple[int, int]):
    """GT image-1 position of image-0 points ``p`` [K,2]: bilinear in the per-token warp ``w01`` [B,N0,2].

    Exact at token centres; elsewhere valid only where all four surrounding tokens are (returns warp, valid).
    """
    hc, wc = int(hw0_c[0]), int(hw0_c[1])
    g = (p.float() - (STRIDE - 1) / 2) / STRIDE
    x0, y0 = torch.floor(g[:, 0]).long(), torch.floor(g[:, 1]).long()
    fx, fy = g[:, 0] - x0, g[:, 1] - y0
    out = torch.zeros_like(g)
    ok = torch.ones(len(p), dtype=torch.bool, device=p.device)
    for dx, dy, wt in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)), (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
        xx, yy = x0 + dx, y0 + dy
        inside = (xx >= 0) & (xx < wc) & (yy >= 0) & (yy < hc)
        n = yy.clamp(0, hc - 1) * wc + xx.clamp(0, wc - 1)
        ok &= (inside & valid01[b, n]) | (wt == 0)
        out += wt[:, None] * w01[b, n].float()
    return out, ok


@torch.no_grad()
def evaluate_batches(model: torch.nn.Module, batches: list[dict], autocast_ctx, tau_c: float = 0.5) -> dict:
    """Aggregate metrics over a list of collated batches."""
    was = model.training
    model.eval()
    n_pairs = 0
    n_coarse = 0
    within1 = exact = coarse_valid = 0
    errs_fine: list[np.ndarray] = []
    errs_cell: list[np.ndarray] = []
    n_final = 0
    for batch in batches:
        B = batch["image0"].shape[0]
        n_pairs += B
        with autocast_ctx():
            coarse = model.forward_coarse(batch["image0"], batch["image1"])
        conf = coarse["conf_matrix"].float()
        b, i, j = model.select_matches(conf)
        hw1_c = tuple(coarse["hw1_c"])
        wc1 = hw1_c[1]
        w = batch["w01"].to(conf.device)[b, i]
        v = batch["valid01"].to(conf.device)[b, i]
        n_coarse += len(b)
        gt_cell = _xy(cell_index(w, hw1_c), wc1)
        pr_cell = _xy(j, wc1)
        cheb = (gt_cell - pr_cell).abs().max(-1).values
        coarse_valid += int(v.sum())
        within1 += int((v & (cheb <= 1)).sum())
        exact += int((v & (cheb == 0)).sum())
        with autocast_ctx():
            fine = model.refine(coarse, b, i, j)
        c = fine["confidence"].float()
        w_fine, v_fine = warp_at(batch["w01"].to(conf.device), batch["valid01"].to(conf.device), b,
                                 fine["kpts0"].float(), tuple(coarse["hw0_c"]))
        keep = (c >= tau_c) & v & v_fine
        pb = torch.stack([STRIDE * (j % wc1).float() + 3.5, STRIDE * torch.div(j, wc1, rounding_mode="floor").float() + 3.5], -1)
        n_final += int((c >= tau_c).sum())
        errs_fine.append((fine["kpts1"].float() - w_fine).norm(dim=-1)[keep].cpu().numpy())
        errs_cell.append((pb - w).norm(dim=-1)[keep].cpu().numpy())
    model.train(was)
    ef = np.concatenate(errs_fine) if errs_fine else np.zeros(0)
    ec = np.concatenate(errs_cell) if errs_cell else np.zeros(0)
    out = {
        "pairs": n_pairs,
        "coarse_matches": n_coarse / max(n_pairs, 1),
        "coarse_within1": within1 / max(coarse_valid, 1),
        "coarse_exact": exact / max(coarse_valid, 1),
        "final_matches": n_final / max(n_pairs, 1),
        "fine_err_median": float(np.median(ef)) if len(ef) else float("nan"),
        "cell_err_median": float(np.median(ec)) if len(ec) else float("nan"),
    }
    for t in (1, 3, 5):
        out[f"fine_prec{t}px"] = float((ef < t).mean()) if len(ef) else 0.0
    out["score"] = out["fine_prec3px"] * min(1.0, out["final_matches"] / 100.0)
    return out
