"""The matcher interface used by VO, relocalization and evaluation (matcher-agnostic by design)."""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass
class Matches:
    """Correspondences in the ORIGINAL pixel coordinates of each image.

    kpts0, kpts1: float32 [K,2] (x, y); confidence: float32 [K] in (0, 1], higher is better.
    """

    kpts0: np.ndarray
    kpts1: np.ndarray
    confidence: np.ndarray

    def __len__(self) -> int:
        return int(self.kpts0.shape[0])

    @classmethod
    def empty(cls) -> "Matches":
        z = np.zeros((0, 2), np.float32)
        return cls(z, z.copy(), np.zeros((0,), np.float32))

    def subset(self, mask: np.ndarray) -> "Matches":
        return Matches(self.kpts0[mask], self.kpts1[mask], self.confidence[mask])


class Matcher(ABC):
    """Two-view matcher. ``extract`` returns per-image features that can be cached (e.g. per keyframe);
    ``match_features`` gives exactly what ``match`` gives on the same images.

    Images are uint8 numpy arrays, [H,W] grayscale or [H,W,3] BGR, of any size.
    """

    name: str = "matcher"
    # An image gives the same keypoints in every pair it is image 0 of (a detector: in every pair), so tracks across
    # keyframes come for free (the frontend matches keyframe -> frame). A detector-free matcher may place new
    # keypoints per pair.
    persistent_keypoints: bool = True

    @abstractmethod
    def extract(self, image: np.ndarray) -> Any: ...

    @abstractmethod
    def match_features(self, feats0: Any, feats1: Any) -> Matches: ...

    def match(self, image0: np.ndarray, image1: np.ndarray) -> Matches:
        return self.match_features(self.extract(image0), self.extract(image1))
