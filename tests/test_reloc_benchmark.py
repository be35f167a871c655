"""Benchmark accounting: a localized answer without ground truth is wrong; precision and recall per set."""

from __future__ import annotations

import numpy as np

from dm_vo.reloc.benchmark import Answer, Query, answer, query_sets, summarize
from dm_vo.reloc.localizer import LocalizationResult
from dm_vo.types import Frame, Intrinsics


def _a(set_name, localized, correct, has_gt, conf=0.9):
    return Answer(set_name, localized, correct, correct, has_gt, conf, 0.01 if correct else None, 0.1 if correct else None, "", 0.1)


def test_summarize_counts_wrong_answers_and_recall():
    answers = [_a("held-out", True, True, True), _a("held-out", False, False, True),
               _a("mirrored keyframe", True, False, False, conf=0.4), _a("noise", False, False, False)]
    s = summarize(answers)
    ho, mk, al = s["sets"]["held-out"], s["sets"]["mirrored keyframe"], s["sets"]["all"]
    assert (ho["localized"], ho["correct"], ho["wrong"], ho["precision"], ho["recall"]) == (1, 1, 0, 1.0, 0.5)
    assert (mk["localized"], mk["wrong"], mk["precision"], mk["recall"]) == (1, 1, 0.0, None)
    assert (al["localized"], al["wrong"], al["precision"]) == (2, 1, 0.5)
    bins = {tuple(b["confidence"]): b for b in s["confidence_bins"]}
    assert bins[(0.3, 0.5)]["precision"] == 0.0 and bins[(0.8, 1.0)]["precision"] == 1.0


def test_query_sets_and_answer_scoring():
    K = Intrinsics(100.0, 100.0, 49.5, 39.5, 100, 80)
    img = (np.random.default_rng(0).random((80, 100, 3)) * 255).astype(np.uint8)
    frames = [Frame(index=i, timestamp=float(i), image=img, intrinsics=K, gt_pose=np.eye(4)) for i in range(4)]
    qs = query_sets(frames, frames, [("other", img)])
    sets = {q.set for q in qs}
    assert {"held-out", "mirrored keyframe", "mirrored query", "focal x3.5", "focal x1.5", "other scene", "noise"} == sets
    assert all(q.gt_pose is None for q in qs if q.set in ("mirrored keyframe", "mirrored query", "other scene", "noise"))
    focal = next(q for q in qs if q.set == "focal x3.5")
    assert focal.intrinsics.fx == 350.0 and np.array_equal(next(q for q in qs if q.set == "mirrored query").image, img[:, ::-1])

    class Fixed:  # a localizer that always answers the identity pose shifted by 0.3 m
        def localize(self, image, intrinsics):
            T = np.eye(4)
            T[0, 3] = 0.3
            return LocalizationResult(True, "ok", pose=T, confidence=0.9)

    far = answer(Fixed(), Query("q", "held-out", img, K, np.eye(4)))
    assert far.localized and not far.correct and abs(far.t_err - 0.3) < 1e-12
    near = answer(Fixed(), Query("q", "held-out", img, K, Fixed().localize(None, None).pose))
    assert near.correct and near.fine
    assert not answer(Fixed(), Query("m", "mirrored keyframe", img, K, None)).correct


def test_synthetic_protocol_answers_every_query_with_every_config(tmp_path):
    import dataclasses

    from dm_vo.matchers import create_matcher
    from dm_vo.reloc.benchmark import synthetic_protocol
    from dm_vo.reloc.localizer import LocalizerConfig

    after = dataclasses.replace(LocalizerConfig(), matcher="sift")
    configs = {"before": dataclasses.replace(after, verify=False), "after": after}
    counts: list[int] = []
    out = synthetic_protocol([0], 6, (160, 120), False, create_matcher("sift"), configs, tmp_path, counts.append)
    assert list(out) == ["synthetic rgbd", "synthetic mono"]
    added = [n for n in counts if n]
    assert len(added) == 2 and counts.count(0) == sum(added)  # one 0 per query answered, after its count
    for per_cfg in out.values():
        assert set(per_cfg) == {"before", "after"} and len(per_cfg["before"]) == len(per_cfg["after"]) == added[0]
        held = [a for a in per_cfg["after"] if a.set == "held-out"]
        assert len(held) == 3 and all(a.has_gt for a in held)
        assert not any(a.localized for a in per_cfg["after"] if a.set == "noise")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["synth-0-mono.db", "synth-0-rgbd.db"]
