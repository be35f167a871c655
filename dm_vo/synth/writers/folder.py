"""Image folder: images/000000.png, depth/000000.png (mm), intrinsics.txt, timestamps.txt, groundtruth.tum."""

from __future__ import annotations

import numpy as np

from dm_vo.synth.writers.base import SequenceWriter, depth_to_u16, encode_png
from dm_vo.trajectory_io import format_tum_line
from dm_vo.types import Frame


class FolderWriter(SequenceWriter):
    def __init__(self, root, **kw):
        super().__init__(root, **kw)
        self._times: list[str] = []
        self._gt: list[str] = []

    def write(self, frame: Frame) -> None:
        self._check(frame)
        k = self.count
        if k == 0:
            (self.root / "images").mkdir(parents=True, exist_ok=True)
            if self.depth:
                (self.root / "depth").mkdir(parents=True, exist_ok=True)
            K = frame.intrinsics
            (self.root / "intrinsics.txt").write_text(f"{K.fx:.9g} {K.fy:.9g} {K.cx:.9g} {K.cy:.9g}\n")
        (self.root / "images" / f"{k:06d}.png").write_bytes(encode_png(frame.image))
        if self.depth:
            (self.root / "depth" / f"{k:06d}.png").write_bytes(encode_png(depth_to_u16(frame.depth, 1000.0)))
        self._times.append(f"{frame.timestamp:.9f}")
        if frame.gt_pose is not None:
            self._gt.append(format_tum_line(frame.timestamp, np.asarray(frame.gt_pose)))
        self.count += 1

    def close(self) -> None:
        if self.count:
            (self.root / "timestamps.txt").write_text("\n".join(self._times) + "\n")
            if self._gt:
                (self.root / "groundtruth.tum").write_text("\n".join(self._gt) + "\n")
