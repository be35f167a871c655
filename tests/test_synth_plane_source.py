"""The benchmark's plane source (dm_vo.synth.plane_source): depth and ground truth agree with the plane."""

from __future__ import annotations

import numpy as np

from dm_vo.synth.plane_source import PlaneSource


def test_plane_source_depth_is_the_plane():
    src = PlaneSource(3, (96, 72))
    frames = list(src)
    assert len(frames) == 3 and frames[0].image.shape == (72, 96) and src.length_hint() == 3
    f = frames[1]
    # Back-project every pixel with its depth: the points lie on the world plane z = 2.
    K = src.intr.K
    u, v = np.meshgrid(np.arange(96), np.arange(72))
    Xc = np.stack([(u - K[0, 2]) / K[0, 0] * f.depth, (v - K[1, 2]) / K[1, 1] * f.depth, f.depth], -1).reshape(-1, 3)
    Xw = Xc @ f.gt_pose[:3, :3].T + f.gt_pose[:3, 3]
    assert np.allclose(Xw[:, 2], 2.0, atol=1e-4)
    assert np.array_equal(f.image, src.render(src.pose(1))[0])  # frames are the poses' renderings
