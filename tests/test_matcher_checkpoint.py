"""Checkpoint format: round trip (fp16), training-checkpoint wrapper, wrong preset, corrupt files, manifest."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from matcher import MatcherError, load_model
from matcher.checkpoint import FORMAT, FORMAT_VERSION, checkpoint_dict, load_checkpoint, save_checkpoint
from matcher.config import load_preset
from matcher.model import DeepMatcher
from matcher.weights import (read_manifest, register_weights, shipped_inference, shipped_inference_for_file,
                             shipped_weights)

SMALL = dict(stem_dim=8, backbone_widths=[8, 16, 32], coarse_dim=32, fine_dim=16, num_units=1, fine_units=1,
             fine_head_dim=32, resolution=[96, 64])


def small_net(name="deepmatcher-cpu") -> DeepMatcher:
    torch.manual_seed(0)
    return DeepMatcher(load_preset(name, SMALL))


def test_round_trip(tmp_path):
    net = small_net()
    path = save_checkpoint(tmp_path / "m.pt", net, meta={"steps": 12, "data": "synthetic"})
    ck = load_checkpoint(path)
    assert ck["format"] == FORMAT and ck["format_version"] == FORMAT_VERSION and ck["preset"] == "deepmatcher-cpu"
    assert ck["meta"]["steps"] == 12 and ck["state_dict"]["ftm.branches.0.0.weight"].dtype == torch.float16
    m = load_model("deepmatcher-cpu", weights=path, precision="fp32")
    assert m.trained and m.meta["steps"] == 12
    for k, v in net.state_dict().items():
        got = m.net.state_dict()[k]
        if v.is_floating_point():
            assert torch.equal(got, v.half().float()), k
        else:
            assert torch.equal(got, v), k
    full = save_checkpoint(tmp_path / "f.pt", net, half=False)
    m2 = load_model(weights=full, precision="fp32")  # preset taken from the checkpoint
    assert all(torch.equal(m2.net.state_dict()[k], v) for k, v in net.state_dict().items())
    assert not list(tmp_path.glob(".*.tmp"))  # atomic write left no temporary file


def test_training_checkpoint_with_model_subdict(tmp_path):
    net = small_net()
    torch.save({"model": checkpoint_dict(net), "optimizer": {"state": {}}, "step": 5}, tmp_path / "train.pt")
    assert load_model("deepmatcher-cpu", weights=tmp_path / "train.pt", precision="fp32").trained


def test_wrong_preset_is_an_error(tmp_path):
    path = save_checkpoint(tmp_path / "m.pt", small_net())
    with pytest.raises(MatcherError, match="preset 'deepmatcher-cpu', not 'deepmatcher'"):
        load_model("deepmatcher", weights=path)


def test_corrupt_and_foreign_files(tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"\x00garbage" * 100)
    with pytest.raises(MatcherError, match="not a readable torch checkpoint"):
        load_checkpoint(bad)
    with pytest.raises(MatcherError, match="not found"):
        load_checkpoint(tmp_path / "missing.pt")
    torch.save({"weights": torch.zeros(3)}, tmp_path / "other.pt")
    with pytest.raises(MatcherError, match="missing"):
        load_checkpoint(tmp_path / "other.pt")
    # a pickled arbitrary object is refused by weights_only=True
    torch.save({"format": FORMAT, "x": np.dtype("float32").type}, tmp_path / "pickle.pt")
    with pytest.raises(MatcherError):
        load_checkpoint(tmp_path / "pickle.pt")


def test_missing_key_and_shape_mismatch(tmp_path):
    ck = checkpoint_dict(small_net())
    del ck["state_dict"]["fine_head.conf.bias"]
    torch.save(ck, tmp_path / "a.pt")
    with pytest.raises(MatcherError, match="missing 1 key"):
        load_model("deepmatcher-cpu", weights=tmp_path / "a.pt")
    ck = checkpoint_dict(small_net())
    ck["state_dict"]["fine_head.conf.bias"] = torch.zeros(3)
    torch.save(ck, tmp_path / "b.pt")
    with pytest.raises(MatcherError, match="shape"):
        load_model("deepmatcher-cpu", weights=tmp_path / "b.pt")


def test_manifest_lookup_and_sha_check(tmp_path):
    manifest = tmp_path / "manifest.json"
    save_checkpoint(tmp_path / "cpu.pt", small_net())
    register_weights("deepmatcher-cpu", tmp_path / "cpu.pt", make_default=True, path=manifest)
    data = read_manifest(manifest)
    assert data["default_preset"] == "deepmatcher-cpu" and len(data["deepmatcher-cpu"]["sha256"]) == 64
    assert shipped_weights("deepmatcher-cpu", manifest) == tmp_path / "cpu.pt"
    assert shipped_weights("deepmatcher", manifest) is None
    (tmp_path / "cpu.pt").write_bytes((tmp_path / "cpu.pt").read_bytes() + b"x")
    with pytest.raises(MatcherError, match="sha256"):
        shipped_weights("deepmatcher-cpu", manifest)


def test_manifest_inference_settings(tmp_path):
    manifest = tmp_path / "manifest.json"
    save_checkpoint(tmp_path / "cpu.pt", small_net())
    register_weights("deepmatcher-cpu", tmp_path / "cpu.pt", path=manifest, inference={"fine_passes": 2})
    assert shipped_inference("deepmatcher-cpu", manifest) == {"fine_passes": 2}
    assert shipped_inference("deepmatcher", manifest) == {}
    register_weights("deepmatcher-cpu", tmp_path / "cpu.pt", path=manifest)  # a new file drops old settings
    assert shipped_inference("deepmatcher-cpu", manifest) == {}
    data = read_manifest(manifest)
    data["deepmatcher-cpu"]["inference"] = [2]
    manifest.write_text(json.dumps(data))
    with pytest.raises(MatcherError, match="'inference' must be an object"):
        shipped_inference("deepmatcher-cpu", manifest)


def test_a_copy_of_shipped_weights_is_recognised_by_its_content(tmp_path):
    manifest = tmp_path / "weights" / "manifest.json"
    manifest.parent.mkdir()
    save_checkpoint(manifest.parent / "cpu.pt", small_net())
    register_weights("deepmatcher-cpu", manifest.parent / "cpu.pt", path=manifest, inference={"fine_passes": 2})
    copy = tmp_path / "elsewhere.pt"
    copy.write_bytes((manifest.parent / "cpu.pt").read_bytes())
    assert shipped_inference_for_file(copy, manifest) == ("deepmatcher-cpu", {"fine_passes": 2})
    other = save_checkpoint(tmp_path / "candidate.pt", small_net())
    assert shipped_inference_for_file(other, manifest) is None
    assert shipped_inference_for_file(tmp_path / "missing.pt", manifest) is None


def test_shipped_weights_load_with_the_manifests_inference_settings_under_the_callers():
    inference = shipped_inference("deepmatcher-cpu")
    # docs/model_card.md, session 7; input_long_side: the size the weights were validated at (docs/vo.md, issue #18)
    assert inference == {"fine_passes": 2, "symmetric_fine": True, "input_long_side": 640}
    m = load_model("deepmatcher-cpu", precision="fp32")
    assert (m.net.config.fine_passes, m.net.config.symmetric_fine) == (2, True)
    m = load_model("deepmatcher-cpu", precision="fp32", overrides={"fine_passes": 1})
    assert (m.net.config.fine_passes, m.net.config.symmetric_fine) == (1, True)


def test_shipped_manifest_is_valid():
    data = read_manifest()
    assert isinstance(data, dict)
    for preset, entry in data.items():
        if preset != "default_preset":
            assert shipped_weights(preset) is not None
    json.dumps(data)
