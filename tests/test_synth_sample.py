"""The bundled sample (dm_vo/data/sample.mcap) is present, readable and carries depth and exact ground truth."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dm_vo.sources import open_source

SAMPLE = Path(__file__).resolve().parents[1] / "dm_vo" / "data" / "sample.mcap"


def test_bundled_sample_reads_back():
    assert SAMPLE.is_file() and SAMPLE.stat().st_size < 6_000_000
    frames = list(open_source(SAMPLE))
    assert len(frames) == 120
    f = frames[60]
    assert f.image.shape == (240, 320, 3) and f.depth is not None and f.gt_pose is not None
    assert np.all(f.depth > 0.05)
    path = np.sum(np.linalg.norm(np.diff([g.gt_pose[:3, 3] for g in frames], axis=0), axis=1))
    assert 0.5 < path < 5.0
    assert abs(frames[-1].timestamp - 119 / 30) < 1e-6
