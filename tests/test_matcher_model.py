"""DeepMatcher network: shapes at several sizes (A != B, K = 0), exact parameter counts and MAC budgets."""

from __future__ import annotations

import pytest
import torch
from torch.utils.flop_counter import FlopCounterMode

from matcher.config import load_preset
from matcher.model import DeepMatcher, count_parameters

TINY = dict(stem_dim=8, backbone_widths=[8, 16, 32], coarse_dim=32, fine_dim=16, num_units=1, fine_units=1,
            fine_head_dim=32)


def tiny(**kw) -> DeepMatcher:
    torch.manual_seed(0)
    return DeepMatcher(load_preset("deepmatcher-cpu", {**TINY, **kw})).eval()


@pytest.mark.parametrize("hw0,hw1", [((64, 96), (64, 96)), ((64, 96), (48, 80)), ((40, 40), (72, 56))])
def test_coarse_shapes(hw0, hw1):
    m = tiny()
    with torch.inference_mode():
        c = m.forward_coarse(torch.rand(2, 1, *hw0), torch.rand(2, 1, *hw1))
    n0, n1 = hw0[0] // 8 * (hw0[1] // 8), hw1[0] // 8 * (hw1[1] // 8)
    assert c["feat_c0"].shape == (2, n0, 32) and c["feat_c1"].shape == (2, n1, 32)
    assert c["feat_f0"].shape == (2, 16, hw0[0] // 2, hw0[1] // 2)
    assert c["feat_f1"].shape == (2, 16, hw1[0] // 2, hw1[1] // 2)
    assert c["conf_matrix"].shape == (2, n0, n1) and c["conf_matrix"].dtype == torch.float32
    assert c["hw0_c"] == (hw0[0] // 8, hw0[1] // 8) and c["hw1_i"] == hw1
    assert torch.all(c["conf_matrix"] >= 0) and torch.all(c["conf_matrix"] <= 1)


def test_fine_shapes_and_forward_with_matches():
    m = tiny(match_threshold=0.0, confidence_threshold=0.0)
    with torch.inference_mode():
        c = m.forward_coarse(torch.rand(1, 1, 64, 96), torch.rand(1, 1, 48, 80))
        b, i, j = m.select_matches(c["conf_matrix"])
        assert len(b) > 0
        f = m.forward_fine(c, b, i, j)
        out = m(torch.rand(1, 1, 64, 96), torch.rand(1, 1, 48, 80))
    k = len(b)
    assert f["confidence_logits"].shape == (k,) and f["confidence"].shape == (k,) and f["offset"].shape == (k, 2)
    assert torch.allclose(f["confidence"], torch.sigmoid(f["confidence_logits"]))
    kk = len(out["kpts0"])
    assert kk > 0
    for key, shape in [("kpts0", (kk, 2)), ("kpts1", (kk, 2)), ("mconf", (kk,)), ("confidence", (kk,)), ("score", (kk,))]:
        assert out[key].shape == shape
    assert torch.allclose(out["score"], out["mconf"] * out["confidence"])


def test_zero_matches():
    m = tiny(match_threshold=1.0)  # G <= 1, so nothing passes G > 1
    with torch.inference_mode():
        out = m(torch.rand(1, 1, 32, 48), torch.rand(1, 1, 40, 32))
        c = m.forward_coarse(torch.rand(1, 1, 32, 48), torch.rand(1, 1, 40, 32))
        empty = torch.zeros(0, dtype=torch.long)
        f = m.forward_fine(c, empty, empty, empty)
    assert out["kpts0"].shape == (0, 2) and out["kpts1"].shape == (0, 2) and out["confidence"].shape == (0,)
    assert f["offset"].shape == (0, 2) and f["confidence"].shape == (0,)


def test_training_graph_backward():
    m = tiny().train()
    c = m.forward_coarse(torch.rand(2, 1, 32, 32), torch.rand(2, 1, 32, 32))
    b, i, j = (torch.tensor([0, 1]), torch.tensor([3, 5]), torch.tensor([2, 0]))
    f = m.forward_fine(c, b, i, j)
    (c["conf_matrix"].log().mean() + f["offset"].sum() + f["confidence_logits"].sum()).backward()
    assert m.coarse_stack.cross_layers[0].q_proj.weight.grad is not None
    assert m.backbone.stem[0].weight.grad.abs().sum() > 0


def test_bad_input_shape():
    from matcher.errors import MatcherError

    with pytest.raises(MatcherError):
        tiny().forward_coarse(torch.rand(1, 1, 30, 32), torch.rand(1, 1, 32, 32))


def _breakdown(name: str) -> dict[str, int]:
    m = DeepMatcher(load_preset(name))
    return {
        "total": count_parameters(m),
        "backbone": count_parameters(m.backbone),
        "ftm": count_parameters(m.ftm),
        "coarse_layer": count_parameters(m.coarse_stack.self_layers[0]),
        "fine_layer": count_parameters(m.fine_stack.cross_layers[0]),
        "fine_head": count_parameters(m.fine_head),
        "coarse_stack": count_parameters(m.coarse_stack),
    }


def test_paper_parameter_counts():
    d = _breakdown("deepmatcher")
    assert d["total"] == 10_945_859
    assert d["backbone"] == 3_032_352 and d["ftm"] == 53_952 and d["fine_head"] == 148_803
    assert d["coarse_layer"] == 592_898 and d["fine_layer"] == 148_994 and d["coarse_stack"] == 7_114_776
    dl = _breakdown("deepmatcher-l")
    assert dl["total"] == 15_689_043 and dl["coarse_stack"] == 11_857_960
    # within 2% of the paper's 10.96 M / 15.51 M
    assert abs(d["total"] / 10.96e6 - 1) < 0.02 and abs(dl["total"] / 15.51e6 - 1) < 0.02


def _coarse_macs(name: str, hw=(480, 640)) -> float:
    m = DeepMatcher(load_preset(name)).eval().to("meta")  # shapes only: MACs without the arithmetic
    x = torch.empty(1, 1, *hw, device="meta")
    with FlopCounterMode(display=False) as fc:
        m.forward_coarse(x, x)
    return fc.get_total_flops() / 2


def test_paper_macs_at_k0():
    assert _coarse_macs("deepmatcher") / 1e9 == pytest.approx(222.33, abs=0.01)
    assert _coarse_macs("deepmatcher-l") / 1e9 == pytest.approx(267.68, abs=0.01)


def test_fine_macs_per_match():
    m = DeepMatcher(load_preset("deepmatcher")).eval().to("meta")
    x = torch.empty(1, 1, 64, 64, device="meta")
    c = m.forward_coarse(x, x)
    per = []
    for k in (10, 20):
        ids = torch.zeros(k, dtype=torch.long, device="meta")
        with FlopCounterMode(display=False) as fc:
            m.forward_fine(c, ids, ids, ids)
        per.append(fc.get_total_flops() / 2)
    assert (per[1] - per[0]) / 10 / 1e6 == pytest.approx(31.49, abs=0.01)


def test_cpu_preset_budget():
    """The CPU preset stays at or below the measured CPU-trainable reference (3.80 M params, 23.59 G MACs here)."""
    d = _breakdown("deepmatcher-cpu")
    assert d["total"] <= 3_801_431
    assert _coarse_macs("deepmatcher-cpu", (240, 320)) <= 23.59e9


def _coarse_matches(m: DeepMatcher, x0: torch.Tensor, x1: torch.Tensor):
    c = m.forward_coarse(x0, x1)
    b, i, j = m.select_matches(c["conf_matrix"])
    assert len(b) >= 3
    return c, b, i, j


def test_one_fine_pass_is_the_papers_fmm():
    from matcher.geometry import token_centers

    m = tiny(match_threshold=0.0, confidence_threshold=0.0)
    torch.manual_seed(1)
    with torch.inference_mode():
        c, b, i, j = _coarse_matches(m, torch.rand(1, 1, 64, 96), torch.rand(1, 1, 48, 80))
        f = m.forward_fine(c, b, i, j)
        r = m.refine(c, b, i, j)
    assert torch.equal(r["kpts0"], token_centers(c["hw0_c"])[i])
    assert torch.allclose(r["kpts1"], token_centers(c["hw1_c"])[j] + 4.0 * f["offset"])
    assert torch.equal(r["confidence"], f["confidence"])


def test_a_second_pass_adds_the_residual_of_the_recentred_window():
    from matcher.geometry import token_centers

    m = tiny(match_threshold=0.0, confidence_threshold=0.0, fine_passes=2)
    torch.manual_seed(1)
    with torch.inference_mode():
        c, b, i, j = _coarse_matches(m, torch.rand(1, 1, 64, 96), torch.rand(1, 1, 48, 80))
        k1 = token_centers(c["hw1_c"])[j] + 4.0 * m.forward_fine(c, b, i, j)["offset"]
        k2 = k1 + 4.0 * m.forward_fine(c, b, i, j, centers1=k1)["offset"]
        r = m.refine(c, b, i, j)
    assert torch.allclose(r["kpts1"], k2, atol=1e-5) and not torch.allclose(k2, k1)


@pytest.mark.parametrize("passes", [1, 2])
def test_symmetric_refinement_gives_the_same_correspondences_with_the_images_swapped(passes):
    torch.manual_seed(2)
    x0, x1 = torch.rand(1, 1, 64, 96), torch.rand(1, 1, 64, 96)

    def both(**kw):
        m = tiny(match_threshold=0.0, confidence_threshold=0.0, fine_passes=passes, **kw)
        with torch.inference_mode():
            a, s = m(x0, x1), m(x1, x0)
        oa = torch.argsort(a["i_ids"] * 10_000 + a["j_ids"])
        os_ = torch.argsort(s["j_ids"] * 10_000 + s["i_ids"])
        assert torch.equal(a["i_ids"][oa], s["j_ids"][os_])  # the same coarse matches either way
        return (a["kpts0"][oa], a["kpts1"][oa]), (s["kpts1"][os_], s["kpts0"][os_])

    (p0, p1), (q0, q1) = both(symmetric_fine=True)
    assert torch.allclose(p0, q0, atol=1e-4) and torch.allclose(p1, q1, atol=1e-4)
    (p0, p1), (q0, q1) = both(symmetric_fine=False)  # one-way: image 0 keeps the token centres
    assert not torch.allclose(p0, q0, atol=1e-2)


def test_fine_passes_must_be_a_positive_integer():
    from matcher.errors import MatcherError

    with pytest.raises(MatcherError, match="fine_passes"):
        load_preset("deepmatcher-cpu", {"fine_passes": 0})
