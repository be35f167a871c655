"""VO benchmark: the RSS slope fit and short real runs (the time breakdown comes from run_sequence's summary)."""

from __future__ import annotations

import json

import pytest

from apps.bench_vo import main, rss_slopes
from dm_vo.errors import DmVoError


def test_rss_slope_after_warmup():
    # 40 MB of warm-up by frame 250, then +5 MB per 1000 frames and one keyframe every 10 frames.
    cps = [{"frame": f, "rss_mb": (40.0 if f >= 250 else 0.16 * f) + 0.005 * f, "peak_rss_mb": 0.0,
            "keyframes": f // 10} for f in range(0, 3001, 250)]
    s = rss_slopes(cps)
    assert s["from_frame"] == 750
    assert abs(s["mb_per_1000_frames"] - 5.0) < 1e-6
    assert abs(s["mb_per_100_keyframes"] - 5.0) < 0.1
    flat = rss_slopes([dict(c, rss_mb=100.0) for c in cps])
    assert abs(flat["mb_per_1000_frames"]) < 1e-9
    assert rss_slopes([])["mb_per_1000_frames"] is None


def test_bench_runs_what_dm_vo_run_runs(tmp_path, capsys):
    js = tmp_path / "b.json"
    assert main(["--frames", "24", "--size", "128x96", "--every", "8", "--rerun", "off", "--no-progress", "--json", str(js)]) == 0
    r = json.loads(js.read_text())
    assert len(r["runs"]) == 1 and r["runs"][0]["rerun"] is False
    # The VO SIFT default (contrast 0.01), read back from the matcher the run used.
    assert r["matcher"] == "sift" and r["sift_contrast_threshold"] == pytest.approx(0.01)
    parts = r["breakdown"]
    # local_ba: the RGB-D local BA is on by default (local_ba.rgbd)
    assert set(parts) == {"decode", "matcher", "geometry", "graph", "local_ba", "rerun", "map", "other"}
    assert sum(p["percent"] for p in parts.values()) == pytest.approx(100.0, abs=0.5)
    assert parts["map"]["ms_per_frame"] > 0 and parts["rerun"]["ms_per_frame"] == 0
    assert r["non_matcher_percent"] == pytest.approx(100 - parts["matcher"]["percent"], abs=0.01)
    assert r["trajectory"]["records"] == r["tracked"] > 20 and r["trajectory"]["bytes"] > 20 * 128
    assert [c["frame"] for c in r["rss_checkpoints"]] == [0, 8, 16, 23]
    assert "everything but the matcher" in capsys.readouterr().out


def test_bench_rejects_bad_arguments():
    with pytest.raises(DmVoError, match="--size"):
        main(["--size", "big"])
    with pytest.raises(DmVoError, match="--out"):
        main(["--out", "x", "--rerun", "both"])


@pytest.mark.slow
def test_bench_both_runs_each_mode_in_its_own_process(tmp_path):
    js = tmp_path / "b.json"
    assert main(["--frames", "12", "--size", "96x72", "--every", "4", "--no-progress", "--quiet", "--json", str(js)]) == 0
    r = json.loads(js.read_text())
    assert [x["rerun"] for x in r["runs"]] == [True, False]
    assert r["runs"][0]["recording_mb"] > 0 and r["runs"][1]["recording_mb"] is None
    assert r["runs"][0]["breakdown"]["rerun"]["ms_per_frame"] > 0
    assert "recording_rss_slope_mb_per_1000_frames" in r


def test_bench_compares_the_vo_matcher_with_one_pair_match(tmp_path):
    js = tmp_path / "b.json"
    assert main(["--frames", "10", "--size", "128x96", "--every", "5", "--rerun", "off", "--no-progress", "--quiet",
                 "--json", str(js), "--matcher", "sift", "--pair-repeats", "2"]) == 0
    r = json.loads(js.read_text())
    assert r["pair_match_s"] > 0 and r["matcher_s_per_frame"] > 0
    assert r["matcher_per_frame_vs_pair"] == pytest.approx(r["matcher_s_per_frame"] / r["pair_match_s"])
    assert r["matcher_choice"]["matcher"] == "sift" and r["max_rss_mb"] > 0


def test_bench_on_a_recorded_sequence(tmp_path, capsys):
    from dm_vo.synth.generate import generate_sequence
    from dm_vo.synth.writers import write_sequence

    folder = write_sequence(generate_sequence(8, size=(160, 120), seed=5), tmp_path / "seq", "folder")
    js = tmp_path / "b.json"
    assert main(["--source", str(folder), "--frames", "6", "--every", "2", "--rerun", "off", "--no-progress",
                 "--json", str(js), "--matcher", "sift", "--pair-repeats", "1"]) == 0
    r = json.loads(js.read_text())
    assert r["frames"] == 6 and r["size"] == "160x120" and r["source"] == str(folder)
    assert [c["frame"] for c in r["rss_checkpoints"]] == [0, 2, 4, 5] and r["pair_match_s"] > 0
    out = capsys.readouterr().out
    assert "one pair match()" in out and "peak RSS" in out
