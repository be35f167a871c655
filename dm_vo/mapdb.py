"""``map.db``: the SQLite map written by ``dm-vo run`` / ``dm-vo map`` and read by ``dm-vo relocalize``.

Schema (version 1)::

    meta(key TEXT PRIMARY KEY, value TEXT)
        format='dm-vo-map', schema_version='1', created (ISO time), pose_source ('vo' | 'gt'),
        matcher (name used to build it), descriptor_kind (global descriptor for retrieval), plus free keys
    keyframes(id INTEGER PRIMARY KEY, timestamp REAL, pose BLOB  -- 16 float64, camera-to-world, row-major
              fx, fy, cx, cy REAL, width, height INTEGER, dist TEXT  -- JSON list or NULL
              image_jpeg BLOB    -- the keyframe image, JPEG
              depth_png BLOB     -- uint16 PNG, millimetres, registered to the image (NULL if none)
              descriptor BLOB    -- float32 global descriptor (NULL if none)
              name TEXT)
    keyframe_points(keyframe_id INTEGER, u REAL, v REAL, depth REAL)
        sparse depth for monocular maps: pixel (u, v) of the keyframe image and its depth (metres or map
        units) along the camera z axis, from triangulation against neighbouring keyframes.

A map is written to a temporary file and renamed on ``close()``, so a failed run never leaves a
half-written map. Readers open it read-only and reject foreign, corrupt or newer files with a clear error.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import sqlite3
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np

from dm_vo.atomic import make_temp
from dm_vo.depth_codec import decode_depth_png, encode_depth_png
from dm_vo.errors import DmVoError
from dm_vo.types import Intrinsics

FORMAT_NAME = "dm-vo-map"
SCHEMA_VERSION = 1

_SCHEMA = """
CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE keyframes (
    id INTEGER PRIMARY KEY,
    timestamp REAL NOT NULL,
    pose BLOB NOT NULL,
    fx REAL NOT NULL, fy REAL NOT NULL, cx REAL NOT NULL, cy REAL NOT NULL,
    width INTEGER NOT NULL, height INTEGER NOT NULL,
    dist TEXT,
    image_jpeg BLOB NOT NULL,
    depth_png BLOB,
    descriptor BLOB,
    name TEXT
);
CREATE TABLE keyframe_points (
    keyframe_id INTEGER NOT NULL REFERENCES keyframes(id),
    u REAL NOT NULL, v REAL NOT NULL, depth REAL NOT NULL
);
CREATE INDEX keyframe_points_kf ON keyframe_points(keyframe_id);
"""


@dataclass
class Keyframe:
    id: int
    timestamp: float
    pose: np.ndarray  # 4x4 camera-to-world
    intrinsics: Intrinsics
    image: np.ndarray  # decoded JPEG (grayscale or BGR, as stored)
    depth: np.ndarray | None  # float32 metres
    descriptor: np.ndarray | None
    name: str = ""


DIST_COUNTS = (4, 5, 8, 12, 14)  # OpenCV distortion model sizes


def _blob_floats(blob, dtype, n: int | None) -> np.ndarray | None:
    """A blob of ``dtype`` values (exactly ``n`` of them when given, else at least one), all finite; else None."""
    if not isinstance(blob, bytes) or not blob or len(blob) % np.dtype(dtype).itemsize:
        return None
    a = np.frombuffer(blob, dtype).copy()
    return a if (n is None or a.size == n) and np.all(np.isfinite(a)) else None


def _real(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and bool(np.isfinite(v))


def _dist(text) -> tuple[float, ...] | None | str:
    """The stored distortion JSON as a tuple (None when absent), or a string saying why it is unusable."""
    if text is None:
        return None
    try:
        vals = json.loads(text) if isinstance(text, str) else None
    except ValueError:
        vals = None
    if not isinstance(vals, list) or len(vals) not in DIST_COUNTS or not all(_real(v) for v in vals):
        return "dist is not a JSON list of 4, 5, 8, 12 or 14 numbers"
    return tuple(float(v) for v in vals)


class MapWriter:
    """Writes a new map. Use as a context manager; the file appears only when the block succeeds."""

    def __init__(self, path: str | os.PathLike, meta: dict[str, str] | None = None, jpeg_quality: int = 90):
        self.path = Path(path)
        self._tmp = make_temp(self.path)  # named as dm_vo.atomic's temporaries: a killed run's is cleaned up
        self._tmp.unlink()
        self._db = sqlite3.connect(self._tmp)
        self._db.executescript(_SCHEMA)
        self.jpeg_quality = jpeg_quality
        base = {
            "format": FORMAT_NAME,
            "schema_version": str(SCHEMA_VERSION),
            "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        }
        base.update({k: str(v) for k, v in (meta or {}).items()})
        self._db.executemany("INSERT INTO meta VALUES (?, ?)", base.items())
        self._closed = False

    def set_meta(self, key: str, value) -> None:
        self._db.execute("INSERT OR REPLACE INTO meta VALUES (?, ?)", (key, str(value)))

    def add_keyframe(
        self,
        kf_id: int,
        timestamp: float,
        pose: np.ndarray,
        intrinsics: Intrinsics,
        image: np.ndarray,
        depth: np.ndarray | None = None,
        descriptor: np.ndarray | None = None,
        name: str = "",
    ) -> None:
        ok, jpg = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
        if not ok:
            raise DmVoError(f"map.db: could not encode keyframe {kf_id} as JPEG")
        self._db.execute(
            "INSERT OR REPLACE INTO keyframes VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?)",
            (
                int(kf_id),
                float(timestamp),
                np.asarray(pose, np.float64).reshape(16).tobytes(),
                intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy,
                intrinsics.width, intrinsics.height,
                None if intrinsics.dist is None else json.dumps(list(intrinsics.dist)),
                jpg.tobytes(),
                None if depth is None else encode_depth_png(depth, "map.db"),
                None if descriptor is None else np.asarray(descriptor, np.float32).tobytes(),
                name,
            ),
        )

    def update_pose(self, kf_id: int, pose: np.ndarray) -> None:
        self._db.execute(
            "UPDATE keyframes SET pose=? WHERE id=?", (np.asarray(pose, np.float64).reshape(16).tobytes(), int(kf_id))
        )

    def add_points(self, kf_id: int, uv: np.ndarray, depth: np.ndarray) -> None:
        uv = np.asarray(uv, np.float64).reshape(-1, 2)
        d = np.asarray(depth, np.float64).reshape(-1)
        if len(uv) != len(d):
            raise DmVoError(f"map.db: keyframe {kf_id}: {len(uv)} points but {len(d)} depths; pass one depth per point")
        rows = np.column_stack([np.full(len(d), float(kf_id)), uv, d]).tolist()  # one conversion, no per-point loop
        self._db.executemany("INSERT INTO keyframe_points VALUES (CAST(? AS INTEGER),?,?,?)", rows)

    def replace_points(self, kf_id: int, uv: np.ndarray, depth: np.ndarray) -> None:
        """The keyframe's sparse points become ``uv`` [P,2] / ``depth`` [P] (a monocular keyframe's structure after
        the local BA refined it)."""
        self._db.execute("DELETE FROM keyframe_points WHERE keyframe_id=?", (int(kf_id),))
        self.add_points(kf_id, uv, depth)

    def read_keyframe(self, kf_id: int) -> tuple[np.ndarray, np.ndarray | None, np.ndarray, np.ndarray] | None:
        """Image, depth (or None) and sparse points (uv [P,2], depth [P]) of a keyframe written so far, or None:
        VO relocalization reads old keyframes back instead of keeping them in memory."""
        row = self._db.execute("SELECT image_jpeg, depth_png FROM keyframes WHERE id=?", (int(kf_id),)).fetchone()
        if row is None:
            return None
        image = cv2.imdecode(np.frombuffer(row[0], np.uint8), cv2.IMREAD_UNCHANGED)
        if image is None:
            return None
        depth = None if row[1] is None else decode_depth_png(row[1], "map.db")
        pts = self._db.execute("SELECT u, v, depth FROM keyframe_points WHERE keyframe_id=?", (int(kf_id),)).fetchall()
        a = np.asarray(pts, np.float64).reshape(-1, 3)
        return image, depth, a[:, :2], a[:, 2]

    def close(self) -> None:
        if self._closed:
            return
        self._db.commit()
        self._db.close()
        os.replace(self._tmp, self.path)
        self._closed = True

    def abort(self) -> None:
        if self._closed:
            return
        self._db.close()
        self._tmp.unlink(missing_ok=True)
        self._closed = True

    def __enter__(self) -> "MapWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


class MapReader:
    """Read-only access to a map; never modifies the file."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        if not self.path.is_file():
            raise DmVoError(f"{self.path}: no such map file; build one with 'dm-vo run' or 'dm-vo map'")
        try:
            self._db = sqlite3.connect(f"file:{self.path.resolve()}?mode=ro", uri=True)
            rows = self._db.execute("SELECT key, value FROM meta").fetchall()
        except (sqlite3.Error, UnicodeDecodeError):
            raise DmVoError(f"{self.path}: not a dm-vo map (not an SQLite database or corrupt); rebuild it with 'dm-vo map'") from None
        self.meta = dict(rows)
        if self.meta.get("format") != FORMAT_NAME:
            raise DmVoError(f"{self.path}: SQLite file is not a dm-vo map (no format={FORMAT_NAME}); pass a map.db written by dm-vo")
        try:
            version = int(self.meta.get("schema_version", ""))
        except ValueError:
            raise DmVoError(f"{self.path}: map has an unreadable schema version; rebuild it") from None
        if version < 1:
            raise DmVoError(f"{self.path}: map has an unreadable schema version ({version}); rebuild it")
        if version > SCHEMA_VERSION:
            raise DmVoError(f"{self.path}: map schema version {version} is newer than this dm-vo ({SCHEMA_VERSION}); upgrade dm-vo")
        try:
            self._db.execute("SELECT id FROM keyframes LIMIT 1").fetchall()
        except (sqlite3.Error, UnicodeDecodeError):
            raise DmVoError(f"{self.path}: map is corrupt (keyframes table unreadable); rebuild it") from None

    def __len__(self) -> int:
        return int(self._query("SELECT COUNT(*) FROM keyframes")[0][0])

    def keyframe_ids(self) -> list[int]:
        ids = [r[0] for r in self._query("SELECT id FROM keyframes ORDER BY id")]
        if not all(isinstance(i, int) for i in ids):
            raise self._corrupt("a keyframe id is not an integer")
        return ids

    def _corrupt(self, what: str) -> DmVoError:
        return DmVoError(f"{self.path}: map is corrupt ({what}); rebuild it with 'dm-vo map' or 'dm-vo run'")

    def descriptors(self) -> tuple[list[int], np.ndarray | None]:
        """All keyframe ids with a global descriptor, and the descriptors stacked [M,D] (None if there are none)."""
        ids, descs = [], []
        for kf_id, blob in self._query("SELECT id, descriptor FROM keyframes WHERE descriptor IS NOT NULL ORDER BY id"):
            d = _blob_floats(blob, np.float32, None)
            if d is None or (descs and d.size != descs[0].size):
                raise self._corrupt(f"keyframe {kf_id}: descriptor is not float32 values of the common length")
            ids.append(kf_id)
            descs.append(d)
        return ids, (np.stack(descs) if descs else None)

    def poses(self) -> dict[int, np.ndarray]:
        return {kf_id: self._pose(kf_id, blob) for kf_id, blob in self._query("SELECT id, pose FROM keyframes")}

    def _pose(self, kf_id, blob) -> np.ndarray:
        T = _blob_floats(blob, np.float64, 16)
        if T is None:
            raise self._corrupt(f"keyframe {kf_id}: pose is not 16 finite float64 values")
        return T.reshape(4, 4)

    def _query(self, sql: str, params: tuple = ()) -> list[tuple]:
        """Run a read query; a file damaged past its header is a clear error, not a raw sqlite exception."""
        try:
            return self._db.execute(sql, params).fetchall()
        except (sqlite3.Error, UnicodeDecodeError) as e:
            raise DmVoError(f"{self.path}: map is corrupt ({e}); rebuild it with 'dm-vo map' or 'dm-vo run'") from None

    def keyframe(self, kf_id: int) -> Keyframe:
        rows = self._query(
            "SELECT id, timestamp, pose, fx, fy, cx, cy, width, height, dist, image_jpeg, depth_png, descriptor, name "
            "FROM keyframes WHERE id=?",
            (int(kf_id),),
        )
        row = rows[0] if rows else None
        if row is None:
            raise DmVoError(f"{self.path}: no keyframe {kf_id} in the map")
        kid, ts, pose, fx, fy, cx, cy, w, h, dist, jpg, dpng, desc, name = row
        image = cv2.imdecode(np.frombuffer(jpg, np.uint8), cv2.IMREAD_UNCHANGED) if isinstance(jpg, bytes) and jpg else None
        if image is None or image.dtype != np.uint8:
            raise DmVoError(f"{self.path}: keyframe {kf_id} image is corrupt; rebuild the map")
        if not (_real(ts) and all(_real(v) for v in (fx, fy, cx, cy)) and fx > 0 and fy > 0):
            raise self._corrupt(f"keyframe {kf_id}: timestamp or intrinsics are not finite numbers, focal lengths > 0")
        if not all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in (w, h)):
            raise self._corrupt(f"keyframe {kf_id}: image size {w!r}x{h!r} is not positive integers")
        dist = _dist(dist)
        if isinstance(dist, str):
            raise self._corrupt(f"keyframe {kf_id}: {dist}")
        descriptor = None if desc is None else _blob_floats(desc, np.float32, None)
        if desc is not None and descriptor is None:
            raise self._corrupt(f"keyframe {kf_id}: descriptor is not float32 values")
        try:
            depth = None if dpng is None else decode_depth_png(dpng)
        except DmVoError:
            raise self._corrupt(f"keyframe {kf_id}: depth is not a 16-bit PNG") from None
        return Keyframe(
            id=kid,
            timestamp=float(ts),
            pose=self._pose(kf_id, pose),
            intrinsics=Intrinsics(float(fx), float(fy), float(cx), float(cy), w, h, dist),
            image=image,
            depth=depth,
            descriptor=descriptor,
            name=name if isinstance(name, str) else "",
        )

    def keyframes(self) -> Iterator[Keyframe]:
        for kf_id in self.keyframe_ids():
            yield self.keyframe(kf_id)

    def points(self, kf_id: int) -> tuple[np.ndarray, np.ndarray]:
        """Sparse (u, v) [P,2] and depth [P] stored for a keyframe (empty arrays if none)."""
        rows = self._query("SELECT u, v, depth FROM keyframe_points WHERE keyframe_id=?", (int(kf_id),))
        if not rows:
            return np.zeros((0, 2)), np.zeros((0,))
        if not all(_real(v) for r in rows for v in r):
            raise self._corrupt(f"keyframe {kf_id}: a sparse point is not three finite numbers")
        a = np.asarray(rows, dtype=np.float64)
        return a[:, :2], a[:, 2]

    def close(self) -> None:
        self._db.close()

    def __enter__(self) -> "MapReader":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
