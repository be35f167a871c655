"""Keyframe memory: the tracking cache (current + recent keyframes, with features), what is remembered of EVERY
keyframe (``KeyframeInfo``: enough to reload it), and old keyframes loaded back from the ``KeyframeStore``
(features re-extracted) into an LRU of ``reloc_cache_keyframes``."""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from dm_vo.geometry.rolling_shutter import is_rolling, row_offsets, to_frame_time
from dm_vo.geometry.scale import SparseDepth, backproject, depth_at
from dm_vo.tracking.config import FrontendConfig
from dm_vo.tracking.keyframe_store import KeyframeStore
from dm_vo.types import Frame, Intrinsics


@dataclass
class Keyframe:
    id: int
    frame_index: int
    timestamp: float
    frame: Frame
    feats: Any
    segment: int
    depth: np.ndarray | None = None  # dense metric depth
    sparse: SparseDepth | None = None  # sparse map-scale depth (monocular)
    first_inliers: int = 0
    median_depth: float = 1.0
    descriptor: np.ndarray | None = None  # global descriptor (retrieval)


@dataclass
class KeyframeInfo:
    """What the frontend remembers of EVERY keyframe (the pose is in the graph): enough to reload it."""

    segment: int
    frame_index: int
    intrinsics: Intrinsics
    median_depth: float
    first_inliers: int = 0


def structure_depth(kf: Keyframe, kpts0: np.ndarray, cfg: FrontendConfig) -> np.ndarray:
    """Depth of ``kf``'s pixels ``kpts0``: dense depth in [depth_min, depth_max], else its sparse points within
    ``assoc_radius_px``; 0 where unknown."""
    if kf.depth is not None:
        z = depth_at(kf.depth, kpts0, (kf.frame.intrinsics.width, kf.frame.intrinsics.height))
        z[(z < cfg.depth_min) | (z > cfg.depth_max)] = 0.0
        return z
    if kf.sparse is not None:
        return kf.sparse.lookup(kpts0, cfg.assoc_radius_px)
    return np.zeros(len(kpts0))


def keyframe_points(kf: Keyframe, kpts0: np.ndarray, x0: np.ndarray, z: np.ndarray) -> np.ndarray:
    """3-D points [N,3] in ``kf``'s camera at its timestamp from its keypoints [N,2], their normalised coordinates
    and depth [N] (rolling-shutter rows moved to the timestamp when the keyframe's velocity is known)."""
    X = backproject(x0, z)
    intr = kf.frame.intrinsics
    if is_rolling(intr, kf.frame.velocity):
        X = to_frame_time(X, row_offsets(kpts0, intr), kf.frame.velocity)
    return X


class KeyframeMemory:
    """Keyframes by id: ``cache`` (current + ``recent_keyframes`` + the last of the previous segment, with
    features), ``info`` of every keyframe, the LRU ``loaded`` of reloaded old ones, and the ``store``.
    ``mono`` (set by the frontend once the mode is known) decides whether new keyframes keep the frame's depth."""

    def __init__(self, cfg: FrontendConfig, store: KeyframeStore | None, extract: Callable[[np.ndarray], Any]):
        self.cfg = cfg
        self.store = store
        self._extract = extract
        self.mono: bool | None = None
        self.cache: dict[int, Keyframe] = {}
        self.order: list[int] = []  # cached ids, oldest first; the last is the current keyframe
        self.times: dict[int, float] = {}
        self.info: dict[int, KeyframeInfo] = {}
        self.loaded: OrderedDict[int, Keyframe] = OrderedDict()
        self.current: Keyframe | None = None
        self.prev_segment_kf: Keyframe | None = None  # the previous segment's last keyframe, until reconnected
        self.next_id = 0
        self.last_intrinsics: Intrinsics | None = None

    def new(self, frame: Frame, feats: Any, segment: int) -> Keyframe:
        """A keyframe made of ``frame`` with the next id (dense depth and its median in RGB-D runs)."""
        kf = Keyframe(self.next_id, frame.index, frame.timestamp, frame, feats, segment)
        self.next_id += 1
        if not self.mono and frame.depth is not None:
            kf.depth = frame.depth
            valid = frame.depth[(frame.depth > self.cfg.depth_min) & (frame.depth < self.cfg.depth_max)]
            kf.median_depth = float(np.median(valid)) if valid.size else 1.0
        return kf

    def give_back_id(self) -> None:
        """The keyframe just made by ``new`` was not used: its id goes to the next one."""
        self.next_id -= 1

    def remember(self, kf: Keyframe) -> None:
        self.info[kf.id] = KeyframeInfo(kf.segment, kf.frame_index, kf.frame.intrinsics, kf.median_depth)

    def set_first_inliers(self, kf: Keyframe, n: int) -> None:
        kf.first_inliers = n
        if kf.id in self.info:
            self.info[kf.id].first_inliers = n

    def make_current(self, kf: Keyframe) -> None:
        """``kf`` becomes the tracking reference; the cache keeps the newest ``recent_keyframes`` + 1 (and the
        previous segment's last keyframe)."""
        self.loaded.pop(kf.id, None)
        self.cache[kf.id] = kf
        self.order = [k for k in self.order if k != kf.id] + [kf.id]
        self.times[kf.id] = kf.timestamp
        self.current = kf
        keep = set(self.order[-(self.cfg.recent_keyframes + 1):])
        if self.prev_segment_kf is not None:
            keep.add(self.prev_segment_kf.id)
        for kid in list(self.cache):
            if kid not in keep:
                self._retire(self.cache.pop(kid))
        self.order = [k for k in self.order if k in keep]

    def flush(self) -> None:
        """The end of a run: every cached keyframe's structure goes to the store as it is now (``_retire``), so the
        map keeps the refined points of the last keyframes too; the cache stays as it was."""
        for kf in self.cache.values():
            self._retire(kf)

    def _retire(self, kf: Keyframe) -> None:
        """``kf`` leaves the tracking cache: its sparse structure as the local BA left it (refined and rescaled
        since the keyframe was stored) goes to the store and its median depth to ``info``, so a revisit or a
        relocalization reads back the structure its pose was refined with, not the one it was made with."""
        if kf.sparse is None or kf.depth is not None:
            return
        if kf.id in self.info:
            self.info[kf.id].median_depth = kf.median_depth
        replace = getattr(self.store, "replace_points", None)  # optional in a user's store
        if replace is not None and len(kf.sparse.z):
            replace(kf.id, kf.sparse.uv, kf.sparse.z)

    def recent(self, newest: int | None = None) -> list[Keyframe]:
        """Cached keyframes, oldest first (the last ``newest`` of the order, when given)."""
        ids = self.order if newest is None else self.order[-newest:]
        return [self.cache[k] for k in ids if k in self.cache]

    def load(self, kf_id: int) -> Keyframe | None:
        """An old keyframe with features: from the tracking cache, the LRU, or the store (re-extracted)."""
        kf = self.cache.get(kf_id)
        if kf is not None:
            return kf
        kf = self.loaded.get(kf_id)
        if kf is not None:
            self.loaded.move_to_end(kf_id)
            return kf
        info = self.info.get(kf_id)
        stored = self.store.get(kf_id) if info is not None and self.store is not None else None
        if stored is None or stored.image is None:
            return None
        intr = info.intrinsics
        if stored.image.shape[1] != intr.width or stored.image.shape[0] != intr.height:
            return None
        ts = self.times.get(kf_id, 0.0)
        frame = Frame(info.frame_index, ts, stored.image, intr, depth=stored.depth)
        kf = Keyframe(kf_id, info.frame_index, ts, frame, self._extract(stored.image), info.segment,
                      first_inliers=info.first_inliers, median_depth=info.median_depth)
        if not self.mono and stored.depth is not None:
            kf.depth = stored.depth
        if stored.points_uv is not None and stored.points_depth is not None and len(stored.points_depth):
            kf.sparse = SparseDepth(stored.points_uv, stored.points_depth)
        if self.cfg.reloc_cache_keyframes > 0:
            self.loaded[kf_id] = kf
            while len(self.loaded) > self.cfg.reloc_cache_keyframes:
                self.loaded.popitem(last=False)
        return kf

    def focal(self) -> float:
        """Mean focal length of the current keyframe's camera (of the last frame before there is one)."""
        intr = self.current.frame.intrinsics if self.current is not None else self.last_intrinsics
        return 0.5 * (intr.fx + intr.fy) if intr is not None else 500.0
