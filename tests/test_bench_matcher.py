"""Matcher benchmark: the refinement-overhead run on the synthetic fallback pair (shipped weights, tiny size)."""

from __future__ import annotations

import json

from apps.bench_matcher import cpu_features, main, real_pair


def test_synthetic_pair_when_no_shared_data(tmp_path, monkeypatch):
    monkeypatch.setenv("DMVO_DATA", str(tmp_path))  # an existing folder without the TUM sequences
    a, b, what = real_pair(96, 64)
    assert a.shape == b.shape == (64, 96) and what.startswith("synthetic") and (a != b).any()


def test_refinement_overhead_run_reports_the_ratio(tmp_path, monkeypatch):
    monkeypatch.setenv("DMVO_DATA", str(tmp_path))
    out = tmp_path / "bench.json"
    assert main(["--refinement-only", "--refine-size", "192x128", "--refine-repeats", "1", "--threads", "1",
                 "--json", str(out)]) == 0
    rec = json.loads(out.read_text())["refinement"]
    assert rec["pair"].startswith("synthetic") and rec["size"] == [192, 128]
    assert rec["matches"]["match_shipped"] == rec["matches"]["match_paper"] > 0  # the passes never drop matches
    wall, cpu = rec["overhead_ratio_wall_cpu"]
    assert wall > 0 and cpu > 0 and rec["precision"] in ("bfloat16", "float32")
    assert set(rec["median_wall_cpu_s"]) >= {"match_shipped", "match_paper", "coarse", "one_pass", "shipped_refine"}
    assert set(rec["cpu"]) == set(cpu_features()) and "amx_bf16" in rec["cpu"]
