"""Segments (dm_vo.tracking.segments): new segments after losses, joins by union-find."""

from __future__ import annotations

from dm_vo.tracking.segments import Segments


def test_segments_join_transitively():
    s = Segments()
    assert s.current == 0 and s.find(0) == 0 and s.all_joined(0)
    assert s.start_new() == 1 and s.start_new() == 2 and s.current == 2
    s.find(1), s.find(2)
    assert not s.connected(0, 1) and not s.all_joined(2)
    s.union(2, 1)
    assert s.connected(1, 2) and not s.connected(0, 2) and s.find(2) == 1  # the smaller id is the root
    s.union(0, 2)
    assert s.connected(0, 1) and s.find(2) == 0 and s.all_joined(1)
