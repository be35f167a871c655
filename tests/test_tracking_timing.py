"""Timings (dm_vo.tracking.timing): ``timed`` adds each block's wall time to its part, also when it raises."""

from __future__ import annotations

import time

import pytest

from dm_vo.tracking.timing import Timings


def test_timed_accumulates_per_part_and_survives_exceptions():
    t = Timings(["matcher", "geometry"])
    assert t == {"matcher": 0.0, "geometry": 0.0}
    with t.timed("geometry"):
        time.sleep(0.01)
    with t.timed("geometry"):
        time.sleep(0.01)
    with pytest.raises(ValueError), t.timed("map"):  # a new part starts at 0
        time.sleep(0.01)
        raise ValueError
    assert t["matcher"] == 0.0 and 0.02 <= t["geometry"] < 0.2 and 0.01 <= t["map"] < 0.1


def test_a_block_inside_another_moves_its_time_out_of_the_outer_part():
    t = Timings()
    with t.timed("geometry"):
        time.sleep(0.01)
        with t.timed("tracking_icp", inside="geometry"):
            time.sleep(0.03)
    assert 0.03 <= t["tracking_icp"] < 0.2
    assert 0.01 <= t["geometry"] < 0.03  # the outer block's 0.04 s less the inner 0.03 s
