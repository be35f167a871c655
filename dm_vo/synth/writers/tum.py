"""TUM RGB-D layout: rgb/<t>.png, depth/<t>.png (5000 per metre), rgb.txt, depth.txt, groundtruth.txt."""

from __future__ import annotations

import numpy as np

from dm_vo.synth.writers.base import SequenceWriter, depth_to_u16, encode_png
from dm_vo.trajectory_io import format_tum_line
from dm_vo.types import Frame

TUM_DEPTH_FACTOR = 5000.0


class TumWriter(SequenceWriter):
    def __init__(self, root, **kw):
        super().__init__(root, **kw)
        self._rgb = ["# color images", "# synthetic sequence written by dm-vo synth", "# timestamp filename"]
        self._depth = ["# depth maps", "# synthetic sequence written by dm-vo synth", "# timestamp filename"]
        self._gt = ["# ground truth trajectory", "# synthetic sequence written by dm-vo synth",
                    "# timestamp tx ty tz qx qy qz qw"]

    def write(self, frame: Frame) -> None:
        self._check(frame)
        if self.count == 0:
            (self.root / "rgb").mkdir(parents=True, exist_ok=True)
            if self.depth:
                (self.root / "depth").mkdir(parents=True, exist_ok=True)
            K = frame.intrinsics
            (self.root / "intrinsics.txt").write_text(f"{K.fx:.9g} {K.fy:.9g} {K.cx:.9g} {K.cy:.9g}\n")
        t = f"{frame.timestamp:.6f}"
        (self.root / "rgb" / f"{t}.png").write_bytes(encode_png(frame.image))
        self._rgb.append(f"{t} rgb/{t}.png")
        if self.depth:
            (self.root / "depth" / f"{t}.png").write_bytes(encode_png(depth_to_u16(frame.depth, TUM_DEPTH_FACTOR)))
            self._depth.append(f"{t} depth/{t}.png")
        if frame.gt_pose is not None:
            self._gt.append(format_tum_line(frame.timestamp, np.asarray(frame.gt_pose)))
        self.count += 1

    def close(self) -> None:
        if not self.count:
            return
        (self.root / "rgb.txt").write_text("\n".join(self._rgb) + "\n")
        if self.depth:
            (self.root / "depth.txt").write_text("\n".join(self._depth) + "\n")
        if len(self._gt) > 3:
            (self.root / "groundtruth.txt").write_text("\n".join(self._gt) + "\n")
