"""dm_vo.matchers.auto: the automatic matcher choice, with the hardware and validation checks monkeypatched."""

from __future__ import annotations

import pytest
import torch

import dm_vo.matchers.auto as auto
import matcher.api as api
from dm_vo.errors import DmVoError
from dm_vo.matchers import create_matcher
from matcher.weights import default_preset, read_manifest


@pytest.fixture
def validated(monkeypatch):
    sha = read_manifest()[default_preset()]["sha256"]
    monkeypatch.setattr(auto, "VO_VALIDATED_WEIGHTS", frozenset({sha}))
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)


def test_unvalidated_weights_keep_sift_whatever_the_hardware(monkeypatch):
    monkeypatch.setattr(auto, "VO_VALIDATED_WEIGHTS", frozenset())
    monkeypatch.setattr(auto, "deepmatcher_hardware", lambda: pytest.fail("hardware probed needlessly"))
    c = auto.choose_matcher("auto")
    assert c.name == "sift" and c.requested == "auto" and "not yet as accurate as SIFT" in c.reason
    assert c.line().startswith("matcher: sift (auto: DeepMatcher weights ") and "docs/vo.md" in c.line()
    assert auto.choose_matcher(None).name == "sift"


def test_bf16_cpu_gets_deepmatcher(validated, monkeypatch):
    monkeypatch.setattr(auto, "cpu_bf16_units", lambda: ["AMX", "AVX512-BF16"])
    monkeypatch.setattr(api, "bf16_faster_on_cpu", lambda: True)
    c = auto.choose_matcher("auto")
    assert c.name == "deepmatcher" and c.options == {} and "AMX/AVX512-BF16" in c.reason
    assert c.to_json() == {"requested": "auto", "matcher": "deepmatcher", "reason": c.reason, "options": {}}


def test_cpu_without_bf16_units_or_with_slow_bf16_gets_sift(validated, monkeypatch):
    monkeypatch.setattr(auto, "cpu_bf16_units", lambda: [])
    monkeypatch.setattr(api, "bf16_faster_on_cpu", lambda: pytest.fail("no units: nothing to measure"))
    c = auto.choose_matcher("auto")
    assert c.name == "sift" and "no bf16 matrix units" in c.reason and "slow" in c.reason
    monkeypatch.setattr(auto, "cpu_bf16_units", lambda: ["AVX512-BF16"])
    monkeypatch.setattr(api, "bf16_faster_on_cpu", lambda: False)
    c = auto.choose_matcher("auto")
    assert c.name == "sift" and "not measured faster" in c.reason


def test_gpu_gets_deepmatcher_on_cuda(validated, monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "get_device_name", lambda i=0: "Test GPU")
    c = auto.choose_matcher("auto")
    assert c.name == "deepmatcher" and c.options == {"device": "cuda"} and "CUDA GPU Test GPU" in c.reason


def test_named_matchers_pass_through_and_unknown_names_fail():
    c = auto.choose_matcher("orb")
    assert (c.name, c.requested, c.reason) == ("orb", "orb", "asked for") and c.line() == "matcher: orb (asked for)"
    with pytest.raises(DmVoError, match="unknown matcher 'nope'.*auto"):
        auto.choose_matcher("nope")


def test_create_matcher_auto_carries_the_choice(monkeypatch):
    monkeypatch.setattr(auto, "VO_VALIDATED_WEIGHTS", frozenset())
    m = create_matcher("auto", contrast_threshold=0.02)  # options go to the matcher chosen
    assert m.name == "sift" and m.choice.requested == "auto" and m.choice.name == "sift"


def test_cpu_bf16_units_reads_torch(monkeypatch):
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: True, raising=False)
    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: False, raising=False)
    assert auto.cpu_bf16_units() == ["AMX"]
