"""ScanNet SensReader export layout: color/<k>.jpg, depth/<k>.png (mm), pose/<k>.txt, intrinsic/*.txt."""

from __future__ import annotations

import numpy as np

from dm_vo.synth.writers.base import K4, SequenceWriter, depth_to_u16, encode_jpeg, encode_png, matrix_text
from dm_vo.types import Frame


class ScanNetWriter(SequenceWriter):
    def write(self, frame: Frame) -> None:
        self._check(frame)
        k = self.count
        if k == 0:
            for d in ("color", "pose", "intrinsic") + (("depth",) if self.depth else ()):
                (self.root / d).mkdir(parents=True, exist_ok=True)
            K = matrix_text(K4(frame.intrinsics))
            (self.root / "intrinsic" / "intrinsic_color.txt").write_text(K)
            (self.root / "intrinsic" / "intrinsic_depth.txt").write_text(K)
            (self.root / "intrinsic" / "extrinsic_color.txt").write_text(matrix_text(np.eye(4)))
            (self.root / "intrinsic" / "extrinsic_depth.txt").write_text(matrix_text(np.eye(4)))
        (self.root / "color" / f"{k}.jpg").write_bytes(encode_jpeg(frame.image, self.jpeg_quality))
        if self.depth:
            (self.root / "depth" / f"{k}.png").write_bytes(encode_png(depth_to_u16(frame.depth, 1000.0)))
        pose = frame.gt_pose if frame.gt_pose is not None else np.full((4, 4), -np.inf)  # ScanNet marks unknown as -inf
        (self.root / "pose" / f"{k}.txt").write_text(matrix_text(pose))
        self.count += 1
