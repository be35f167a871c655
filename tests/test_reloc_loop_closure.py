"""RetrievalLoopDetector on a synthetic loop: proposes the revisit with the right relative pose, never recent or
unrelated keyframes, with the caller's descriptor (not recomputed); monocular keyframes work through registered
sparse points."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from dm_vo.geometry.transforms import invert_pose, rotation_angle_deg
from dm_vo.geometry.triangulate import triangulate_pair
from dm_vo.matchers import create_matcher
from dm_vo.reloc import loop_closure
from dm_vo.reloc.descriptor import global_descriptor
from dm_vo.reloc.loop_closure import LoopConfig, RetrievalLoopDetector


@pytest.fixture(scope="module")
def loop():
    from dm_vo.synth.generate import generate_sequence

    frames = generate_sequence(36, size=(320, 240), seed=1, textures="procedural", fps=3, loop=True, clean=True)
    other = generate_sequence(3, size=(320, 240), seed=42, textures="procedural", clean=True)
    return frames, other, create_matcher("sift")


def _check(c, frames):
    gt = invert_pose(frames[c.kf_i].gt_pose) @ frames[c.kf_j].gt_pose
    E = invert_pose(c.T_ij) @ gt
    assert np.linalg.norm(E[:3, 3]) < 0.03 and rotation_angle_deg(E[:3, :3]) < 1.0, (c.kf_i, c.kf_j)
    assert c.inliers >= 40 and 0 < c.sigma_rot <= 0.01 and 0 < c.sigma_trans <= 0.03


def test_loop_is_found_with_the_right_relative_pose(loop, monkeypatch):
    frames, _, matcher = loop
    det = RetrievalLoopDetector(matcher, LoopConfig(skip_recent=8))
    descriptors = [global_descriptor(f.image) for f in frames]  # as the VO frontend's retrieval index has them

    def recomputed(image):
        raise AssertionError("the keyframe's descriptor was computed again")

    monkeypatch.setattr(loop_closure, "global_descriptor", recomputed)
    found = []
    for f in frames:
        found += det.propose(f.index, f, matcher.extract(f.image), descriptor=descriptors[f.index])
    assert found, det.stats
    for c in found:
        assert c.kf_j - c.kf_i > 8  # never the recent keyframes VO already links
        _check(c, frames)
    assert any(c.kf_i <= 3 and c.kf_j >= len(frames) - 4 for c in found)  # the loop closes at the end


def test_unrelated_and_blank_keyframes_give_nothing(loop):
    frames, other, matcher = loop
    det = RetrievalLoopDetector(matcher, LoopConfig(skip_recent=2))
    for f in frames[:6]:
        det.propose(f.index, f)
    for k, f in enumerate(other):
        assert det.propose(100 + k, f) == []
    blank = dataclasses.replace(frames[0], image=np.zeros_like(frames[0].image))
    assert det.propose(200, blank) == []
    assert len(det) == 6 + len(other) + 1


def test_monocular_keyframes_use_registered_points(loop):
    frames, _, matcher = loop
    mono = [dataclasses.replace(f, depth=None) for f in frames]
    det = RetrievalLoopDetector(matcher, LoopConfig(skip_recent=8))
    feats = {}
    found = []
    for f in mono:
        feats[f.index] = matcher.extract(f.image)
        found += det.propose(f.index, f, feats[f.index])
        if f.index >= 1:  # what the VO backend does: triangulate against the previous keyframe, register the depth
            a, b = f.index - 1, f.index
            m = matcher.match_features(feats[a], feats[b])
            X, ok = triangulate_pair(m.kpts0, m.kpts1, frames[a].gt_pose, frames[b].gt_pose,
                                     f.intrinsics, f.intrinsics, 1.0, 1.0)
            Tcw = invert_pose(frames[a].gt_pose)
            det.add_points(a, m.kpts0[ok], (X[ok] @ Tcw[:3, :3].T + Tcw[:3, 3])[:, 2])
    assert found
    for c in found:
        _check(c, frames)
    with pytest.raises(KeyError):
        det.add_points(999, np.zeros((1, 2)), np.ones(1))


def test_config_rejects_unknown_keys():
    from dm_vo.errors import DmVoError

    assert LoopConfig.from_mapping({"skip_recent": 3}).skip_recent == 3
    with pytest.raises(DmVoError, match="unknown loop-closure option"):
        LoopConfig.from_mapping({"skip": 3})
