"""Supervision (spec §4) on constructed cases with known answers."""

from __future__ import annotations

import cv2
import numpy as np
import torch

from matcher.train.homography_data import pair_sample
from matcher.train.rgbd_data import scale_intrinsics
from matcher.train.supervision import (
    coarse_gt,
    fine_gt,
    fine_samples,
    token_centers_np,
    warp_depth,
    warp_homography,
)

HW = (48, 64)
HWC = (6, 8)


def _gt_from_H(H: np.ndarray):
    img = np.zeros(HW, np.uint8)
    s = pair_sample(img, img, H)
    b = {k: v[None] for k, v in s.items() if isinstance(v, torch.Tensor)}
    gt, m = coarse_gt(b["w01"], b["valid01"], b["w10"], b["valid10"], HWC, HWC)
    return b, gt, m


def test_identity_homography_gives_diagonal_and_zero_offsets():
    b, gt, m = _gt_from_H(np.eye(3))
    n = HWC[0] * HWC[1]
    assert torch.equal(gt[0], torch.eye(n, dtype=torch.bool))
    i = torch.arange(n)
    delta, valid, label = fine_gt(b["w01"], b["valid01"], torch.zeros(n, dtype=torch.long), i, m[0], HWC)
    assert valid.all() and label.all()
    assert torch.allclose(delta, torch.zeros_like(delta), atol=1e-5)


def test_shift_8px_moves_every_match_by_one_token():
    H = np.array([[1, 0, 8.0], [0, 1, 0], [0, 0, 1]])
    b, gt, m = _gt_from_H(H)
    hc, wc = HWC
    for i in range(hc * wc):
        x = i % wc
        if x < wc - 1:
            assert m[0, i] == i + 1
            assert gt[0, i].sum() == 1 and gt[0, i, i + 1]
        else:  # shifted out of image B
            assert m[0, i] == -1 and gt[0, i].sum() == 0
    sel = torch.nonzero(m[0] >= 0)[:, 0]
    delta, valid, label = fine_gt(b["w01"], b["valid01"], torch.zeros_like(sel), sel, m[0, sel], HWC)
    assert torch.allclose(delta, torch.zeros_like(delta), atol=1e-5) and label.all()
    # rows and columns hold at most one match
    assert gt[0].sum(0).max() <= 1 and gt[0].sum(1).max() <= 1


def test_subcell_shift_gives_offset_and_label():
    H = np.array([[1, 0, 3.0], [0, 1, -2.0], [0, 0, 1]])
    b, gt, m = _gt_from_H(H)
    sel = torch.nonzero(m[0] >= 0)[:, 0]
    delta, valid, label = fine_gt(b["w01"], b["valid01"], torch.zeros_like(sel), sel, m[0, sel], HWC)
    # the shifted point stays in the cell one would expect, so the offset from that cell's centre is (3, -2)
    assert torch.allclose(delta, torch.tensor([3.0, -2.0]).expand_as(delta), atol=1e-4)
    # a wrong j (one cell off) gives an offset of the shift minus 8 px, still within psi=8 only if small
    wrong = (m[0, sel] + 1).clamp(max=HWC[0] * HWC[1] - 1)
    d2, _, lab2 = fine_gt(b["w01"], b["valid01"], torch.zeros_like(sel), sel, wrong, HWC, psi=8.0)
    ok = (wrong % HWC[1]) == (m[0, sel] % HWC[1]) + 1
    assert torch.allclose(d2[ok], torch.tensor([3.0 - 8.0, -2.0]).expand_as(d2[ok]), atol=1e-4)
    assert lab2[ok].all()  # |(-5,-2)| = 5.39 <= 8
    d3, _, lab3 = fine_gt(b["w01"], b["valid01"], torch.zeros_like(sel), sel, m[0, sel], HWC, psi=3.0)
    assert not lab3.any()  # |(3,-2)| = 3.6 > 3


def test_depth_pair_agrees_with_reprojection():
    rng = np.random.default_rng(0)
    K = np.array([[60.0, 0, 31.5], [0, 60.0, 23.5], [0, 0, 1]])
    depth = rng.uniform(1.5, 3.0, HW).astype(np.float32)
    depth[:5, :5] = 0  # invalid depth
    rvec = np.array([0.02, -0.05, 0.01])
    R, _ = cv2.Rodrigues(rvec)
    t = np.array([0.1, -0.05, 0.02])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    p = token_centers_np(HWC)
    q, valid = warp_depth(p, depth, K, K, T, HW)
    # independent reprojection with OpenCV
    u = np.floor(p[:, 0] + 0.5).astype(int)
    v = np.floor(p[:, 1] + 0.5).astype(int)
    d = depth[v, u].astype(np.float64)
    X = np.stack([(p[:, 0] - K[0, 2]) / K[0, 0] * d, (p[:, 1] - K[1, 2]) / K[1, 1] * d, d], 1)
    ref, _ = cv2.projectPoints(X, rvec, t, K, None)
    ref = ref[:, 0]
    good = d > 0
    assert not valid[~good].any()
    inside = (ref[:, 0] >= -0.5) & (ref[:, 0] < HW[1] - 0.5) & (ref[:, 1] >= -0.5) & (ref[:, 1] < HW[0] - 0.5)
    assert np.array_equal(valid, good & inside)
    assert np.allclose(q[valid], ref[valid], atol=1e-6)


def test_depth_translation_equals_8px_shift():
    """Fronto-parallel plane at Z, camera moves −x by Z·8/f: every match moves one token, like the 8-px shift."""
    f, Z = 50.0, 2.0
    K = np.array([[f, 0, 31.5], [0, f, 23.5], [0, 0, 1]])
    depth = np.full(HW, Z, np.float32)
    T = np.eye(4)
    T[0, 3] = 8.0 * Z / f  # X' = X + t  ->  u' = u + f t / Z = u + 8
    p = token_centers_np(HWC)
    w01, v01 = warp_depth(p, depth, K, K, T, HW)
    w10, v10 = warp_depth(p, depth, K, K, np.linalg.inv(T), HW)
    t_ = lambda a: torch.from_numpy(a)[None]  # noqa: E731
    gt, m = coarse_gt(t_(w01).float(), t_(v01), t_(w10).float(), t_(v10), HWC, HWC)
    _, gt_h, _ = _gt_from_H(np.array([[1, 0, 8.0], [0, 1, 0], [0, 0, 1]]))
    assert torch.equal(gt, gt_h)


def test_scale_intrinsics_matches_resize_convention():
    K = np.array([[100.0, 0, 63.5], [0, 100.0, 47.5], [0, 0, 1]])
    K2 = scale_intrinsics(K, (96, 128), (48, 64))
    X = np.array([0.3, -0.2, 2.0])
    p = (K @ X)[:2] / X[2]
    p2 = (K2 @ X)[:2] / X[2]
    assert np.allclose((p2 + 0.5) * 2 - 0.5, p)


def test_fine_samples_budget_and_padding():
    n0 = 1500
    match01 = torch.full((2, n0), -1, dtype=torch.long)
    match01[0, :50] = torch.arange(50) + 7
    pred = (torch.zeros(400, dtype=torch.long), torch.arange(400), torch.arange(400))
    g = torch.Generator().manual_seed(0)
    b, i, j = fine_samples(pred, match01, n0, 0.2, 200, g)
    assert (b == 0).sum() == 300  # budget 0.2*1500, of which >= 200 GT pads
    pads = (b == 0) & (j == i + 7) & (i < 50)
    assert pads.sum() >= 200
    assert (b == 1).sum() == 0  # pair 1: no predictions, empty E
    _, i_h, _ = fine_samples(pred, match01, n0, 0.2, 200, torch.Generator().manual_seed(0))
    assert torch.equal(i, i_h)  # deterministic given the generator


def test_homography_warp_rejects_outside_and_behind():
    H = np.array([[1, 0, 0], [0, 1, 0], [-0.1, 0, 1.0]])
    p = np.array([[5.0, 5.0], [20.0, 5.0]])
    q, v = warp_homography(p, H, HW)
    assert v[0] and not v[1]  # w = 1 - 0.1*20 < 0: behind


def test_token_centers_agree_with_network_geometry():
    geometry = __import__("pytest").importorskip("matcher.geometry")
    ours = token_centers_np(HWC)
    theirs = geometry.token_centers(HWC)
    theirs = theirs.numpy() if hasattr(theirs, "numpy") else np.asarray(theirs)
    assert np.allclose(ours, theirs)
