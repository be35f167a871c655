"""OpenCV ORB matcher: binary descriptors, brute-force Hamming with cross-check (mutual nearest neighbours)."""

from __future__ import annotations

import cv2
import numpy as np

from dm_vo.errors import DmVoError
from dm_vo.matchers.base import Matcher, Matches
from dm_vo.matchers.sift import KeypointFeatures, _keypoint_array, to_gray


class OrbMatcher(Matcher):
    """ORB keypoints matched by Hamming distance with OpenCV's cross-check.

    confidence = 1 - d / (8 * descriptor bytes), i.e. the fraction of agreeing bits, clipped into (0, 1].
    """

    name = "orb"

    def __init__(self, n_features: int = 4000, **_ignored) -> None:
        if n_features <= 0:
            raise DmVoError(f"orb: n_features={n_features} must be positive")
        self.n_features = int(n_features)
        self._orb = cv2.ORB_create(nfeatures=self.n_features)
        self._bf = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True)

    def extract(self, image: np.ndarray) -> KeypointFeatures:
        gray = to_gray(image)
        kps, desc = self._orb.detectAndCompute(gray, None)
        if desc is None:
            desc = np.zeros((0, 32), np.uint8)
        return KeypointFeatures(_keypoint_array(kps), desc, (gray.shape[1], gray.shape[0]))

    def match_features(self, feats0: KeypointFeatures, feats1: KeypointFeatures) -> Matches:
        if len(feats0) == 0 or len(feats1) == 0:
            return Matches.empty()
        ms = self._bf.match(feats0.descriptors, feats1.descriptors)
        if not ms:
            return Matches.empty()
        i0 = np.array([m.queryIdx for m in ms])
        i1 = np.array([m.trainIdx for m in ms])
        d = np.array([m.distance for m in ms], np.float32)
        nbits = 8.0 * feats0.descriptors.shape[1]
        conf = np.clip(1.0 - d / nbits, 1e-6, 1.0).astype(np.float32)
        return Matches(feats0.kpts[i0].copy(), feats1.kpts[i1].copy(), conf)
