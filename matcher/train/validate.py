"""Validation metrics on held-out pairs with known warps (homography or depth + pose).

Per source: number of coarse mutual-NN matches, fraction within one coarse cell of the GT cell (and exact cell),
final matches after the FMM (c ≥ τ_c), their reprojection error against the GT warp (median, fraction < 1/3/5 px),
and the same error of the bare cell centres, which shows what the FMM adds.
"""

from __future__ import annotations

import numpy as np
import torch

from matcher.train.supervision import STRIDE, cell_index


def _xy(idx: torch.Tensor, wc: int) -> torch.Tensor:
    return torch.stack([idx % wc, torch.div(idx, wc, rounding_mode="floor")], -1)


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
            fine = model.forward_fine(coarse, b, i, j)
        c = fine["confidence"].float()
        keep = (c >= tau_c) & v
        pb = torch.stack([STRIDE * (j % wc1).float() + 3.5, STRIDE * torch.div(j, wc1, rounding_mode="floor").float() + 3.5], -1)
        k1 = pb + 4.0 * fine["offset"].float()
        n_final += int((c >= tau_c).sum())
        errs_fine.append((k1 - w).norm(dim=-1)[keep].cpu().numpy())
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
