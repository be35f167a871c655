"""dm_vo.config_merge: unknown keys, wrong types and out-of-range values of every config are one-line errors."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import ClassVar

import pytest

from dm_vo.config_merge import NON_NEGATIVE, POSITIVE, Range, at_least, check_config, merge_config, one_of
from dm_vo.errors import DmVoError
from dm_vo.geometry.pnp import PnPConfig
from dm_vo.geometry.two_view import TwoViewConfig
from dm_vo.graph import GraphConfig
from dm_vo.reloc.localizer import LocalizerConfig
from dm_vo.reloc.loop_closure import LoopConfig
from dm_vo.tracking.config import FrontendConfig
from dm_vo.viz.rerun_log import RerunConfig
from dm_vo.vo_runner import MapConfig, VOConfig, load_vo_config

CONFIGS = [FrontendConfig, TwoViewConfig, PnPConfig, GraphConfig, LocalizerConfig, LoopConfig, RerunConfig, MapConfig]


@dataclass
class _Toy:
    count: int = 2
    ratio: float = 0.5
    kind: str = "a"
    lo: float = 1.0
    hi: float = 2.0

    RANGES: ClassVar[dict] = {"count": at_least(1), "ratio": Range(0, 1, lo_open=True), "kind": one_of("a", "b")}

    def validate(self) -> str | None:
        return "lo must be below hi" if self.lo >= self.hi else None


@pytest.mark.parametrize("values, msg", [
    ({"count": 0}, "cfg.count: 0 must be >= 1"),
    ({"count": -5}, "cfg.count: -5 must be >= 1"),
    ({"count": 2.5}, "expected a whole number"),
    ({"count": True}, "expected a number"),
    ({"count": "3"}, "expected a number"),
    ({"ratio": 0}, "must be > 0 and <= 1"),
    ({"ratio": 1.5}, "must be > 0 and <= 1"),
    ({"ratio": float("nan")}, "not NaN"),
    ({"lo": float("nan")}, "not NaN"),  # no declared range: NaN is still refused
    ({"kind": "c"}, "must be one of a, b"),
    ({"lo": 3.0}, "cfg: lo must be below hi"),
    ({"bogus": 1}, "unknown key\\(s\\) bogus; valid: count, hi, kind, lo, ratio"),
])
def test_bad_values_are_one_line_errors(values, msg):
    with pytest.raises(DmVoError, match=msg) as e:
        merge_config(_Toy(), values, "cfg")
    assert "\n" not in str(e.value) and str(e.value).endswith("fix the config file") or "unknown" in str(e.value)


def test_good_values_merge_and_convert():
    t = merge_config(_Toy(), {"count": 3.0, "ratio": 1, "kind": "b", "hi": math.inf}, "cfg")
    assert (t.count, t.ratio, t.kind, t.hi) == (3, 1.0, "b", math.inf) and isinstance(t.count, int)


@pytest.mark.parametrize("cls", CONFIGS, ids=lambda c: c.__name__)
def test_every_config_declares_ranges_that_its_defaults_satisfy(cls):
    cfg = cls()
    check_config(cfg, cls.__name__)
    names = {f.name for f in dataclasses.fields(cls)}
    assert cls.RANGES and set(cls.RANGES) <= names  # no range for a field that does not exist
    numeric = {f.name for f in dataclasses.fields(cls)
               if isinstance(getattr(cfg, f.name), (int, float)) and not isinstance(getattr(cfg, f.name), bool)}
    unchecked = numeric - set(cls.RANGES)
    assert len(unchecked) <= max(3, len(numeric) // 4), f"{cls.__name__}: no range for {sorted(unchecked)}"


@pytest.mark.parametrize("section, key, value, msg", [
    ("frontend", "max_lost_frames", -5, "max_lost_frames: -5 must be >= 0"),
    ("frontend", "recent_keyframes", 0, "recent_keyframes: 0 must be >= 1"),
    ("two_view", "threshold_px", -1, "threshold_px: -1.0 must be > 0"),
    ("two_view", "method", "lmeds", "must be one of prosac, magsac, ransac"),
    ("pnp", "confidence", 1.5, "confidence: 1.5 must be > 0 and <= 1"),
    ("graph", "robust", "tukey", "must be one of huber, cauchy, none"),
    ("rerun", "jpeg_quality", 0, "jpeg_quality: 0 must be >= 1"),
    ("map", "jpeg_quality", 101, "jpeg_quality: 101 must be >= 1 and <= 100"),
    ("frontend", "depth_min", 60.0, "depth_min 60 must be below depth_max 50"),
])
def test_vo_config_sections_are_validated(section, key, value, msg):
    with pytest.raises(DmVoError, match=msg) as e:
        load_vo_config(None, {section: {key: value}}, "vo.yaml")
    assert str(e.value).startswith(f"vo.yaml.{section}")


def test_vo_config_top_level_values_and_localizer_mapping():
    with pytest.raises(DmVoError, match="max_frames: -5 must be >= 0"):
        load_vo_config(None, {"max_frames": -5})
    with pytest.raises(DmVoError, match="relocalize.yaml.top_k: 0 must be >= 1"):
        LocalizerConfig.from_mapping({"top_k": 0}, "relocalize.yaml")
    with pytest.raises(DmVoError, match="min_inlier_ratio"):
        LoopConfig.from_mapping({"min_inlier_ratio": 2.0}, "loop_closure.options")
    assert load_vo_config(None, {"frontend": {"max_lost_frames": 0}}).frontend.max_lost_frames == 0


def test_untouched_sections_keep_their_defaults():
    cfg = load_vo_config(None, {"frontend": {"recent_keyframes": 3}})
    assert cfg.frontend.recent_keyframes == 3 and cfg.two_view == VOConfig().two_view


def test_ranges_reject_without_constructing_nan_from_yaml(tmp_path):
    p = tmp_path / "vo.yaml"
    p.write_text("frontend:\n  depth_max: .nan\n")
    with pytest.raises(DmVoError, match="depth_max: nan must be a number, not NaN"):
        load_vo_config(p)
    assert POSITIVE.problem(1e-9) is None and NON_NEGATIVE.problem(-1e-9)


def test_load_config_file_reads_a_section_or_the_whole_file(tmp_path):
    from dm_vo.config_merge import load_config_file

    whole = tmp_path / "dmvo.yaml"
    whole.write_text("frontend: {recent_keyframes: 3}\nrelocalization:\n  top_k: 2\n")
    assert load_config_file(LocalizerConfig(), whole, section="relocalization").top_k == 2
    alone = tmp_path / "reloc.yaml"
    alone.write_text("top_k: 4\n")
    assert load_config_file(LocalizerConfig(), alone, section="relocalization").top_k == 4
    assert load_config_file(LocalizerConfig(), None) == LocalizerConfig()
    with pytest.raises(DmVoError, match=r"reloc.yaml: unknown relocalization option\(s\) topk"):
        alone.write_text("topk: 4\n")
        load_config_file(LocalizerConfig(), alone, what="relocalization option")
    with pytest.raises(DmVoError, match="no such config file; check the path"):
        load_config_file(LocalizerConfig(), tmp_path / "nope.yaml")
    (tmp_path / "bin.yaml").write_bytes(b"\xff\xfe\x00")
    with pytest.raises(DmVoError, match="not a text file"):
        load_config_file(LocalizerConfig(), tmp_path / "bin.yaml")
