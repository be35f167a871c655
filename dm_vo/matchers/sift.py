"""OpenCV SIFT matcher: Lowe ratio test plus a mutual nearest-neighbour check.

The classical baseline for the pairs protocol (4000 features, ratio 0.8, as SuperGlue/LoFTR report it) and a
dependency-free fallback for VO.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from dm_vo.errors import DmVoError
from dm_vo.matchers.base import Matcher, Matches


@dataclass
class KeypointFeatures:
    """Keypoints (float32 [N,2], x y in image pixels) and their descriptors ([N,D]) for one image."""

    kpts: np.ndarray
    descriptors: np.ndarray
    image_size: tuple[int, int]  # (width, height)

    def __len__(self) -> int:
        return int(self.kpts.shape[0])


def to_gray(image: np.ndarray) -> np.ndarray:
    """uint8 [H,W] or [H,W,3] BGR (or [H,W,4] BGRA) to a contiguous uint8 grayscale image."""
    image = np.asarray(image)
    if image.dtype != np.uint8:
        raise DmVoError(f"image: dtype {image.dtype} is not uint8; convert images to 8-bit before matching")
    if image.ndim == 2:
        return np.ascontiguousarray(image)
    if image.ndim == 3 and image.shape[2] == 1:
        return np.ascontiguousarray(image[:, :, 0])
    if image.ndim == 3 and image.shape[2] == 3:
        return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    if image.ndim == 3 and image.shape[2] == 4:
        return cv2.cvtColor(image, cv2.COLOR_BGRA2GRAY)
    raise DmVoError(f"image: shape {image.shape} is neither [H,W] gray nor [H,W,3] BGR; pass a 2-D or 3-channel image")


def _keypoint_array(kps) -> np.ndarray:
    if not kps:
        return np.zeros((0, 2), np.float32)
    return np.array([kp.pt for kp in kps], dtype=np.float32).reshape(-1, 2)


class SiftMatcher(Matcher):
    """SIFT keypoints, L2 nearest neighbours, ratio test and (optionally) a mutual check.

    confidence = 1 - d1/d2 (the ratio-test margin), clipped into (0, 1].
    """

    name = "sift"

    def __init__(self, n_features: int = 4000, ratio: float = 0.8, mutual: bool = True,
                 contrast_threshold: float = 0.04, **_ignored) -> None:
        if n_features < 0 or not (0.0 < ratio <= 1.0):
            raise DmVoError(f"sift: n_features={n_features}, ratio={ratio} out of range; use n_features>=0, 0<ratio<=1")
        self.n_features = int(n_features)
        self.ratio = float(ratio)
        self.mutual = bool(mutual)
        self._sift = cv2.SIFT_create(nfeatures=self.n_features, contrastThreshold=contrast_threshold)
        self._bf = cv2.BFMatcher(cv2.NORM_L2)

    def extract(self, image: np.ndarray) -> KeypointFeatures:
        gray = to_gray(image)
        kps, desc = self._sift.detectAndCompute(gray, None)
        if desc is None:
            desc = np.zeros((0, 128), np.float32)
        return KeypointFeatures(_keypoint_array(kps), desc.astype(np.float32), (gray.shape[1], gray.shape[0]))

    def match_features(self, feats0: KeypointFeatures, feats1: KeypointFeatures) -> Matches:
        if len(feats0) < 2 or len(feats1) < 2:
            return Matches.empty()
        knn = self._bf.knnMatch(feats0.descriptors, feats1.descriptors, k=2)
        i0, i1, conf = [], [], []
        for pair in knn:
            if len(pair) < 2:
                continue
            best, second = pair
            r = best.distance / second.distance if second.distance > 0 else 1.0
            if r < self.ratio:
                i0.append(best.queryIdx)
                i1.append(best.trainIdx)
                conf.append(1.0 - r)
        if not i0:
            return Matches.empty()
        i0, i1, conf = np.array(i0), np.array(i1), np.array(conf, np.float32)
        if self.mutual:
            back = self._bf.match(feats1.descriptors, feats0.descriptors)
            nn10 = np.full(len(feats1), -1, np.int64)
            for m in back:
                nn10[m.queryIdx] = m.trainIdx
            keep = nn10[i1] == i0
            i0, i1, conf = i0[keep], i1[keep], conf[keep]
        conf = np.clip(conf, 1e-6, 1.0).astype(np.float32)
        return Matches(feats0.kpts[i0].copy(), feats1.kpts[i1].copy(), conf)
