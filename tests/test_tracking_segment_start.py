"""Monocular segment start: the frames buffered while the initialisation waited for parallax are posed against the
first keyframe, and the ones it cannot pose against the second."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from dm_vo.matchers import create_matcher
from dm_vo.synth.generate import generate_sequence
from dm_vo.tracking.config import FrontendConfig
from dm_vo.tracking.frontend import Frontend, drive
from dm_vo.tracking.relative_pose import RelativePose


def _mono_frames(n: int = 20):
    return [replace(f, depth=None) for f in generate_sequence(n, size=(192, 144), seed=3, textures="procedural")]


def test_buffered_frames_the_first_keyframe_cannot_pose_are_tracked_against_the_second(monkeypatch):
    frames = _mono_frames()
    cfg = FrontendConfig()  # frame 0 is the first keyframe, frame 6 the second; 1-5 wait for parallax
    plain = drive(Frontend(create_matcher("sift"), cfg), frames)
    # A buffered frame whose matches the first keyframe's structure cannot pose (as when few of them land on its
    # triangulated points).
    blocked = 2
    original = RelativePose.from_matches
    calls = []

    def from_matches(self, kf, frame, m, refine=None):
        calls.append((kf.id, frame.index))
        if frame.index == blocked and kf.id == 0:
            return None
        return original(self, kf, frame, m, refine)

    monkeypatch.setattr(RelativePose, "from_matches", from_matches)
    fe = Frontend(create_matcher("sift"), cfg)
    tr = drive(fe, frames)
    assert (0, blocked) in calls and (1, blocked) in calls  # refused by keyframe 0, then tried against keyframe 1
    assert len(tr.poses) == len(plain.poses) == len(frames)
    i = list(tr.timestamps).index(frames[blocked].timestamp)
    j = list(plain.timestamps).index(frames[blocked].timestamp)
    # Posed against the other keyframe: where the first keyframe put it, within a quarter of a frame's step.
    step = np.linalg.norm(plain.poses[j][:3, 3] - plain.poses[j - 1][:3, 3])
    assert np.linalg.norm(tr.poses[i][:3, 3] - plain.poses[j][:3, 3]) < 0.25 * step
