"""The writer interface and the encodings every format shares (JPEG colour, 16-bit depth PNG, matrices)."""

from __future__ import annotations

from abc import ABC, abstractmethod
from pathlib import Path

import cv2
import numpy as np

from dm_vo.types import Frame, Intrinsics


class SequenceWriter(ABC):
    """Writes frames one at a time into ``root`` (a fresh directory, or a file path when ``single_file``)."""

    single_file = False

    def __init__(self, root: Path, *, depth: bool = True, jpeg_quality: int = 90):
        self.root = Path(root)
        self.depth = depth
        self.jpeg_quality = jpeg_quality
        self.intrinsics: Intrinsics | None = None
        self.count = 0

    def _check(self, frame: Frame) -> None:
        """All frames of a sequence share one camera; the first frame fixes it."""
        if self.intrinsics is None:
            self.intrinsics = frame.intrinsics
        elif frame.intrinsics != self.intrinsics:
            raise ValueError(f"frame {frame.index}: intrinsics differ from the first frame's; one camera per sequence")
        if self.depth and frame.depth is None:
            raise ValueError(f"frame {frame.index}: no depth to write; generate depth or write with depth=False")

    @abstractmethod
    def write(self, frame: Frame) -> None: ...

    def close(self) -> None:
        """Finish the output (trailing files, file footers). Called once, also after errors."""


def encode_jpeg(image: np.ndarray, quality: int) -> bytes:
    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:  # pragma: no cover
        raise RuntimeError("JPEG encoding failed")
    return buf.tobytes()


def encode_png(image: np.ndarray) -> bytes:
    # level 1: several times faster than the default for little size cost on these images
    ok, buf = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    if not ok:  # pragma: no cover
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def depth_to_u16(depth: np.ndarray, units_per_metre: float) -> np.ndarray:
    """Metres (0 = invalid) to uint16 units, rounded; depths beyond the uint16 range become 0 (invalid)."""
    d = np.asarray(depth, dtype=np.float64) * units_per_metre
    d = np.where(np.isfinite(d) & (d > 0) & (d < 65535.5), np.rint(d), 0)
    return d.astype(np.uint16)


def matrix_text(M: np.ndarray) -> str:
    return "\n".join(" ".join(f"{v:.9f}" for v in row) for row in np.asarray(M, dtype=float)) + "\n"


def K4(intr: Intrinsics) -> np.ndarray:
    M = np.eye(4)
    M[:3, :3] = intr.K
    return M


def time_ns(t: float) -> int:
    return int(round(float(t) * 1e9))
