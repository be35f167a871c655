"""SourceConfig (dm_vo/sources/config.py): option mappings from YAML / keyword arguments with the wrong shape or
types are one-line errors (found by tests/test_fuzz_config.py); good ones merge."""

from __future__ import annotations

import pytest

from dm_vo.errors import DmVoError
from dm_vo.sources.config import SourceConfig


def test_good_options_merge():
    cfg = SourceConfig().merged({"step": 2, "fps": 15, "topic": "/cam", "max_frames": None, "on_bad_frame": "skip"})
    assert (cfg.step, cfg.fps, cfg.topic, cfg.max_frames, cfg.on_bad_frame) == (2, 15, "/cam", None, "skip")


@pytest.mark.parametrize("overrides, match", [
    (["step", 2], "expected a mapping"),  # before: TypeError (unhashable list)
    ({1: 2}, "unknown option"),  # before: TypeError in the message's join
    ({"a\nb": 1}, r"unknown option\(s\) a\\nb"),  # before: a two-line message
    ({"step": "2"}, "step='2' is invalid; use an integer"),  # before: accepted as a string, int() later
    ({"step": [1]}, "step=\\[1\\] is invalid"),  # before: TypeError from int([1])
    ({"start": True}, "start=True is invalid"),
    ({"fps": "fast"}, "fps='fast' is invalid"),  # before: TypeError from 'fast' > 0
    ({"depth_tolerance_s": float("nan")}, "finite number"),
    ({"max_frames": 2.5}, "max_frames=2.5 is invalid"),
    ({"topic": 5}, "topic=5 is invalid"),
    ({"use_depth": "no"}, "use_depth='no' is invalid"),
    ({"on_bad_frame": ["skip"]}, "on_bad_frame"),
    ({"intrinsics": [500, 500, 320, 240]}, "intrinsics="),
])
def test_bad_option_values(overrides, match):
    with pytest.raises(DmVoError, match=match) as e:
        SourceConfig().merged(overrides)
    assert "\n" not in str(e.value)
