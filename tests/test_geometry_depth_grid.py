"""depth_on_grid: a registered depth map moved onto another camera's pixel grid."""

from __future__ import annotations

import numpy as np

from dm_vo.geometry.depth_grid import depth_on_grid
from dm_vo.types import Intrinsics


def test_the_target_grid_sets_the_size_and_identical_grids_return_the_input():
    K = Intrinsics(500.0, 500.0, 319.5, 239.5, 640, 480)
    d = np.arange(160 * 120, dtype=np.float32).reshape(120, 160)
    assert depth_on_grid(d, K, K.scaled(160, 120)) is d  # the same grid (K given at another size is scaled)
    up = depth_on_grid(d, K, K)
    assert up.shape == (480, 640)
    np.testing.assert_array_equal(up[1::4, 1::4], d)  # 4x4 blocks around each depth pixel centre take its value
    shifted = depth_on_grid(d, K, Intrinsics(500.0, 500.0, 319.5 + 8.0, 239.5, 640, 480))
    np.testing.assert_array_equal(shifted[1::4, 9::4], d[:, :-2])  # the target's centre 8 px right: 2 depth px
    assert (shifted[:, :8] == 0).all()  # beyond the depth map's edge
