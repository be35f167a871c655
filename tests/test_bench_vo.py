"""VO benchmark helpers: the RSS slope fit the report is based on, and the plane source's rendering."""

from __future__ import annotations

import numpy as np

from apps.bench_vo import PlaneSource, rss_slopes


def test_rss_slope_after_warmup():
    # 40 MB of warm-up by frame 250, then +5 MB per 1000 frames and one keyframe every 10 frames.
    cps = [{"frame": f, "rss_mb": (40.0 if f >= 250 else 0.16 * f) + 0.005 * f, "peak_rss_mb": 0.0,
            "keyframes": f // 10} for f in range(0, 3001, 250)]
    s = rss_slopes(cps)
    assert s["from_frame"] == 750
    assert abs(s["mb_per_1000_frames"] - 5.0) < 1e-6
    assert abs(s["mb_per_100_keyframes"] - 5.0) < 0.1
    flat = rss_slopes([dict(c, rss_mb=100.0) for c in cps])
    assert abs(flat["mb_per_1000_frames"]) < 1e-9
    assert rss_slopes([])["mb_per_1000_frames"] is None


def test_plane_source_depth_is_the_plane():
    src = PlaneSource(3, (96, 72))
    frames = list(src)
    assert len(frames) == 3 and frames[0].image.shape == (72, 96)
    f = frames[1]
    # Back-project every pixel with its depth: the points lie on the world plane z = 2.
    K = src.intr.K
    u, v = np.meshgrid(np.arange(96), np.arange(72))
    Xc = np.stack([(u - K[0, 2]) / K[0, 0] * f.depth, (v - K[1, 2]) / K[1, 1] * f.depth, f.depth], -1).reshape(-1, 3)
    Xw = Xc @ f.gt_pose[:3, :3].T + f.gt_pose[:3, 3]
    assert np.allclose(Xw[:, 2], 2.0, atol=1e-4)
