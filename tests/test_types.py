"""dm_vo.types: the shared data types."""

from __future__ import annotations

from dm_vo.types import Intrinsics


def test_intrinsics_problem_accepts_a_normal_camera_and_names_what_is_wrong():
    assert Intrinsics(525.0, 525.0, 320.0, 240.0, 640, 480).problem() is None
    assert "positive" in Intrinsics(0.0, 525.0, 320.0, 240.0, 640, 480).problem()
    assert "outside" in Intrinsics(525.0, 525.0, 900.0, 240.0, 640, 480).problem()
    assert "field of view" in Intrinsics(5.0, 5.0, 320.0, 240.0, 640, 480).problem()  # focal in mm, not pixels
