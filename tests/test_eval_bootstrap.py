"""dm_vo.eval.bootstrap: paired cluster bootstrap of a pose-AUC difference."""

import math

import numpy as np
import pytest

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
