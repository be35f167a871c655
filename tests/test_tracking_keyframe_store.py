"""Keyframe stores (dm_vo.tracking.keyframe_store): the in-memory one round-trips image, depth and points; the
map.db one writes every keyframe event into the map being written and reads it back; both take a keyframe's refined
points when it leaves the tracking cache (dm_vo.tracking.keyframes.KeyframeMemory)."""

from __future__ import annotations

import numpy as np

from dm_vo.geometry.scale import SparseDepth
from dm_vo.mapdb import MapReader, MapWriter
from dm_vo.tracking.config import FrontendConfig
from dm_vo.tracking.keyframes import KeyframeMemory
from dm_vo.tracking.keyframe_store import MapKeyframeStore, MemoryKeyframeStore
from dm_vo.tracking.results import KeyframeEvent
from dm_vo.tracking.timing import Timings
from dm_vo.types import Frame, Intrinsics


def _event(kf_id, image, depth=None, uv=None, z=None, descriptor=None):
    h, w = image.shape[:2]
    frame = Frame(kf_id, 0.1 * kf_id, image, Intrinsics(50.0, 50.0, w / 2, h / 2, w, h), depth, name=f"kf{kf_id}")
    return KeyframeEvent(kf_id, frame, np.eye(4), uv, z, descriptor, depth)


def _image():
    yy, xx = np.mgrid[0:48, 0:64]
    return np.stack([xx * 3, yy * 4, (xx + yy) * 2], -1).astype(np.uint8)  # smooth: JPEG keeps it within a few levels


def test_memory_store_round_trip():
    img = _image()
    depth = np.random.default_rng(0).uniform(0.5, 4.0, (48, 64)).astype(np.float32)
    store = MemoryKeyframeStore()
    store.put(_event(3, img, depth))
    store.put(_event(4, img[..., 0], None, np.array([[1.0, 2.0]]), np.array([1.5])))
    got = store.get(3)
    assert got.image.shape == img.shape and np.abs(got.image.astype(int) - img).mean() < 3
    assert np.abs(got.depth - depth).max() <= 0.0006 and got.points_uv is None
    got = store.get(4)
    assert got.image.ndim == 2 and got.depth is None and got.points_depth.tolist() == [1.5]
    assert store.get(5) is None and len(store) == 2


def test_map_store_writes_the_map_and_reads_it_back(tmp_path):
    img = _image()
    depth = np.full((48, 64), 2.0, np.float32)
    computed = []

    def descriptor(image):
        computed.append(image.shape)
        return np.ones(8, np.float32)

    timings = Timings(["map"])
    with MapWriter(tmp_path / "map.db") as w:
        store = MapKeyframeStore(w, descriptor, timings)
        store.put(_event(0, img, depth, descriptor=np.full(8, 0.5, np.float32)))  # the frontend's descriptor
        store.put(_event(1, img, None, np.array([[3.0, 4.0], [5.0, 6.0]]), np.array([1.0, 2.0])))  # none: computed
        assert computed == [img.shape]
        got = store.get(0)
        assert np.allclose(got.depth, 2.0) and got.points_uv is None
        got = store.get(1)
        assert got.depth is None and got.points_depth.tolist() == [1.0, 2.0] and store.get(7) is None
    assert timings["map"] > 0
    r = MapReader(tmp_path / "map.db")
    kfs = {k.id: k for k in r.keyframes()}
    assert sorted(kfs) == [0, 1] and kfs[1].name == "kf1"
    assert np.allclose(kfs[0].descriptor, 0.5) and np.allclose(kfs[1].descriptor, 1.0)
    r.close()


def test_replace_points_in_both_stores(tmp_path):
    img = _image()
    new_uv, new_z = np.array([[7.0, 8.0], [9.0, 1.0], [2.0, 3.0]]), np.array([0.5, 0.6, 0.7])
    mem = MemoryKeyframeStore()
    mem.put(_event(2, img, None, np.array([[3.0, 4.0]]), np.array([1.0])))
    mem.replace_points(2, new_uv, new_z)
    mem.replace_points(9, new_uv, new_z)  # never stored: nothing to replace
    got = mem.get(2)
    assert np.array_equal(got.points_uv, new_uv) and np.array_equal(got.points_depth, new_z) and mem.get(9) is None
    with MapWriter(tmp_path / "map.db") as w:
        store = MapKeyframeStore(w)
        store.put(_event(2, img, None, np.array([[3.0, 4.0], [5.0, 6.0]]), np.array([1.0, 2.0])))
        store.replace_points(2, new_uv, new_z)
        got = store.get(2)
        assert np.array_equal(got.points_uv, new_uv) and np.array_equal(got.points_depth, new_z)
    r = MapReader(tmp_path / "map.db")
    uv, z = r.points(2)
    assert np.array_equal(uv, new_uv) and np.array_equal(z, new_z)  # the map keeps the replaced points only
    r.close()


def test_a_keyframe_leaving_the_cache_stores_its_refined_structure():
    """A monocular keyframe's structure refined after it was stored (the local BA rescales it while the keyframe is
    cached) is what a revisit reads back, and its median depth is what ``info`` keeps."""
    img = _image()
    store = MemoryKeyframeStore()
    mem = KeyframeMemory(FrontendConfig(recent_keyframes=1), store, lambda image: None)
    mem.mono = True
    for i in range(3):
        ev = _event(i, img, None, np.array([[10.0 + i, 20.0]]), np.array([2.0]))
        kf = mem.new(ev.frame, None, 0)
        kf.sparse, kf.median_depth = SparseDepth(ev.points_uv, ev.points_depth), 2.0
        mem.remember(kf)
        store.put(ev)
        mem.make_current(kf)
        if i == 0:  # refined after it was stored: depth x 1.5
            kf.sparse, kf.median_depth = SparseDepth(ev.points_uv, ev.points_depth * 1.5), 3.0
    assert 0 not in mem.cache  # the cache keeps recent_keyframes + 1 = 2
    assert store.get(0).points_depth.tolist() == [3.0] and mem.info[0].median_depth == 3.0
    assert store.get(1).points_depth.tolist() == [2.0]  # still cached: unchanged
    assert mem.load(0).sparse.z.tolist() == [3.0]
    mem.cache[1].sparse = SparseDepth(np.array([[11.0, 20.0]]), np.array([2.5]))
    mem.flush()  # the end of a run: the cached keyframes' structure as it is now, the cache unchanged
    assert store.get(1).points_depth.tolist() == [2.5] and store.get(2).points_depth.tolist() == [2.0]
    assert sorted(mem.cache) == [1, 2]
