"""Where old keyframes live once they leave the tracking cache: ``MemoryKeyframeStore`` (RAM, compressed as in
map.db; for tests and scripts) or ``MapKeyframeStore`` (the map.db ``run_sequence`` is writing: the store IS the
map writer, so old keyframes cost no RAM). The frontend ``put``s every keyframe event and ``get``s an old
keyframe back when relocalization or keyframe reuse needs it."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable, Protocol

import cv2
import numpy as np

from dm_vo.depth_codec import decode_depth_png, encode_depth_png
from dm_vo.tracking.results import KeyframeEvent
from dm_vo.tracking.timing import Timings

if TYPE_CHECKING:
    from dm_vo.mapdb import MapWriter


@dataclass
class StoredKeyframe:
    """A keyframe as a ``KeyframeStore`` gives it back: image, dense depth (RGB-D) or sparse points (monocular)."""

    image: np.ndarray
    depth: np.ndarray | None = None
    points_uv: np.ndarray | None = None
    points_depth: np.ndarray | None = None


class KeyframeStore(Protocol):
    """``put`` is called with every new keyframe (after the frame that made it); ``get`` may return None (then
    the keyframe is not a relocalization candidate). A store may also have ``replace_points(kf_id, uv, depth)``: the
    frontend then gives a monocular keyframe its sparse points as they are when it leaves the tracking cache (the
    local BA refines and rescales them while it is there; both stores here have it)."""

    def put(self, event: KeyframeEvent) -> None: ...

    def get(self, kf_id: int) -> StoredKeyframe | None: ...


class MemoryKeyframeStore:
    """Keyframes kept in RAM, compressed (JPEG image, millimetre PNG depth, as in map.db): the default store of
    a standalone ``Frontend``."""

    def __init__(self, jpeg_quality: int = 95):
        self.jpeg_quality = jpeg_quality
        self._data: dict[int, tuple[bytes, bytes | None, np.ndarray | None, np.ndarray | None]] = {}

    def __len__(self) -> int:
        return len(self._data)

    def put(self, event: KeyframeEvent) -> None:
        ok, jpg = cv2.imencode(".jpg", event.frame.image, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
        if not ok:
            return
        depth = None if event.depth is None else encode_depth_png(event.depth)
        self._data[int(event.kf_id)] = (jpg.tobytes(), depth, event.points_uv, event.points_depth)

    def replace_points(self, kf_id: int, uv: np.ndarray, depth: np.ndarray) -> None:
        entry = self._data.get(int(kf_id))
        if entry is not None:
            self._data[int(kf_id)] = (entry[0], entry[1], np.asarray(uv, np.float64), np.asarray(depth, np.float64))

    def get(self, kf_id: int) -> StoredKeyframe | None:
        entry = self._data.get(int(kf_id))
        if entry is None:
            return None
        jpg, depth, uv, z = entry
        image = cv2.imdecode(np.frombuffer(jpg, np.uint8), cv2.IMREAD_UNCHANGED)
        return StoredKeyframe(image, None if depth is None else decode_depth_png(depth), uv, z)


class MapKeyframeStore:
    """The keyframe store backed by the map.db being written: ``put`` writes the keyframe (pose estimate, image,
    depth, global descriptor, sparse points) and ``get`` reads it back. ``descriptor``: computes the map's global
    descriptor of a keyframe the frontend has none for (None: no descriptors in the map). Its seconds go to
    ``timings["map"]`` when ``timings`` is given."""

    def __init__(self, writer: MapWriter, descriptor: Callable[[np.ndarray], np.ndarray] | None = None,
                 timings: Timings | None = None):
        self.writer = writer
        self.descriptor = descriptor
        self.timings = timings if timings is not None else Timings(["map"])

    def put(self, event: KeyframeEvent) -> None:
        desc = None
        if self.descriptor is not None:  # the frontend's own (relocalization) descriptor when it has one
            desc = event.descriptor if event.descriptor is not None else self.descriptor(event.frame.image)
        f = event.frame
        with self.timings.timed("map"):
            self.writer.add_keyframe(event.kf_id, f.timestamp, event.pose, f.intrinsics, f.image, event.depth, desc,
                                     f.name)
            if event.points_uv is not None and len(event.points_uv):
                self.writer.add_points(event.kf_id, event.points_uv, event.points_depth)

    def replace_points(self, kf_id: int, uv: np.ndarray, depth: np.ndarray) -> None:
        with self.timings.timed("map"):
            self.writer.replace_points(kf_id, uv, depth)

    def get(self, kf_id: int) -> StoredKeyframe | None:
        with self.timings.timed("map"):
            got = self.writer.read_keyframe(kf_id)
        if got is None:
            return None
        image, depth, uv, z = got
        return StoredKeyframe(image, depth, uv if len(z) else None, z if len(z) else None)
