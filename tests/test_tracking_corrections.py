"""dm_vo.tracking.corrections: a keyframe's correction spread over the frames tracked before it."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from dm_vo.frame_records import FrameRecords
from dm_vo.geometry.transforms import make_pose
from dm_vo.tracking.corrections import fractional, spread_corrections


def _rows(entries: list[tuple[float, int, np.ndarray]]) -> np.ndarray:
    rec = FrameRecords()
    for k, (t, kf, T) in enumerate(entries):
        rec.append(k, t, kf, T, None)
    return rec.rows()


def test_fractional_correction_ends_at_identity_and_the_whole():
    C = make_pose(Rotation.from_rotvec([0.0, 0.2, 0.0]).as_matrix(), np.array([0.1, 0.0, -0.3]))
    F = fractional(C, np.array([0.0, 0.5, 1.0]))
    np.testing.assert_allclose(F[0], np.eye(4), atol=1e-12)
    np.testing.assert_allclose(F[2], C, atol=1e-12)
    assert np.isclose(Rotation.from_matrix(F[1][:3, :3]).magnitude(), 0.1) and np.allclose(F[1][:3, 3], [0.05, 0, -0.15])


def test_frames_between_two_keyframes_take_their_share_of_the_correction():
    step = lambda s: make_pose(np.eye(3), np.array([s, 0.0, 0.0]))  # noqa: E731
    tracked = step(1.0)  # keyframe 1 as tracking placed it in keyframe 0
    final = {0: np.eye(4), 1: make_pose(Rotation.from_rotvec([0, 0, 0.1]).as_matrix(), np.array([1.2, 0.1, 0.0])),
             2: np.eye(4)}
    times = {0: 0.0, 1: 1.0, 2: 5.0}
    recs = _rows([(0.0, 0, np.eye(4)), (0.25, 0, step(0.25)), (0.5, 0, step(0.5)), (1.0, 1, np.eye(4)),
                  (1.5, 1, step(0.3)), (6.0, 0, step(0.1))])  # the last: keyframe 0 again, after keyframe 1
    out = spread_corrections(recs, final, times, {1: (0, tracked)})
    C = final[1] @ np.linalg.inv(tracked)
    T = lambda r: np.vstack([r, [0, 0, 0, 1]])  # noqa: E731
    np.testing.assert_allclose(T(out["T_kc"][1]), fractional(C, np.array([0.25]))[0] @ step(0.25), atol=1e-12)
    np.testing.assert_allclose(T(out["T_kc"][2]), fractional(C, np.array([0.5]))[0] @ step(0.5), atol=1e-12)
    for k in (0, 3, 4, 5):  # keyframes themselves, another keyframe's frames, frames after the next keyframe
        np.testing.assert_array_equal(out["T_kc"][k], recs["T_kc"][k])
    # a frame just before the keyframe lands (almost) on the keyframe's final pose
    near = spread_corrections(_rows([(0.999, 0, step(0.999))]), final, times, {1: (0, tracked)})
    assert np.linalg.norm(T(near["T_kc"][0])[:3, 3] - final[1][:3, 3]) < 2e-3
    # a keyframe without a final pose (or a link to an unknown reference) changes nothing
    same = spread_corrections(recs, {0: np.eye(4)}, times, {1: (0, tracked)})
    np.testing.assert_array_equal(same["T_kc"], recs["T_kc"])


def test_a_monocular_run_spreads_only_between_keyframes():
    """End to end (SIFT, monocular, local BA): the keyframes end where they would; frames between them move."""
    from dataclasses import replace

    from dm_vo.local_ba import LocalBAConfig
    from dm_vo.matchers import create_matcher
    from dm_vo.synth.generate import generate_sequence
    from dm_vo.tracking.config import FrontendConfig
    from dm_vo.tracking.frontend import Frontend, drive
    from dm_vo.tracking.smoothing import SmoothingConfig

    frames = [replace(f, depth=None) for f in generate_sequence(30, size=(192, 144), seed=1, speed=1.0,
                                                                 textures="procedural")]
    out = {}
    for mode in ("off", "monocular"):
        fe = Frontend(create_matcher("sift", contrast_threshold=0.01), FrontendConfig(spread_corrections=mode),
                      local_ba=LocalBAConfig(), smoothing=SmoothingConfig(enabled=False))
        out[mode] = drive(fe, frames)
    a, b = out["off"], out["monocular"]
    np.testing.assert_allclose(a.kf_poses, b.kf_poses, atol=1e-9)
    is_kf = np.isin(a.timestamps, a.kf_timestamps)
    moved = np.linalg.norm(a.poses[:, :3, 3] - b.poses[:, :3, 3], axis=1)
    assert np.all(moved[is_kf] < 1e-9) and moved[~is_kf].max() > 1e-6


def test_spread_corrections_setting_is_checked():
    import pytest

    from dm_vo.config_merge import merge_config
    from dm_vo.errors import DmVoError
    from dm_vo.tracking.config import FrontendConfig

    assert merge_config(FrontendConfig(), {"spread_corrections": "all"}, "c").spread_corrections == "all"
    with pytest.raises(DmVoError, match="spread_corrections"):
        merge_config(FrontendConfig(), {"spread_corrections": "yes"}, "c")
