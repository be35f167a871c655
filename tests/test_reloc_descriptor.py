"""Global descriptor: shape, normalisation, determinism, blank images, and that it actually discriminates places."""

from __future__ import annotations

import functools

import cv2
import numpy as np
import pytest

from dm_vo.reloc.descriptor import DESCRIPTOR_DIM, DESCRIPTOR_KIND, global_descriptor


@functools.lru_cache(maxsize=None)
def _frames(seed: int):
    from dm_vo.synth.generate import generate_sequence

    return generate_sequence(12, size=(160, 120), seed=seed, textures="procedural", fps=6, clean=True)


def test_shape_norm_and_kind():
    img = (np.random.default_rng(0).random((97, 131, 3)) * 255).astype(np.uint8)
    d = global_descriptor(img)
    assert d.dtype == np.float32 and d.shape == (DESCRIPTOR_DIM,)
    assert np.linalg.norm(d) == pytest.approx(1.0, abs=1e-5)
    assert isinstance(DESCRIPTOR_KIND, str) and DESCRIPTOR_KIND
    np.testing.assert_array_equal(d, global_descriptor(img.copy()))  # deterministic


def test_gray_and_bgr_agree_and_size_invariance():
    img = _frames(1)[0].image
    gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    assert float(global_descriptor(img) @ global_descriptor(gray)) > 0.999
    half = cv2.resize(img, (80, 60), interpolation=cv2.INTER_AREA)
    assert float(global_descriptor(img) @ global_descriptor(half)) > 0.95


@pytest.mark.parametrize("value", [0, 128, 255])
def test_blank_image_is_zero(value):
    d = global_descriptor(np.full((60, 80), value, np.uint8))
    assert not np.any(d)


def test_same_place_more_similar_than_other_scene():
    a, b = _frames(1), _frames(2)
    da = np.stack([global_descriptor(f.image) for f in a])
    db = np.stack([global_descriptor(f.image) for f in b])
    same_neighbour = np.mean([da[i] @ da[i + 1] for i in range(len(a) - 1)])
    cross = float(np.mean(da @ db.T))
    assert same_neighbour > cross + 0.1
    # a frame's best match among the other frames of its own sequence beats every frame of another scene
    for i in range(len(a)):
        others = np.delete(da, i, axis=0) @ da[i]
        assert others.max() > (db @ da[i]).max()
