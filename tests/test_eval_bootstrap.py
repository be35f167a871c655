"""dm_vo.eval.bootstrap: paired cluster bootstrap of a pose-AUC difference."""

import math

import numpy as np
import pytest

from apps.eval_matcher import compare_to_baselines, pair_cluster
from dm_vo.eval.bootstrap import format_bootstrap, paired_auc_bootstrap
from dm_vo.eval.pose_auc import pose_auc


def test_identical_matchers_differ_by_zero() -> None:
    e = np.linspace(0.5, 25.0, 12)
    boot = paired_auc_bootstrap(e, e, list(range(12)), n_resamples=200)
    for key in ("@5", "@10", "@20"):
        assert boot[key]["diff"] == boot[key]["low"] == boot[key]["high"] == 0.0
        assert boot[key]["p_a_ahead"] == 0.0


def test_better_on_every_pair_is_ahead_in_every_resample() -> None:
    eb = np.linspace(1.0, 30.0, 20)
    ea = eb / 2.0
    boot = paired_auc_bootstrap(ea, eb, list(range(20)), n_resamples=300)
    full = 100.0 * np.subtract(pose_auc(ea), pose_auc(eb))
    for j, key in enumerate(("@5", "@10", "@20")):
        assert boot[key]["diff"] == pytest.approx(full[j])
        assert 0.0 < boot[key]["low"] <= boot[key]["diff"] <= boot[key]["high"]
        assert boot[key]["p_a_ahead"] == 1.0


def test_clusters_widen_the_interval_when_one_cluster_carries_the_lead() -> None:
    # A beats B only on five pairs that share a frame; elsewhere they tie.
    ea = np.r_[np.full(5, 1.0), np.full(10, 2.0)]
    eb = np.r_[np.full(5, math.inf), np.full(10, 2.0)]
    shared = ["f0"] * 5 + [f"f{k}" for k in range(1, 11)]
    alone = [f"p{k}" for k in range(15)]
    clustered = paired_auc_bootstrap(ea, eb, shared, n_resamples=2000)
    naive = paired_auc_bootstrap(ea, eb, alone, n_resamples=2000)
    assert clustered["n_clusters"] == 11 and naive["n_clusters"] == 15
    # P(cluster f0 missing from a resample) = (10/11)^11 ~ 0.35, against (10/15)^15 ~ 0.002 pair by pair
    assert 0.55 < clustered["@5"]["p_a_ahead"] < 0.75
    assert naive["@5"]["p_a_ahead"] > 0.98
    assert clustered["@5"]["low"] == 0.0 < naive["@5"]["low"]


def test_several_ransac_seeds_are_averaged_before_differencing() -> None:
    ea = [[1.0, 1.0], [30.0, 30.0]]  # two seeds of the same two pairs: one lucky draw, one failed draw
    eb = [10.0, 10.0]
    boot = paired_auc_bootstrap(ea, eb, ["x", "y"], n_resamples=100)
    expected = 100.0 * ((pose_auc([1.0, 1.0])[2] + pose_auc([30.0, 30.0])[2]) / 2.0 - pose_auc(eb)[2])
    assert boot["@20"]["diff"] == pytest.approx(expected)
    assert boot["n_seeds"] == [2, 1]


def test_mismatched_inputs_are_refused() -> None:
    with pytest.raises(ValueError):
        paired_auc_bootstrap([1.0, 2.0], [1.0], [0, 1])
    with pytest.raises(ValueError):
        paired_auc_bootstrap([], [], [])


def test_format_names_both_matchers_and_the_interval() -> None:
    boot = paired_auc_bootstrap([1.0, 3.0], [2.0, 4.0], ["a", "b"], n_resamples=50)
    line = format_bootstrap("deepmatcher", "sift", boot)
    assert line.startswith("deepmatcher − sift: AUC@5 +")
    assert "2 clusters, 2 pairs" in line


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
