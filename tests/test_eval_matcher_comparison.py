"""dm_vo.eval.matcher_comparison: bootstrap clusters, the baseline comparison, the markdown table, the set runner."""

import math
from pathlib import Path

import numpy as np
import pytest

from dm_vo.eval.matcher_comparison import compare_to_baselines, evaluate_sets, pair_cluster, report, table
from dm_vo.eval.pose_auc import pose_auc
from dm_vo.matchers.base import Matcher, Matches


def test_pair_cluster_groups_synthetic_scenes_and_consecutive_first_frames() -> None:
    assert pair_cluster("scene_003/color/12.jpg") == "scene_003"
    assert pair_cluster("1311868169.163498.png") == "1311868169.163498.png"


def _summary(names: list[list[str]], errors: list[float | None]) -> dict:
    return {"pair_names": names, "errors": errors}


def test_compare_to_baselines_reads_failed_pairs_as_infinite() -> None:
    names = [["a.png", "b.png"], ["a.png", "c.png"], ["b.png", "c.png"]]
    results = {"tum": {"deepmatcher": _summary(names, [1.0, 2.0, 3.0]), "sift": _summary(names, [1.0, None, 3.0])}}
    out = compare_to_baselines(results, n_resamples=100)
    expected = 100.0 * (pose_auc([1.0, 2.0, 3.0])[0] - pose_auc([1.0, math.inf, 3.0])[0])
    assert out["tum"]["sift"]["@5"]["diff"] == pytest.approx(expected)
    assert out["tum"]["sift"]["n_clusters"] == 2  # pairs grouped by first frame: a.png, b.png


def test_compare_to_baselines_uses_every_ransac_seed() -> None:
    names = [["a.png", "b.png"], ["c.png", "d.png"]]
    dm = {**_summary(names, [1.0, 2.0]), "errors_by_seed": [[1.0, 2.0], [None, 2.0]]}
    results = {"tum": {"deepmatcher": dm, "sift": _summary(names, [3.0, 3.0])}}
    boot = compare_to_baselines(results, n_resamples=50)["tum"]["sift"]
    expected = 100.0 * ((pose_auc([1.0, 2.0])[0] + pose_auc([math.inf, 2.0])[0]) / 2.0 - pose_auc([3.0, 3.0])[0])
    assert boot["@5"]["diff"] == pytest.approx(expected) and boot["n_seeds"] == [2, 1]


def test_compare_to_baselines_refuses_different_pairs() -> None:
    results = {"s": {"deepmatcher": _summary([["a", "b"]], [1.0]), "orb": _summary([["a", "c"]], [1.0])}}
    with pytest.raises(ValueError, match="different pairs"):
        compare_to_baselines(results, n_resamples=10)


def test_table_adds_the_seed_mean_column_only_with_several_seeds() -> None:
    base = {"auc": {"@5": 10.0, "@10": 20.0, "@20": 30.0}, "precision": 90.0, "mean_matches": 100.0}
    plain = table({"tum": {"sift": base}})
    assert "seed mean" not in plain and "| tum | sift | 10.0 | 20.0 | 30.0 | 90.0 | 100 |" in plain
    seeded = {**base, "auc_seed_mean": {"@5": 11.0, "@10": 21.0, "@20": 31.0},
              "auc_seed_std": {"@5": 1.5, "@10": 0.5, "@20": 0.25}}
    rows = table({"tum": {"deepmatcher": seeded, "sift": base}}).splitlines()
    assert "seed mean AUC@5 / 10 / 20" in rows[0] and rows[1].count("|---") == 8
    assert "| 11.0±1.5 / 21.0±0.5 / 31.0±0.2 |" in rows[2]
    assert rows[3].endswith("| 30.0 | | 90.0 | 100 |")


class _ExactMatcher(Matcher):
    """Returns the true projections of fixed 3D points (``good``), or no matches at all."""

    def __init__(self, name: str, good: bool, K: np.ndarray, T01: np.ndarray) -> None:
        self.name, self.good = name, good
        rng = np.random.default_rng(1)
        X = np.c_[rng.uniform(-1, 1, (200, 2)), rng.uniform(3, 5, 200)]
        x0 = (K @ X.T).T
        X1 = (T01[:3, :3] @ X.T).T + T01[:3, 3]
        x1 = (K @ X1.T).T
        self.k0, self.k1 = (x0[:, :2] / x0[:, 2:]), (x1[:, :2] / x1[:, 2:])

    def extract(self, image: np.ndarray):
        return image.shape

    def match_features(self, feats0, feats1) -> Matches:
        if not self.good:
            return Matches.empty()
        return Matches(self.k0.astype(np.float32), self.k1.astype(np.float32), np.ones(len(self.k0), np.float32))


def test_evaluate_sets_runs_every_matcher_and_the_report_ranks_them(tmp_path: Path) -> None:
    import cv2

    from dm_vo.geometry.transforms import make_pose

    K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    a = np.deg2rad(5.0)
    R = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    T01 = make_pose(R, np.array([0.3, 0.0, 0.05]))
    (tmp_path / "images").mkdir()
    lines = []
    for k in range(3):
        for n in (f"a{k}.png", f"b{k}.png"):
            cv2.imwrite(str(tmp_path / "images" / n), np.full((480, 640), 50 + k, np.uint8))
        vals = [0, 0, *K.ravel(), *K.ravel(), *T01.ravel()]
        lines.append(f"a{k}.png b{k}.png " + " ".join(f"{v:.12g}" for v in vals))
    (tmp_path / "scannet_sample_pairs_with_gt.txt").write_text("\n".join(lines) + "\n")
    matchers = {"deepmatcher": _ExactMatcher("deepmatcher", True, K, T01), "none": _ExactMatcher("none", False, K, T01)}
    results = evaluate_sets(matchers, tmp_path, ransac_seeds=2)
    assert list(results) == ["scannet15"] and list(results["scannet15"]) == ["deepmatcher", "none"]
    good, bad = results["scannet15"]["deepmatcher"], results["scannet15"]["none"]
    assert good["auc"]["@5"] > 95.0 and bad["auc"]["@20"] == 0.0
    assert bad["errors"] == [None, None, None] and len(good["errors_by_seed"]) == 2
    md, comparison = report(results, n_resamples=50)
    assert comparison["scannet15"]["none"]["@5"]["diff"] > 95.0
    assert "| scannet15 | none | 0.0 | 0.0 | 0.0 |" in md and "- scannet15: deepmatcher − none" in md
    assert report(results, n_resamples=0)[1] == {}


def test_tum_wide_split_holds_the_pairs_10_to_19_frames_apart(tmp_path: Path) -> None:
    import cv2

    from dm_vo.eval.matcher_comparison import TUM_WIDE_GAPS
    from dm_vo.geometry.transforms import make_pose, rot_to_quat

    root = tmp_path / "tum"
    (root / "rgb").mkdir(parents=True)
    rgb, gt = ["# timestamp filename"], ["# timestamp tx ty tz qx qy qz qw"]
    for k in range(20):  # 20 frames at 10 Hz, as the shared fr2 desk excerpt
        t = 100.0 + 0.1 * k
        cv2.imwrite(str(root / "rgb" / f"{t:.6f}.png"), np.full((48, 64), 10 + 10 * k, np.uint8))
        rgb.append(f"{t:.6f} rgb/{t:.6f}.png")
        T = make_pose(np.eye(3), np.array([0.02 * k, 0.0, 0.0]))
        gt.append(f"{t + 0.003:.4f} " + " ".join(f"{v:.9f}" for v in (*T[:3, 3], *rot_to_quat(T[:3, :3]))))
    (root / "rgb.txt").write_text("\n".join(rgb) + "\n")
    (root / "groundtruth.txt").write_text("\n".join(gt) + "\n")
    pairs = tmp_path / "scannet"
    (pairs / "images").mkdir(parents=True)
    K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    T01 = make_pose(np.eye(3), np.array([0.3, 0.0, 0.0]))
    for n in ("a.png", "b.png"):
        cv2.imwrite(str(pairs / "images" / n), np.zeros((480, 640), np.uint8))
    (pairs / "scannet_sample_pairs_with_gt.txt").write_text(
        "a.png b.png " + " ".join(f"{v:.12g}" for v in [0, 0, *K.ravel(), *K.ravel(), *T01.ravel()]) + "\n")
    matchers = {"deepmatcher": _ExactMatcher("deepmatcher", True, K, T01)}
    res = evaluate_sets(matchers, pairs, tum_dir=root, tum_gaps=(), tum_wide_gaps=TUM_WIDE_GAPS)
    assert list(res) == ["scannet15", "tum_fr2_desk_wide"]  # no consecutive set when its gaps are empty
    names = sorted(p.name for p in (root / "rgb").iterdir())
    gaps = [names.index(b) - names.index(a) for a, b in res["tum_fr2_desk_wide"]["deepmatcher"]["pair_names"]]
    assert len(gaps) == 55 and set(gaps) == set(range(10, 20))
    both = evaluate_sets(matchers, pairs, tum_dir=root, tum_gaps=(1,), tum_wide_gaps=(12,))
    assert list(both) == ["scannet15", "tum_fr2_desk", "tum_fr2_desk_wide"]
    assert len(both["tum_fr2_desk"]["deepmatcher"]["pair_names"]) == 19
    assert len(both["tum_fr2_desk_wide"]["deepmatcher"]["pair_names"]) == 8


def test_build_matchers_adds_deepmatcher_with_the_photometric_refinement(tmp_path: Path) -> None:
    import cv2
    import torch

    from dm_vo.eval.matcher_comparison import build_matchers
    from matcher.checkpoint import save_checkpoint
    from matcher.config import load_preset
    from matcher.model import DeepMatcher

    torch.manual_seed(0)
    net = DeepMatcher(load_preset("deepmatcher-cpu", dict(
        stem_dim=8, backbone_widths=[8, 16, 32], coarse_dim=32, fine_dim=16, num_units=1, fine_units=1,
        fine_head_dim=32, resolution=[96, 64], match_threshold=0.0, confidence_threshold=0.0)))
    ckpt = save_checkpoint(tmp_path / "tiny.pt", net)
    matchers = build_matchers(str(ckpt), (96, 64), baselines=False, subpixel=True)
    assert list(matchers) == ["deepmatcher", "deepmatcher+subpixel"]
    cfg = matchers["deepmatcher"].model.config  # not shipped weights: the file's own inference settings
    assert (cfg.fine_passes, cfg.symmetric_fine) == (net.config.fine_passes, net.config.symmetric_fine)
    rng = np.random.default_rng(3)
    a = cv2.normalize(cv2.GaussianBlur(rng.uniform(0, 255, (128, 192)).astype(np.float32), (0, 0), 2.0), None, 0, 255,
                      cv2.NORM_MINMAX).astype(np.uint8)
    b = np.roll(a, 1, axis=0)
    plain, refined = (m.match(a, b) for m in matchers.values())
    assert np.array_equal(plain.kpts0, refined.kpts0) and len(plain) == len(refined) > 0
    assert not np.array_equal(plain.kpts1, refined.kpts1)


def test_build_matchers_measures_shipped_weights_as_the_vo_runs_them(capsys) -> None:
    from dm_vo.eval.matcher_comparison import build_matchers
    from matcher.weights import default_preset, shipped_inference, shipped_weights

    file = shipped_weights(default_preset())
    inference = shipped_inference(default_preset())
    cfg = build_matchers(str(file), (96, 64), baselines=False)["deepmatcher"].model.config
    assert (cfg.fine_passes, cfg.symmetric_fine) == (inference["fine_passes"], inference["symmetric_fine"])
    assert "--fine-passes 1 --no-symmetric-fine" in capsys.readouterr().err
    cfg = build_matchers(str(file), (96, 64), baselines=False, fine_passes=1, symmetric_fine=False)["deepmatcher"]
    assert (cfg.model.config.fine_passes, cfg.model.config.symmetric_fine) == (1, False)


def test_eval_and_the_api_run_the_same_covisible_second_pass() -> None:
    from dm_vo.eval.matcher_comparison import build_matchers
    from matcher import load_model
    from matcher.weights import default_preset, shipped_weights
    from tests.test_covisible import zoomed_pair

    img0, img1, _ = zoomed_pair(1.5)
    ev = build_matchers(str(shipped_weights(default_preset())), None, baselines=False,
                        covisible_rematch=True)["deepmatcher"]
    assert ev.model.config.covisible_rematch
    m = ev.match(img0, img1)
    api = load_model(precision="fp32", overrides={"covisible_rematch": True}).match(img0, img1)
    assert len(m) == len(api["kpts0"]) > 0
    assert np.abs(m.kpts0 - api["kpts0"]).max() < 1e-2 and np.abs(m.kpts1 - api["kpts1"]).max() < 1e-2
