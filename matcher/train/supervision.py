"""Ground truth for DeepMatcher training (spec §4): warps, coarse GT matches E, FMM samples and labels.

Every data source (homography pairs, RGB-D / ScanNet pairs) reduces to the same thing: the warp of A's token
centres into B (``w01``, ``valid01``, ``[N0,2]``/``[N0]``) and of B's token centres into A (``w10``, ``valid10``),
in network-input pixels. The coarse GT and the fine offsets only ever need warps of token centres, so the data
loaders compute these per pair and everything here is source-agnostic and batches trivially.
"""

from __future__ import annotations

import numpy as np
import torch

STRIDE = 8


def token_centers_np(hw_c: tuple[int, int]) -> np.ndarray:
    """Token centres (8x+3.5, 8y+3.5) of a coarse grid, row-major, ``[Hc*Wc, 2]`` float64 (x, y)."""
    hc, wc = hw_c
    ys, xs = np.meshgrid(np.arange(hc), np.arange(wc), indexing="ij")
    return np.stack([STRIDE * xs.ravel() + 3.5, STRIDE * ys.ravel() + 3.5], axis=1).astype(np.float64)


def inside_image(p: np.ndarray, hw: tuple[int, int]) -> np.ndarray:
    """Validity of warped points: −0.5 ≤ p < (W−0.5, H−0.5) (spec §4)."""
    h, w = hw
    return (p[:, 0] >= -0.5) & (p[:, 1] >= -0.5) & (p[:, 0] < w - 0.5) & (p[:, 1] < h - 0.5)


def warp_homography(p: np.ndarray, H: np.ndarray, hw_dst: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """p′ = dehom(H·[p;1]); valid if the point lands in front (w>0) and inside the destination image."""
    ph = np.concatenate([p, np.ones((len(p), 1))], axis=1) @ H.T
    z = ph[:, 2]
    ok = z > 1e-9
    q = ph[:, :2] / np.where(ok, z, 1.0)[:, None]
    return q, ok & inside_image(q, hw_dst)


def warp_depth(
    p: np.ndarray,
    depth_src: np.ndarray,
    K_src: np.ndarray,
    K_dst: np.ndarray,
    T_src_to_dst: np.ndarray,
    hw_dst: tuple[int, int],
    depth_dst: np.ndarray | None = None,
    depth_rel_tol: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Reproject pixels of the source view into the destination view through depth (metres, 0 = invalid).

    X = d·K_src⁻¹[p;1], X′ = R·X + t, p′ = π(K_dst·X′). Depth is read at the pixel nearest p. If ``depth_dst``
    and ``depth_rel_tol`` are given, points whose destination depth disagrees (occluded) are also invalid.
    """
    hs, ws = depth_src.shape
    u = np.clip(np.floor(p[:, 0] + 0.5).astype(np.int64), 0, ws - 1)
    v = np.clip(np.floor(p[:, 1] + 0.5).astype(np.int64), 0, hs - 1)
    d = depth_src[v, u].astype(np.float64)
    ray = np.concatenate([p, np.ones((len(p), 1))], axis=1) @ np.linalg.inv(K_src).T
    X = ray * d[:, None]
    Xd = X @ T_src_to_dst[:3, :3].T + T_src_to_dst[:3, 3]
    z = Xd[:, 2]
    front = (d > 0) & (z > 1e-6)
    proj = Xd @ K_dst.T
    q = proj[:, :2] / np.where(front, z, 1.0)[:, None]
    valid = front & inside_image(q, hw_dst)
    if depth_dst is not None and depth_rel_tol is not None:
        hd, wd = depth_dst.shape
        uu = np.clip(np.floor(q[:, 0] + 0.5).astype(np.int64), 0, wd - 1)
        vv = np.clip(np.floor(q[:, 1] + 0.5).astype(np.int64), 0, hd - 1)
        dd = depth_dst[vv, uu].astype(np.float64)
        valid &= (dd > 0) & (np.abs(dd - z) < depth_rel_tol * np.maximum(z, 1e-6))
    return q, valid


def cell_index(p: torch.Tensor, hw_c: tuple[int, int]) -> torch.Tensor:
    """cell(p) = ⌊(p_y+0.5)/8⌋·Wc + ⌊(p_x+0.5)/8⌋ (clamped; combine with a validity mask)."""
    hc, wc = hw_c
    cx = torch.floor((p[..., 0] + 0.5) / STRIDE).long().clamp(0, wc - 1)
    cy = torch.floor((p[..., 1] + 0.5) / STRIDE).long().clamp(0, hc - 1)
    return cy * wc + cx


def coarse_gt(
    w01: torch.Tensor,
    valid01: torch.Tensor,
    w10: torch.Tensor,
    valid10: torch.Tensor,
    hw0_c: tuple[int, int],
    hw1_c: tuple[int, int],
) -> tuple[torch.Tensor, torch.Tensor]:
    """Mutually consistent coarse matches E.

    Inputs are batched: ``w01 [B,N0,2]``, ``valid01 [B,N0]``, ``w10 [B,N1,2]``, ``valid10 [B,N1]``.
    Returns ``conf_gt`` bool ``[B,N0,N1]`` and ``match01`` ``[B,N0]`` (j for each i in E, −1 otherwise).
    Invalid (e.g. padded) tokens must be marked invalid in ``valid*`` so they are never positive.
    """
    B, N0 = valid01.shape
    N1 = valid10.shape[1]
    j_of_i = cell_index(w01, hw1_c)  # [B,N0]
    i_of_j = cell_index(w10, hw0_c)  # [B,N1]
    back = torch.gather(i_of_j, 1, j_of_i)  # i* = cell(w⁻¹(P_B(j)))
    back_valid = torch.gather(valid10, 1, j_of_i)
    ar = torch.arange(N0, device=w01.device).expand(B, N0)
    pos = valid01 & back_valid & (back == ar)
    match01 = torch.where(pos, j_of_i, torch.full_like(j_of_i, -1))
    conf_gt = torch.zeros(B, N0, N1, dtype=torch.bool, device=w01.device)
    b, i = torch.nonzero(pos, as_tuple=True)
    conf_gt[b, i, j_of_i[b, i]] = True
    return conf_gt, match01


def token_centers(hw_c: tuple[int, int], device: torch.device | str = "cpu") -> torch.Tensor:
    """Torch version of :func:`token_centers_np` (float32)."""
    return torch.from_numpy(token_centers_np(hw_c)).float().to(device)


def fine_samples(
    pred: tuple[torch.Tensor, torch.Tensor, torch.Tensor],
    match01: torch.Tensor,
    n1: int,
    train_percent: float = 0.2,
    pad_min: int = 200,
    generator: torch.Generator | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """FMM training samples per pair (LoFTR scheme): random predicted matches, padded with random GT pairs.

    The budget is ``train_percent·N0`` per pair; at least ``pad_min`` of it (or more, if there are few predictions)
    are GT pairs drawn with replacement from E. Pairs with an empty E keep only their predictions.
    """
    b_ids, i_ids, j_ids = pred
    B, N0 = match01.shape
    budget = max(1, int(train_percent * N0))
    gen = generator
    out_b, out_i, out_j = [], [], []
    for b in range(B):
        sel = torch.nonzero(b_ids == b, as_tuple=True)[0]
        gt_i = torch.nonzero(match01[b] >= 0, as_tuple=True)[0]
        n_pad = max(budget - len(sel), pad_min) if len(gt_i) > 0 else 0
        n_pred = max(0, budget - n_pad) if len(gt_i) > 0 else min(len(sel), budget)
        if n_pred < len(sel):
            sel = sel[torch.randperm(len(sel), generator=gen)[:n_pred].to(sel.device)]
        out_b.append(torch.full((len(sel),), b, dtype=torch.long, device=match01.device))
        out_i.append(i_ids[sel])
        out_j.append(j_ids[sel])
        if n_pad > 0:
            pick = gt_i[torch.randint(len(gt_i), (n_pad,), generator=gen).to(gt_i.device)]
            out_b.append(torch.full((n_pad,), b, dtype=torch.long, device=match01.device))
            out_i.append(pick)
            out_j.append(match01[b, pick])
    cat = lambda xs: torch.cat(xs) if xs else torch.zeros(0, dtype=torch.long)  # noqa: E731
    return cat(out_b), cat(out_i), cat(out_j)


def fine_gt(
    w01: torch.Tensor,
    valid01: torch.Tensor,
    b_ids: torch.Tensor,
    i_ids: torch.Tensor,
    j_ids: torch.Tensor,
    hw1_c: tuple[int, int],
    psi: float = 8.0,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Δgt = w(P_A(i)) − P_B(j) in input pixels, its validity, and the label y = ‖Δgt‖₂ ≤ ψ (spec §4, A16/A17)."""
    wc = hw1_c[1]
    pb = torch.stack([STRIDE * (j_ids % wc).float() + 3.5, STRIDE * torch.div(j_ids, wc, rounding_mode="floor").float() + 3.5], -1)
    target = w01[b_ids, i_ids].float()
    delta = target - pb
    valid = valid01[b_ids, i_ids]
    label = valid & (delta.norm(dim=-1) <= psi)
    return delta, valid, label
