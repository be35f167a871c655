"""matcher/covisible.py: the co-visible boxes, the crop resampling and its inverse, and the second pass."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from matcher.config import MatcherConfig
from matcher.covisible import (MIN_MATCHES, Box, covisible_box, covisible_boxes, crop_resampled, from_crop,
                               rematch_covisible)
from matcher.errors import MatcherError


def zoomed_pair(z: float = 1.5) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A 320x240 texture, its centre zoomed ``z`` times, and the homography from the first to the second."""
    import cv2

    from tests.test_eval_pairs import texture

    img0 = texture(0, 320, 240)
    H = np.array([[z, 0, 160 * (1 - z) + 0.5 * (z - 1)], [0, z, 120 * (1 - z) + 0.5 * (z - 1)], [0, 0, 1]])
    return img0, cv2.warpPerspective(img0, H, (320, 240), flags=cv2.INTER_LINEAR), H


def ramp(w: int, h: int) -> np.ndarray:
    """Image whose value is linear in x and y (bilinear and area resampling reproduce it exactly inside)."""
    x, y = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    return 20 + 1.0 * x + 0.7 * y


def test_box_holds_the_points_at_the_network_aspect_inside_the_image():
    rng = np.random.default_rng(0)
    pts = np.c_[rng.uniform(300, 500, 400), rng.uniform(100, 200, 400)]
    b = covisible_box(pts, 640, 480, 4 / 3, quantile=5.0, margin=0.2)
    assert b.w / b.h == pytest.approx(4 / 3)
    assert 0 <= b.x and b.x + b.w <= 640 + 1e-9 and 0 <= b.y and b.y + b.h <= 480 + 1e-9
    lo, hi = np.percentile(pts, 5, axis=0), np.percentile(pts, 95, axis=0)
    assert b.x <= lo[0] and hi[0] <= b.x + b.w and b.y <= lo[1] and hi[1] <= b.y + b.h
    assert b.w == pytest.approx((hi[0] - lo[0]) * 1.2)  # the wider side sets the box, the margin on top


def test_box_never_leaves_the_image_nor_shrinks_below_a_quarter_of_its_width():
    edge = np.array([[630.0, 470.0], [639.0, 479.0]] * 20)
    b = covisible_box(edge, 640, 480, 4 / 3, 5.0, 0.2)
    assert b.w == pytest.approx(160) and b.h == pytest.approx(120)
    assert b.x + b.w == pytest.approx(640) and b.y + b.h == pytest.approx(480)
    wide = np.c_[np.linspace(0, 639, 50), np.linspace(200, 260, 50)]  # as wide as the image, short
    b = covisible_box(wide, 640, 480, 4 / 3, 0.0, 0.2)
    assert b.w == pytest.approx(640) and b.h == pytest.approx(480)  # cut to the image side by side


def test_boxes_only_when_they_gain_and_with_enough_matches():
    rng = np.random.default_rng(1)
    n = 200
    k0 = np.c_[rng.uniform(0, 640, n), rng.uniform(0, 480, n)]  # spread over image 0
    k1 = np.c_[rng.uniform(200, 400, n), rng.uniform(150, 300, n)]  # a zoomed-out view: one corner of image 1
    score = rng.uniform(0.2, 1.0, n)
    boxes = covisible_boxes(k0, k1, score, (640, 480), (640, 480), (640, 480), (640, 480), 5.0, 0.2, 1.2)
    assert boxes is not None
    b0, b1 = boxes
    assert b0.w * b0.h > 0.8 * 640 * 480 and b1.w * b1.h < 0.3 * 640 * 480
    assert covisible_boxes(k0, k0, score, (640, 480), (640, 480), (640, 480), (640, 480), 5.0, 0.2, 1.2) is None
    few = slice(0, MIN_MATCHES - 1)
    assert covisible_boxes(k0[few], k1[few], score[few], (640, 480), (640, 480), (640, 480), (640, 480),
                           5.0, 0.2, 1.2) is None


@pytest.mark.parametrize("box", [Box(100.3, 50.7, 320.0, 240.0),  # enlarged 2x
                                 Box(0.0, 0.0, 640.0, 480.0),  # the whole image: identity
                                 Box(10.5, 20.25, 1000.0, 750.0)])  # shrunk (INTER_AREA path)
def test_crop_and_its_inverse_agree_on_a_linear_image(box):
    img = ramp(1100, 800)
    size = (640, 480)
    crop = crop_resampled(img, box, size)
    assert crop.shape == (480, 640)
    rng = np.random.default_rng(2)
    q = np.c_[rng.uniform(20, 620, 300), rng.uniform(20, 460, 300)].astype(np.float32)  # crop pixels
    p = from_crop(q, box, size)  # the same points in the original
    qi = np.round(q).astype(int)
    pi = from_crop(qi.astype(np.float32), box, size)
    expected = 20 + 1.0 * pi[:, 0] + 0.7 * pi[:, 1]
    assert np.abs(crop[qi[:, 1], qi[:, 0]] - expected).max() < 0.2  # warpAffine interpolates in 1/32 px steps; a half-pixel slip is >= 0.4
    assert p.dtype == np.float32


def test_rematch_maps_the_second_pass_back_and_keeps_the_first_without_gain():
    cfg = MatcherConfig()
    rng = np.random.default_rng(3)
    n = 100
    k0 = np.c_[rng.uniform(0, 640, n), rng.uniform(0, 480, n)].astype(np.float32)
    k1 = np.c_[rng.uniform(300, 460, n), rng.uniform(200, 320, n)].astype(np.float32)
    first = {"kpts0": k0, "kpts1": k1, "confidence": np.ones(n, np.float32)}
    g = ramp(640, 480).astype(np.uint8)
    seen = {}

    def match_crops(c0, c1):
        seen["shapes"] = (c0.shape, c1.shape)
        pts = np.array([[319.5, 239.5]], np.float32)  # the crops' centres (pixel-centre convention)
        return {"kpts0": pts, "kpts1": pts, "confidence": np.ones(1, np.float32)}

    out = rematch_covisible(match_crops, g, g, first, (640, 480), (640, 480), cfg)
    assert seen["shapes"] == ((480, 640), (480, 640))
    boxes = covisible_boxes(k0, k1, first["confidence"], (640, 480), (640, 480), (640, 480), (640, 480),
                            cfg.covisible_quantile, cfg.covisible_margin, cfg.covisible_min_gain)
    for key, b in zip(("kpts0", "kpts1"), boxes):
        centre = np.array([b.x + b.w / 2 - 0.5, b.y + b.h / 2 - 0.5])  # a crop's centre pixel, in the original
        assert np.allclose(out[key][0], centre, atol=1e-3)
    same = {"kpts0": k0, "kpts1": k0.copy(), "confidence": np.ones(n, np.float32)}
    assert rematch_covisible(match_crops, g, g, same, (640, 480), (640, 480), cfg) is same


def test_config_rejects_bad_covisible_settings():
    for bad in ({"covisible_quantile": 50.0}, {"covisible_margin": -0.1}, {"covisible_min_gain": 0.9}):
        with pytest.raises(MatcherError, match="covisible"):
            replace(MatcherConfig(), **bad)


def test_shipped_weights_on_a_zoomed_pair_find_more_and_better_matches_with_the_second_pass():
    """Image 1 is the centre of image 0 zoomed 1.5x: the whole-image pass matches across the scale change, the
    crop of image 0's co-visible centre brings both to one scale (measured: 465 -> 995 matches within 2 px at
    1.4x, 112 -> 836 at 1.7x, v5 fp32)."""
    import cv2

    from matcher import load_model

    img0, img1, H = zoomed_pair(1.5)
    good = {}
    for on in (False, True):
        out = load_model(precision="fp32", overrides={"covisible_rematch": on}).match(img0, img1)
        err = np.linalg.norm(cv2.perspectiveTransform(out["kpts0"][None].astype(np.float64), H)[0] - out["kpts1"], axis=1)
        good[on] = (int((err < 2).sum()), float(np.median(err)))
    assert good[True][0] > 1.5 * good[False][0]
    assert good[True][1] < 0.7 * good[False][1]
