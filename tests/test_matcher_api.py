"""Inference API: match == extract + match_features, equals the network forward, resize geometry, inputs, warnings."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch

from matcher import MatcherError, load_model
from matcher.api import MatcherModel, to_gray, working_size
from matcher.config import load_preset
from matcher.geometry import rescale_points, token_centers
from matcher.model import DeepMatcher

TINY = dict(stem_dim=8, backbone_widths=[8, 16, 32], coarse_dim=32, fine_dim=16, num_units=1, fine_units=1,
            fine_head_dim=32, match_threshold=0.0, confidence_threshold=0.0, resolution=[96, 64])


def tiny_model(**kw) -> MatcherModel:
    torch.manual_seed(0)
    return MatcherModel(DeepMatcher(load_preset("deepmatcher-cpu", {**TINY, **kw})), precision="fp32")


def images(seed=0):
    rng = np.random.default_rng(seed)
    a = rng.integers(0, 256, (120, 180, 3), dtype=np.uint8)
    b = rng.integers(0, 256, (90, 150), dtype=np.uint8)
    return a, b


def test_match_equals_extract_plus_match_features():
    m = tiny_model()
    a, b = images()
    out = m.match(a, b)
    out2 = m.match_features(m.extract(a), m.extract(b))
    assert len(out["kpts0"]) > 0
    for k in out:
        assert np.array_equal(out[k], out2[k]), k
    assert out["kpts0"].dtype == np.float32 and out["confidence"].shape == (len(out["kpts0"]),)
    assert np.all(out["confidence"] > 0) and np.all(out["confidence"] <= 1)


def test_match_equals_network_forward_on_same_tensors():
    m = tiny_model()
    a, b = images(1)
    t0, _, s0 = m.preprocess(a)
    t1, _, s1 = m.preprocess(b)
    with torch.inference_mode():
        ref = m.net(t0, t1)
    out = m.match(a, b)
    assert np.allclose(out["kpts0"], rescale_points(ref["kpts0"].numpy(), s0), atol=1e-4)
    assert np.allclose(out["kpts1"], rescale_points(ref["kpts1"].numpy(), s1), atol=1e-4)
    assert np.allclose(out["confidence"], ref["score"].numpy(), atol=1e-6)


def test_keypoints_are_in_original_pixels():
    m = tiny_model()
    a, b = images(2)  # 180x120 -> 96x64 (sx = 1.875, sy = 1.875); 150x90 -> 96x56
    assert working_size(180, 120, (96, 64)) == (96, 64)
    assert working_size(150, 90, (96, 64)) == (96, 56)
    assert working_size(90, 150, (96, 64)) == (56, 96)  # portrait: the box turns to (64, 96), aspect kept
    f0, f1 = m.extract(a), m.extract(b)
    assert f0.hw_i == (64, 96) and f1.hw_i == (56, 96) and f0.image_size == (180, 120)
    out = m.match_features(f0, f1)
    lattice = rescale_points(token_centers(f0.hw_c).numpy(), f0.scale)
    d = np.abs(out["kpts0"][:, None, :] - lattice[None]).sum(-1).min(1)
    assert np.all(d < 1e-4)  # every kpt0 is a token centre mapped back with p_orig = (p + 0.5) s - 0.5
    assert np.all(out["kpts0"] >= 0) and np.all(out["kpts0"][:, 0] < 180) and np.all(out["kpts0"][:, 1] < 120)


def test_gray_bgr_equivalence_and_bad_inputs():
    m = tiny_model()
    a, _ = images(3)
    gray = to_gray(a)
    assert np.array_equal(m.match(a, a)["kpts1"], m.match(gray, gray)["kpts1"])
    with pytest.raises(MatcherError):
        m.extract(a.astype(np.float32))
    with pytest.raises(MatcherError):
        m.extract(np.zeros((4, 4), np.uint8))
    with pytest.raises(MatcherError):
        m.extract(np.zeros((10, 10, 2), np.uint8))


def test_zero_matches_numpy_output():
    m = tiny_model(match_threshold=1.0)
    a, b = images(4)
    out = m.match(a, b)
    assert out["kpts0"].shape == (0, 2) and out["kpts1"].shape == (0, 2) and out["confidence"].shape == (0,)


def test_bf16_autocast_runs_and_fp16_refused_on_cpu():
    torch.manual_seed(0)
    net = DeepMatcher(load_preset("deepmatcher-cpu", TINY))
    m = MatcherModel(net, precision="bf16")
    a, b = images(5)
    out = m.match(a, b)
    assert out["kpts0"].dtype == np.float32 and np.isfinite(out["kpts1"]).all()
    with pytest.raises(MatcherError):
        MatcherModel(net, precision="fp16")


def test_load_model_default_warns_random(monkeypatch):
    import matcher.api as api

    monkeypatch.setattr(api, "shipped_weights", lambda preset: None)
    with pytest.warns(UserWarning, match="RANDOM"):
        m = load_model("deepmatcher-cpu", precision="fp32")
    assert m.trained is False and m.preset == "deepmatcher-cpu"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert load_model("deepmatcher-cpu", weights=None, precision="fp32").trained is False


def test_load_model_errors():
    with pytest.raises(MatcherError, match="unknown matcher preset"):
        load_model("nope", weights=None)
    with pytest.raises(MatcherError, match="unknown key"):
        load_model("deepmatcher-cpu", weights=None, overrides={"bogus": 1})
    with pytest.raises(MatcherError, match="precision"):
        load_model("deepmatcher-cpu", weights=None, precision="int8")


def test_long_side_rule_keeps_the_aspect_and_never_upsamples():
    box = (320, 240)  # ignored when a long side is given
    assert working_size(640, 480, box, 640) == (640, 480)
    assert working_size(960, 540, box, 640) == (640, 360)  # the landscape video
    assert working_size(540, 960, box, 640) == (360, 640)  # portrait keeps portrait
    assert working_size(1296, 968, box, 640) == (640, 480)  # ScanNet colour: 478 rounds to the stride
    assert working_size(320, 240, box, 640) == (320, 240)  # smaller frames are not upsampled
    assert working_size(330, 250, box, 640) == (328, 248)  # ... only rounded to multiples of 8
    assert working_size(640, 480, box, 0) == (320, 240)  # 0: the box, as before


def test_input_scale_resizes_the_input_of_either_rule():
    box = (320, 240)
    assert working_size(640, 480, box, 640, 1.3) == (832, 624)  # upsampled only by the explicit factor
    assert working_size(1296, 968, box, 640, 1.3) == (832, 624)  # long side first, then the factor
    assert working_size(320, 240, box, 640, 2.0) == (640, 480)
    assert working_size(640, 480, box, 0, 0.5) == (160, 120)  # the box, then the factor
    assert working_size(30, 20, box, 640, 0.25) == (8, 8)  # never below one stride


def test_input_scale_in_the_model_and_its_bounds():
    m = tiny_model(input_scale=1.5)  # the tiny box 96x64, then x1.5
    a, b = images(4)
    assert m.input_size(180, 120) == (144, 96)
    f0 = m.extract(a)
    assert f0.hw_i == (96, 144) and f0.image_size == (180, 120)
    out = m.match_features(f0, m.extract(b))
    assert np.all(out["kpts0"][:, 0] < 180) and np.all(out["kpts0"][:, 1] < 120)  # back in the image's pixels
    for bad in (0.0, 8.0):
        with pytest.raises(MatcherError, match="input_scale"):
            load_preset("deepmatcher-cpu", {"input_scale": bad})


def test_input_long_side_in_the_model_and_resolution_override(tmp_path):
    m = tiny_model(input_long_side=64)
    a, b = images(4)  # 180x120 -> 64x40 (long side 64, aspect kept); 150x90 -> 64x40 (38.4 -> 40)
    assert m.input_size(180, 120) == (64, 40) and m.input_size(90, 150) == (40, 64)
    f0 = m.extract(a)
    assert f0.hw_i == (40, 64) and f0.image_size == (180, 120)
    out = m.match_features(f0, m.extract(b))
    assert np.all(out["kpts0"][:, 0] < 180) and np.all(out["kpts0"][:, 1] < 120)
    with pytest.raises(MatcherError, match="input_long_side"):
        load_preset("deepmatcher-cpu", {"input_long_side": 100})
    # Weights that carry the long-side rule: an explicit resolution box replaces it.
    from matcher.checkpoint import save_checkpoint

    torch.manual_seed(0)
    ckpt = save_checkpoint(tmp_path / "t.pt", DeepMatcher(load_preset("deepmatcher-cpu", {**TINY, "input_long_side": 64})))
    assert load_model(weights=ckpt, precision="fp32").input_size(180, 120) == (64, 40)
    boxed = load_model(weights=ckpt, precision="fp32", overrides={"resolution": [96, 64]})
    assert boxed.config.input_long_side == 0 and boxed.input_size(180, 120) == (96, 64)


def test_shipped_weights_follow_the_frames():
    from matcher.weights import default_preset, shipped_inference

    assert shipped_inference(default_preset())["input_long_side"] == 640  # the size the weights were validated at
    m = load_model(precision="fp32")
    assert m.input_size(640, 480) == (640, 480) and m.input_size(960, 540) == (640, 360)
    assert m.input_size(320, 240) == (320, 240)
    assert load_model(precision="fp32", overrides={"resolution": [320, 240]}).input_size(640, 480) == (320, 240)


def test_match_count_padding_leaves_the_matches_unchanged(monkeypatch):
    import matcher.model as model_mod

    m = tiny_model(fine_passes=2, symmetric_fine=True)
    a, b = images(5)
    padded = m.match(a, b)
    assert len(padded["kpts0"]) % model_mod.FINE_BUCKET  # the padding path really ran
    monkeypatch.setattr(model_mod, "FINE_BUCKET", 1)
    plain = m.match(a, b)
    for k in plain:
        assert np.allclose(padded[k], plain[k], atol=1e-5), k
