"""The pairs protocol runner (dm_vo.eval.pairs) and pose estimation / AUC (dm_vo.eval.pose_auc).

Synthetic two-view pairs (two textured planes, known relative pose) always run; the real ScanNet sample pairs
reproduce the published SIFT / ORB numbers (data marker).
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

W, H = 640, 480
K = np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]])


def texture(seed: int, w: int = W, h: int = H) -> np.ndarray:
    """Multi-scale random texture with blobs and edges: plenty of SIFT/ORB keypoints."""
    rng = np.random.default_rng(seed)
    img = np.zeros((h, w), np.float32)
    for s in (4, 16, 64):
        small = rng.random((h // s + 2, w // s + 2)).astype(np.float32)
        img += cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)[:h, :w] * s
    for _ in range(150):
        c = (int(rng.integers(0, w)), int(rng.integers(0, h)))
        cv2.circle(img, c, int(rng.integers(3, 18)), float(rng.uniform(0, 120)), -1)
    img = (img - img.min()) / (img.max() - img.min()) * 255
    return img.astype(np.uint8)


def plane_homography(R, t, n, d) -> np.ndarray:
    """Image-0 -> image-1 homography of the plane n.X = d (camera-0 frame), x1 = R x0 + t."""
    Hm = K @ (R + np.outer(t, n) / d) @ np.linalg.inv(K)
    return Hm / Hm[2, 2]


def make_pair(seed: int = 0, angle_deg: float = 4.0, baseline: float = 0.25):
    """(img0, img1, T_0to1): two planes (left half fronto-parallel at 3 m, right half tilted at ~2 m)."""
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=3)
    R = Rotation.from_rotvec(axis / np.linalg.norm(axis) * np.deg2rad(angle_deg)).as_matrix()
    t = rng.normal(size=3)
    t = t / np.linalg.norm(t) * baseline
    img0 = texture(seed)
    planes = [(np.array([0.0, 0.0, 1.0]), 3.0), (np.array([0.5, 0.0, 1.0]) / np.linalg.norm([0.5, 0, 1]), 2.0)]
    mask0 = np.zeros((H, W), np.uint8)
    mask0[:, : W // 2] = 255
    img1 = np.zeros_like(img0)
    for (n, d), m in zip(planes, (mask0, 255 - mask0)):
        Hm = plane_homography(R, t, n, d)
        warped = cv2.warpPerspective(img0, Hm, (W, H), flags=cv2.INTER_LINEAR)
        wm = cv2.warpPerspective(m, Hm, (W, H), flags=cv2.INTER_NEAREST)
        img1[wm > 0] = warped[wm > 0]
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return img0, img1, T


def write_pairs(dirpath, n_pairs: int = 3):
    """Write images and a SuperGlue-style pairs file under dirpath; returns (pairs_file, images_dir, T list)."""
    images = dirpath / "images"
    images.mkdir(parents=True, exist_ok=True)
    lines, Ts = [], []
    for i in range(n_pairs):
        a, b, T = make_pair(seed=i)
        cv2.imwrite(str(images / f"p{i}_0.png"), a)
        cv2.imwrite(str(images / f"p{i}_1.png"), b)
        k = " ".join(f"{v:.6f}" for v in K.reshape(-1))
        lines.append(f"p{i}_0.png p{i}_1.png 0 0 {k} {k} " + " ".join(f"{v:.9f}" for v in T.reshape(-1)))
        Ts.append(T)
    pf = dirpath / "pairs.txt"
    pf.write_text("\n".join(lines) + "\n")
    return pf, images, Ts


# ---------------------------------------------------------------------------------------------------------------
import json  # noqa: E402

import pytest  # noqa: E402

from dm_vo.errors import DmVoError  # noqa: E402
from dm_vo.eval.pairs import evaluate_pairs, format_table, match_order, read_pairs_file  # noqa: E402
from dm_vo.eval.pose_auc import epipolar_error, estimate_relative_pose, pose_auc, relative_pose_error  # noqa: E402
from dm_vo.matchers import create_matcher  # noqa: E402


def test_pose_auc_hand_computed():
    # one pair at 10 deg among two: the recall curve rises linearly 0 -> 0.5 on [0, 10] (trapezoid), then stays
    # at 0.5; at the threshold 10 itself the area is still 0 (the reference code's searchsorted convention)
    a5, a10, a20 = pose_auc([10.0, float("inf")], (5, 10, 20))
    assert a5 == pytest.approx(0.0)
    assert a10 == pytest.approx(0.0)
    assert pose_auc([4.0, float("inf")], (10,))[0] == pytest.approx((4 * 0.5 / 2 + 6 * 0.5) / 10)
    assert a20 == pytest.approx((2.5 + 5.0) / 20)
    assert pose_auc([0.0, 0.0]) == pytest.approx([1.0, 1.0, 1.0])
    assert pose_auc([]) == [0.0, 0.0, 0.0]


def test_estimate_relative_pose_exact_points():
    rng = np.random.default_rng(0)
    R = Rotation.from_rotvec([0.05, -0.1, 0.02]).as_matrix()
    t = np.array([0.3, 0.05, -0.1])
    X0 = np.c_[rng.uniform(-2, 2, (300, 2)), rng.uniform(2, 6, 300)]
    X1 = X0 @ R.T + t
    k0 = (X0[:, :2] / X0[:, 2:]) * 500 + 320
    k1 = (X1[:, :2] / X1[:, 2:]) * 500 + 320
    Kx = np.array([[500.0, 0, 320], [0, 500.0, 320], [0, 0, 1]])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    est = estimate_relative_pose(k0, k1, Kx, Kx)
    eR, et = relative_pose_error(T, est.R, est.t)
    assert eR < 0.01 and et < 0.05
    assert est.inliers.mean() > 0.99
    assert np.max(epipolar_error(k0, k1, T, Kx, Kx)) < 1e-12
    # wrong correspondences have large epipolar error
    assert np.median(epipolar_error(k0, k1[::-1], T, Kx, Kx)) > 5e-4
    assert estimate_relative_pose(k0[:4], k1[:4], Kx, Kx) is None


def test_estimate_relative_pose_survives_the_5_point_solver_assertion(monkeypatch):
    """OpenCV 5.1 can assert in solvePoly on a degenerate RANSAC sample: the pair is retried, then failed."""
    import cv2

    import dm_vo.eval.pose_auc as pa

    rng = np.random.default_rng(1)
    X0 = np.c_[rng.uniform(-2, 2, (100, 2)), rng.uniform(2, 6, 100)]
    X1 = X0 + [0.3, 0.0, 0.0]
    k0, k1 = X0[:, :2] / X0[:, 2:] * 500 + 320, X1[:, :2] / X1[:, 2:] * 500 + 320
    Kx = np.array([[500.0, 0, 320], [0, 500.0, 320], [0, 0, 1]])
    real, calls = cv2.findEssentialMat, []

    def flaky(*a, fail=1, **k):
        calls.append(a[0].copy())
        if len(calls) <= fail:
            raise cv2.error("solvePoly: std::abs(coeffs[n].re) + std::abs(coeffs[n].im) > DBL_EPSILON")
        return real(*a, **k)

    monkeypatch.setattr(pa.cv2, "findEssentialMat", flaky)
    est = estimate_relative_pose(k0, k1, Kx, Kx)
    assert est is not None and len(calls) == 2
    # the retry sees the same matches in another order (the same order would draw the same failing sample)
    assert not np.array_equal(calls[0], calls[1])
    assert np.array_equal(np.sort(calls[0], axis=0), np.sort(calls[1], axis=0))
    calls.clear()
    monkeypatch.setattr(pa.cv2, "findEssentialMat", lambda *a, **k: flaky(*a, fail=99, **k))
    assert estimate_relative_pose(k0, k1, Kx, Kx) is None and len(calls) == pa._RANSAC_TRIES


def test_a_retried_estimate_reports_inliers_in_input_order(monkeypatch):
    import cv2

    import dm_vo.eval.pose_auc as pa

    rng = np.random.default_rng(2)
    X0 = np.c_[rng.uniform(-2, 2, (200, 2)), rng.uniform(2, 6, 200)]
    X1 = X0 + [0.3, 0.05, 0.0]
    k0, k1 = X0[:, :2] / X0[:, 2:] * 500 + 320, X1[:, :2] / X1[:, 2:] * 500 + 320
    k1[:60] = rng.uniform(0, 640, (60, 2))  # the first 60 matches are outliers
    Kx = np.array([[500.0, 0, 320], [0, 500.0, 320], [0, 0, 1]])
    real, calls = cv2.findEssentialMat, []

    def fails_once(*a, **k):
        calls.append(1)
        if len(calls) == 1:
            raise cv2.error("solvePoly assertion")
        return real(*a, **k)

    monkeypatch.setattr(pa.cv2, "findEssentialMat", fails_once)
    est = estimate_relative_pose(k0, k1, Kx, Kx, 1.0)
    assert len(calls) == 2
    assert est.inliers[:60].mean() < 0.1 and est.inliers[60:].mean() > 0.9


@pytest.mark.parametrize("name", ["sift", "orb"])
def test_evaluate_pairs_synthetic(tmp_path, name):
    pf, images, Ts = write_pairs(tmp_path, 3)
    res = evaluate_pairs(create_matcher(name), pf, images, resize=(W, H), progress=False)
    s = res["summary"]
    assert s["num_pairs"] == 3 and s["failed_pairs"] == 0
    # exact geometry: every pose within a few degrees, so AUC@20 is high and precision near 1
    assert all(p["err"] < 5.0 for p in res["pairs"]), res["pairs"]
    assert s["auc"]["@20"] > 75.0
    assert s["precision"] > 90.0
    assert s["matching_score"] is None  # no depth given
    assert "| " + name + " | 3 |" in format_table(s, name)
    json.dumps(res["pairs"])  # JSON-serialisable (inf mapped to None)


def test_evaluate_pairs_resize_scales_intrinsics(tmp_path):
    # images written at 640x480, evaluated at 320x240: K must be scaled with them, poses stay right
    pf, images, _ = write_pairs(tmp_path, 2)
    res = evaluate_pairs(create_matcher("sift"), pf, images, resize=(320, 240), progress=False)
    assert max(p["err"] for p in res["pairs"]) < 8.0


def test_matching_score_with_depth(tmp_path):
    pf, images, Ts = write_pairs(tmp_path, 1)
    # depth of image 0: left half plane z=3, right half tilted plane n.X = 2
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u, float)], -1)
    n = np.array([0.5, 0.0, 1.0]) / np.linalg.norm([0.5, 0, 1])
    z = np.where(u < W // 2, 3.0, 2.0 / (rays @ n))
    ddir = tmp_path / "depth"
    ddir.mkdir()
    cv2.imwrite(str(ddir / "p0_0.png"), (z * 1000).astype(np.uint16))
    res = evaluate_pairs(create_matcher("sift"), pf, images, resize=(W, H), depth_dir=ddir, progress=False)
    ms = res["summary"]["matching_score"]
    assert ms is not None and 0.0 < ms <= 100.0
    p = res["pairs"][0]
    assert p["num_keypoints0"] >= p["num_matches"]


def test_pairs_file_errors(tmp_path):
    bad = tmp_path / "bad.txt"
    bad.write_text("a.jpg b.jpg 0 0 1 2 3\n")
    with pytest.raises(DmVoError, match="38 columns"):
        read_pairs_file(bad)
    with pytest.raises(DmVoError, match="no such pairs file"):
        read_pairs_file(tmp_path / "nope.txt")
    pf, images, _ = write_pairs(tmp_path, 1)
    (images / "p0_1.png").unlink()
    with pytest.raises(DmVoError, match="missing"):
        evaluate_pairs(create_matcher("orb"), pf, images, progress=False)


@pytest.mark.data
@pytest.mark.parametrize("name,expected", [("sift", (0.0, 0.0, 0.0)), ("orb", (0.0, 0.0, 4.96))])
def test_scannet_sample_pairs_reference(shared_data, name, expected):
    d = shared_data / "scannet_pairs"
    res = evaluate_pairs(create_matcher(name), d / "scannet_sample_pairs_with_gt.txt", d / "images", progress=False)
    a = res["summary"]["auc"]
    assert (round(a["@5"], 2), round(a["@10"], 2), round(a["@20"], 2)) == expected
    assert res["summary"]["num_pairs"] == 15


def test_several_ransac_seeds_give_seed_mean_auc(tmp_path):
    pf, images, _ = write_pairs(tmp_path, n_pairs=3)
    res = evaluate_pairs(create_matcher("sift"), pf, images, resize=None, progress=False, ransac_seeds=4)
    assert len(res["errors_by_seed"]) == 4 and all(len(e) == 3 for e in res["errors_by_seed"])
    assert res["errors_by_seed"][0] == res["errors"]
    one = evaluate_pairs(create_matcher("sift"), pf, images, resize=None, progress=False)
    assert one["errors"] == res["errors"] and "auc_seed_mean" not in one["summary"]
    expected = np.mean([pose_auc(e) for e in res["errors_by_seed"]], axis=0) * 100.0
    mean = res["summary"]["auc_seed_mean"]
    assert [mean["@5"], mean["@10"], mean["@20"]] == pytest.approx(list(expected))
    assert all(v >= 0.0 for v in res["summary"]["auc_seed_std"].values())
    assert res["config"]["ransac_seeds"] == 4


def test_match_order_is_the_protocols_for_seed_0_and_a_fixed_shuffle_after():
    assert np.array_equal(match_order(5, 3, 0), np.arange(5))
    shuffled = match_order(50, 3, 1)
    assert sorted(shuffled) == list(range(50)) and not np.array_equal(shuffled, np.arange(50))
    assert np.array_equal(shuffled, match_order(50, 3, 1))
    assert not np.array_equal(shuffled, match_order(50, 4, 1))


def test_shuffled_matches_change_the_ransac_estimate():
    """OpenCV ignores cv2.setRNGSeed for findEssentialMat; the order of the matches is what varies its samples."""
    rng = np.random.default_rng(0)
    X = rng.uniform([-1, -1, 4], [1, 1, 8], (300, 3))
    R = Rotation.from_rotvec([0.02, 0.05, 0.01]).as_matrix()
    x0 = X @ K.T
    x1 = (X @ R.T + [0.1, 0.0, 0.02]) @ K.T
    k0 = x0[:, :2] / x0[:, 2:] + rng.normal(0, 1.0, (300, 2))
    k1 = x1[:, :2] / x1[:, 2:] + rng.normal(0, 1.0, (300, 2))
    k0[:100] = rng.uniform([0, 0], [W, H], (100, 2))
    cv2.setRNGSeed(1)
    a = estimate_relative_pose(k0, k1, K, K, 0.5)
    cv2.setRNGSeed(2)
    b = estimate_relative_pose(k0, k1, K, K, 0.5)
    assert np.array_equal(a.R, b.R)
    order = match_order(300, 0, 1)
    c = estimate_relative_pose(k0[order], k1[order], K, K, 0.5)
    assert not np.allclose(a.R, c.R, atol=1e-9) or not np.allclose(a.t, c.t, atol=1e-9)
