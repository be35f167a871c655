"""Keyframe retrieval: ranking, exclusion, the retrieve-and-verify loop, and building the index from a map (with and
without stored descriptors)."""

from __future__ import annotations

import numpy as np
import pytest

from dm_vo.errors import DmVoError
from dm_vo.mapdb import MapReader, MapWriter
from dm_vo.reloc.descriptor import DESCRIPTOR_KIND, global_descriptor
from dm_vo.reloc.retrieval import KeyframeIndex, verify_in_order
from dm_vo.types import Intrinsics


def _unit(v):
    v = np.asarray(v, np.float32)
    return v / np.linalg.norm(v)


def test_query_ranks_by_cosine_and_excludes():
    idx = KeyframeIndex()
    for i, v in enumerate([[1, 0, 0], [0.9, 0.1, 0], [0, 1, 0], [0, 0, 1]]):
        idx.add(10 + i, _unit(v))
    got = idx.query(_unit([1, 0.05, 0]), k=3)
    assert [c.keyframe_id for c in got] == [10, 11, 12]
    assert got[0].score >= got[1].score >= got[2].score
    got = idx.query(_unit([1, 0.05, 0]), k=2, exclude={10})
    assert [c.keyframe_id for c in got] == [11, 12]
    assert [c.keyframe_id for c in idx.query(_unit([1, 0, 0]), k=5, min_score=0.5)] == [10, 11]
    assert KeyframeIndex().query(_unit([1, 0, 0]), k=3) == []


def test_keep_filters_and_search_verifies_in_rank_order_until_stop():
    idx = KeyframeIndex()
    for i, v in enumerate([[1, 0, 0], [0.9, 0.1, 0], [0.8, 0.2, 0], [0, 1, 0]]):
        idx.add(i, _unit(v))
    q = _unit([1, 0, 0])
    assert [c.keyframe_id for c in idx.query(q, k=2, keep=lambda kf: kf % 2 == 1)] == [1, 3]
    assert idx.query(q, k=0) == []
    seen = []

    def verify(c):
        seen.append(c.keyframe_id)
        return 10 * c.keyframe_id

    found = idx.search(q, 3, verify, exclude={0})
    assert seen == [1, 2, 3] and [(c.keyframe_id, r) for c, r in found] == [(1, 10), (2, 20), (3, 30)]
    seen.clear()
    found = idx.search(q, 4, verify, stop=lambda r: r >= 10, min_score=0.5)
    assert seen == [0, 1] and [r for _, r in found] == [0, 10]  # stopped at the first good enough result
    assert verify_in_order([], verify) == []


def test_dimension_mismatch_is_a_clear_error():
    idx = KeyframeIndex()
    idx.add(0, _unit([1, 0, 0]))
    with pytest.raises(DmVoError, match="descriptor"):
        idx.add(1, _unit([1, 0]))


def test_from_map_uses_stored_and_computes_missing(tmp_path):
    rng = np.random.default_rng(0)
    K = Intrinsics(50, 50, 31.5, 23.5, 64, 48)
    imgs = [(rng.random((48, 64, 3)) * 255).astype(np.uint8) for _ in range(3)]
    path = tmp_path / "m.db"
    with MapWriter(path, meta={"descriptor_kind": DESCRIPTOR_KIND}) as w:
        w.add_keyframe(0, 0.0, np.eye(4), K, imgs[0], descriptor=global_descriptor(imgs[0]))
        w.add_keyframe(1, 1.0, np.eye(4), K, imgs[1])  # no descriptor stored
        w.add_keyframe(2, 2.0, np.eye(4), K, imgs[2], descriptor=global_descriptor(imgs[2]))
    with MapReader(path) as r:
        idx = KeyframeIndex.from_map(r)
    assert idx.ids == [0, 1, 2]
    # keyframe 1's descriptor was computed from its (JPEG) image: it must retrieve itself first
    assert idx.query(global_descriptor(imgs[1]), k=1)[0].keyframe_id == 1
    assert idx.query(global_descriptor(imgs[2]), k=1)[0].keyframe_id == 2


def test_from_map_recomputes_foreign_descriptor_kind(tmp_path):
    rng = np.random.default_rng(1)
    K = Intrinsics(50, 50, 31.5, 23.5, 64, 48)
    imgs = [(rng.random((48, 64)) * 255).astype(np.uint8) for _ in range(2)]
    path = tmp_path / "m.db"
    with MapWriter(path, meta={"descriptor_kind": "some-network-v9"}) as w:
        for i, im in enumerate(imgs):
            w.add_keyframe(i, float(i), np.eye(4), K, im, descriptor=np.ones(7, np.float32))
    with MapReader(path) as r:
        idx = KeyframeIndex.from_map(r)
    assert idx.query(global_descriptor(imgs[1]), k=1)[0].keyframe_id == 1
