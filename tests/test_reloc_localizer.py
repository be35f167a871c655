"""Localizer: held-out synthetic frames localize against RGB-D and monocular maps; bad queries get clear answers."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from dm_vo.errors import DmVoError
from dm_vo.geometry.transforms import invert_pose, rotation_angle_deg
from dm_vo.mapdb import MapReader, MapWriter
from dm_vo.matchers import create_matcher
from dm_vo.reloc.localizer import Localizer, LocalizerConfig
from dm_vo.reloc.mapping import build_map


def _pose_error(T_est, T_gt):
    E = invert_pose(T_est) @ T_gt
    return float(np.linalg.norm(T_est[:3, 3] - T_gt[:3, 3])), rotation_angle_deg(E[:3, :3])


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    from dm_vo.synth.generate import generate_sequence

    frames = generate_sequence(24, size=(320, 240), seed=3, textures="procedural", fps=6, clean=True)
    other = generate_sequence(2, size=(320, 240), seed=99, textures="procedural", clean=True)
    d = tmp_path_factory.mktemp("reloc")
    matcher = create_matcher("sift")
    with MapWriter(d / "rgbd.db") as w:
        build_map(frames[0::2], w, matcher)
    with MapWriter(d / "mono.db") as w:
        stats = build_map([dataclasses.replace(f, depth=None) for f in frames[0::2]], w, matcher)
    assert stats.with_depth == 0 and stats.points > 500
    with MapWriter(d / "empty.db") as w:
        pass
    return {"frames": frames, "other": other, "dir": d, "matcher": matcher}


@pytest.mark.parametrize("kind", ["rgbd", "mono"])
def test_held_out_frames_localize(scene, kind):
    with MapReader(scene["dir"] / f"{kind}.db") as reader:
        loc = Localizer(reader, scene["matcher"])
        queries = scene["frames"][1::2]
        ok = 0
        for f in queries:
            r = loc.localize(f.image, f.intrinsics)
            if not r.localized:
                continue
            ok += 1
            t_err, r_err = _pose_error(r.pose, f.gt_pose)
            assert t_err < 0.05 and r_err < 2.0, (f.name, t_err, r_err)
            assert r.inliers >= loc.cfg.min_inliers and 0 < r.inlier_ratio <= 1 and 0 < r.confidence <= 1
            assert r.keyframe_id is not None and r.candidates and r.reason == "ok"
            np.testing.assert_allclose(r.pose[:3, :3] @ r.pose[:3, :3].T, np.eye(3), atol=1e-9)
        assert ok >= len(queries) - 1


def test_default_intrinsics_come_from_the_map(scene):
    f = scene["frames"][5]
    with MapReader(scene["dir"] / "rgbd.db") as reader:
        r = Localizer(reader, scene["matcher"]).localize(f.image)
    assert r.localized and _pose_error(r.pose, f.gt_pose)[0] < 0.05
    json.dumps(r.to_json())  # serialisable
    assert r.to_json()["pose"] is not None and r.warnings == []


def test_unrelated_query_is_not_localized(scene):
    rng = np.random.default_rng(0)
    noise = (rng.random((240, 320, 3)) * 255).astype(np.uint8)
    with MapReader(scene["dir"] / "rgbd.db") as reader:
        loc = Localizer(reader, scene["matcher"])
        for img in [f.image for f in scene["other"]] + [noise]:
            r = loc.localize(img, scene["frames"][0].intrinsics)
            assert not r.localized and r.pose is None and r.reason and r.reason != "ok"
            assert r.to_json()["pose"] is None


@pytest.mark.parametrize("value", [0, 90, 255])
def test_blank_query(scene, value):
    with MapReader(scene["dir"] / "rgbd.db") as reader:
        r = Localizer(reader, scene["matcher"]).localize(np.full((240, 320, 3), value, np.uint8))
    assert not r.localized and "texture" in r.reason


def test_implausible_intrinsics_are_errors(scene):
    f = scene["frames"][3]
    K = f.intrinsics
    with MapReader(scene["dir"] / "rgbd.db") as reader:
        loc = Localizer(reader, scene["matcher"])
        for bad in [dataclasses.replace(K, fx=-K.fx), dataclasses.replace(K, cx=5000.0),
                    dataclasses.replace(K, fx=2.0, fy=2.0), dataclasses.replace(K, fy=K.fx * 20)]:
            with pytest.raises(DmVoError, match="query intrinsics"):
                loc.localize(f.image, bad)
        with pytest.raises(DmVoError, match="320x240"):
            loc.localize(f.image, K.scaled(640, 480))


def test_wrong_but_plausible_intrinsics_warn(scene):
    """A focal 1.5x too long cannot always be detected from one view (a planar view absorbs it into the pose);
    the answer must then carry a warning, and if a pose comes back it is visibly worse or rejected."""
    f = scene["frames"][7]
    K = dataclasses.replace(f.intrinsics, fx=f.intrinsics.fx * 1.5, fy=f.intrinsics.fy * 1.5)
    with MapReader(scene["dir"] / "rgbd.db") as reader:
        loc = Localizer(reader, scene["matcher"])
        good = loc.localize(f.image, f.intrinsics)
        r = loc.localize(f.image, K)
    assert good.localized and not good.warnings
    assert r.warnings and "differ from the map camera" in r.warnings[0]
    if r.localized:
        assert _pose_error(r.pose, f.gt_pose)[0] > _pose_error(good.pose, f.gt_pose)[0]


def test_empty_map(scene):
    with MapReader(scene["dir"] / "empty.db") as reader:
        loc = Localizer(reader, scene["matcher"])
        r = loc.localize(scene["frames"][0].image, scene["frames"][0].intrinsics)
        assert not r.localized and "no keyframes" in r.reason
        assert not loc.localize(scene["frames"][0].image).localized  # no intrinsics needed to say so
        with pytest.raises(DmVoError, match="no keyframes"):
            loc.default_intrinsics(320, 240)


def test_keyframe_without_3d(tmp_path, scene):
    f = scene["frames"][0]
    with MapWriter(tmp_path / "m.db") as w:
        w.add_keyframe(0, 0.0, f.gt_pose, f.intrinsics, f.image)
    with MapReader(tmp_path / "m.db") as reader:
        r = Localizer(reader, scene["matcher"]).localize(scene["frames"][1].image, f.intrinsics)
    assert not r.localized and "neither depth nor triangulated" in r.reason


def test_config_rejects_unknown_keys():
    assert LocalizerConfig.from_mapping({"top_k": 2}).top_k == 2
    with pytest.raises(DmVoError, match="unknown relocalization option"):
        LocalizerConfig.from_mapping({"topk": 2})


# ---------------------------------------------------------------------------------------------------------------
# Issue #16 class 3: no confident wrong answers


def test_true_query_passes_every_check(scene):
    f = scene["frames"][9]
    with MapReader(scene["dir"] / "rgbd.db") as reader:
        r = Localizer(reader, scene["matcher"]).localize(f.image, f.intrinsics)
    assert r.localized and _pose_error(r.pose, f.gt_pose)[0] < 0.05
    names = {c.name for c in r.checks}
    assert {"inlier_spread", "surface_side", "focal", "second_view", "off_plane", "handedness"} <= names
    assert all(c.passed for c in r.checks) and r.confidence >= LocalizerConfig().min_confidence
    assert [c["name"] for c in r.to_json()["checks"]] == [c.name for c in r.checks]


@pytest.mark.parametrize("kind", ["rgbd", "mono"])
def test_mirrored_keyframe_is_rejected(scene, kind):
    """The issue's example: a horizontally mirrored map keyframe was "localized" (0.5 m off) without the checks."""
    f = scene["frames"][8]  # a map keyframe (the map holds the even frames)
    img = np.ascontiguousarray(f.image[:, ::-1])
    with MapReader(scene["dir"] / f"{kind}.db") as reader:
        bare = Localizer(reader, scene["matcher"], LocalizerConfig(verify=False)).localize(img, f.intrinsics)
        r = Localizer(reader, scene["matcher"]).localize(img, f.intrinsics)
    assert bare.localized and _pose_error(bare.pose, f.gt_pose)[0] > 0.25  # what the checks are for
    assert not r.localized and r.pose is None and r.reason != "ok"
    assert any(not c.passed for c in r.checks)


def test_far_off_intrinsics_are_rejected(scene):
    """The issue's example: focal 1000 px for a 288 px camera was "localized" 7 m off, with only a warning."""
    f = scene["frames"][5]
    K = dataclasses.replace(f.intrinsics, fx=1000.0, fy=1000.0)
    with MapReader(scene["dir"] / "rgbd.db") as reader:
        bare = Localizer(reader, scene["matcher"], LocalizerConfig(verify=False)).localize(f.image, K)
        r = Localizer(reader, scene["matcher"]).localize(f.image, K)
    assert bare.localized and _pose_error(bare.pose, f.gt_pose)[0] > 1.0
    assert not r.localized and r.pose is None
    assert "focal length" in r.reason and "check --intrinsics" in r.reason
    assert r.warnings and "differ from the map camera" in r.warnings[0]
    assert next(c for c in r.checks if c.name == "focal").passed is False


def test_low_confidence_is_not_localized(scene):
    f = scene["frames"][9]
    with MapReader(scene["dir"] / "rgbd.db") as reader:
        r = Localizer(reader, scene["matcher"], LocalizerConfig(min_confidence=1.01)).localize(f.image, f.intrinsics)
    assert not r.localized and r.pose is None and "confidence" in r.reason
