"""Property-based fuzzing of the map reader (dm_vo/mapdb.py ``MapReader``), marked slow: random bytes, a real
map cut at any fraction or with flipped bytes, SQLite files with a wrong schema, and a right schema holding
wrong values (truncated or foreign blobs, NULLs, text for numbers, bad JSON). Every read method is called. The
property: valid keyframes (finite 4x4 pose, positive focal lengths, a decoded image, float32 depth,
1-D descriptors of one length) or a one-line DmVoError, and the file is never modified.
"""

from __future__ import annotations

import hashlib
import math
import sqlite3

import cv2
import numpy as np
import pytest
pytest.importorskip("hypothesis")  # the test extra; without it the default suite still collects
from hypothesis import given, strategies as st  # noqa: E402

from dm_vo.mapdb import FORMAT_NAME, MapReader
from tests.fuzz_support import fuzz_settings, outcome
from tests.test_mapdb import _write_map

pytestmark = pytest.mark.slow


class MapBytes(bytes):
    def __repr__(self) -> str:
        return f"<map.db, {len(self)} bytes>"


@pytest.fixture(scope="module")
def good_map(tmp_path_factory) -> MapBytes:
    p = tmp_path_factory.mktemp("mapdb") / "map.db"
    _write_map(p, n=4)
    return MapBytes(p.read_bytes())


def read_everything(path) -> list:
    """Call every read method of MapReader, checking what each returns."""
    out = []
    with MapReader(path) as r:
        n = len(r)
        ids = r.keyframe_ids()
        assert n == len(ids) and all(isinstance(i, int) for i in ids)
        d_ids, descs = r.descriptors()
        if descs is not None:
            assert descs.ndim == 2 and descs.dtype == np.float32 and len(d_ids) == len(descs)
        for kf_id, T in r.poses().items():
            assert T.shape == (4, 4) and np.all(np.isfinite(T))
        for kf_id in ids:
            kf = r.keyframe(kf_id)
            K = kf.intrinsics
            assert math.isfinite(K.fx) and K.fx > 0 and K.fy > 0 and K.width > 0 and K.height > 0
            assert kf.pose.shape == (4, 4) and np.all(np.isfinite(kf.pose))
            assert isinstance(kf.image, np.ndarray) and kf.image.dtype == np.uint8 and kf.image.ndim in (2, 3)
            if kf.depth is not None:
                assert kf.depth.dtype == np.float32 and kf.depth.ndim == 2
            if kf.descriptor is not None:
                assert kf.descriptor.ndim == 1 and kf.descriptor.dtype == np.float32
            uv, dep = r.points(kf_id)
            assert uv.shape == (len(dep), 2)
            out.append(kf_id)
    return out


def read_checked(path) -> None:
    before = hashlib.sha256(path.read_bytes()).hexdigest()
    outcome(read_everything, path)
    assert hashlib.sha256(path.read_bytes()).hexdigest() == before, "the reader modified the map"


@fuzz_settings(200)
@given(raw=st.binary(max_size=2000), sqlite_header=st.booleans())
def test_random_bytes(tmp_path, raw, sqlite_header):
    p = tmp_path / "map.db"
    p.write_bytes((b"SQLite format 3\0" if sqlite_header else b"") + raw)
    read_checked(p)


@fuzz_settings(300)
@given(frac=st.floats(0, 1, exclude_max=True))
def test_truncated(tmp_path, good_map, frac):
    p = tmp_path / "map.db"
    p.write_bytes(good_map[: int(len(good_map) * frac)])
    read_checked(p)


@fuzz_settings(300)
@given(data=st.data())
def test_byte_flips(tmp_path, good_map, data):
    buf = bytearray(good_map)
    for pos, x in data.draw(st.lists(st.tuples(st.integers(0, len(buf) - 1), st.integers(1, 255)), min_size=1,
                                     max_size=6)):
        buf[pos] ^= x
    p = tmp_path / "map.db"
    p.write_bytes(bytes(buf))
    read_checked(p)


# ------------------------------------------------------------------------ right format, wrong contents
def _jpeg() -> bytes:
    return cv2.imencode(".jpg", np.full((8, 8), 128, np.uint8))[1].tobytes()


def _png16() -> bytes:
    return cv2.imencode(".png", np.full((8, 8), 1000, np.uint16))[1].tobytes()


sql_value = st.one_of(
    st.none(), st.integers(-2**63, 2**63 - 1), st.floats(allow_nan=True), st.text(max_size=8),
    st.binary(max_size=140),
    st.sampled_from([np.eye(4).tobytes(), np.eye(4).tobytes()[:64], np.full(16, np.nan).tobytes(), _jpeg(),
                     _jpeg()[:30], _png16(), _png16()[:40], b"", "[0.1, 0.2, 0, 0]", "[1,", "null", "{}", '["a"]',
                     np.ones(16, np.float32).tobytes(), np.ones(3, np.float32).tobytes()[:5], 64, 48, 60.0, 0, -1]),
)
COLUMNS = ["id", "timestamp", "pose", "fx", "fy", "cx", "cy", "width", "height", "dist", "image_jpeg", "depth_png",
           "descriptor", "name"]
GOOD = {"timestamp": 0.5, "pose": np.eye(4).tobytes(), "fx": 60.0, "fy": 61.0, "cx": 31.5, "cy": 23.5, "width": 64,
        "height": 48, "dist": None, "image_jpeg": _jpeg(), "depth_png": None, "descriptor": None, "name": "kf"}


@fuzz_settings(400)
@given(rows=st.lists(st.dictionaries(st.sampled_from(COLUMNS[1:]), sql_value, max_size=4), min_size=1, max_size=3),
       points=st.lists(st.tuples(st.integers(-1, 3), sql_value, sql_value, sql_value), max_size=4),
       meta=st.dictionaries(st.sampled_from(["schema_version", "created", "pose_source"]),
                            st.one_of(st.text(max_size=6), st.sampled_from(["1", "0", "-1", "1.5", " 1", "99"])),
                            max_size=2))
def test_wrong_values(tmp_path, rows, points, meta):
    """The real schema without its constraints, a good row per keyframe with some columns replaced."""
    p = tmp_path / "map.db"
    p.unlink(missing_ok=True)
    db = sqlite3.connect(p)
    db.executescript("CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT);"
                     f"CREATE TABLE keyframes ({', '.join(COLUMNS)});"
                     "CREATE TABLE keyframe_points (keyframe_id, u, v, depth);")
    db.executemany("INSERT INTO meta VALUES (?, ?)", {"format": FORMAT_NAME, "schema_version": "1", **meta}.items())
    for i, change in enumerate(rows):
        row = {**GOOD, **change}
        db.execute(f"INSERT INTO keyframes VALUES ({', '.join('?' * len(COLUMNS))})", [i] + [row[c] for c in COLUMNS[1:]])
    db.executemany("INSERT INTO keyframe_points VALUES (?, ?, ?, ?)", points)
    db.commit()
    db.close()
    read_checked(p)


schema_sql = st.lists(st.sampled_from([
    "CREATE TABLE meta (key TEXT, value TEXT)",
    "CREATE TABLE meta (k, v, extra)",
    "CREATE TABLE keyframes (id INTEGER PRIMARY KEY)",
    "CREATE TABLE keyframes (id INTEGER PRIMARY KEY, pose BLOB, image_jpeg BLOB)",
    "CREATE TABLE keyframes (id, timestamp, pose, fx, fy, cx, cy, width, height, dist, image_jpeg, depth_png, "
    "descriptor, name)",
    "CREATE VIEW keyframes AS SELECT 1 AS id",
    "CREATE TABLE keyframe_points (keyframe_id)",
    f"INSERT INTO meta (key, value) VALUES ('format', '{FORMAT_NAME}')",
    "INSERT INTO meta (key, value) VALUES ('schema_version', '1')",
    "INSERT INTO meta VALUES ('format', 'other', 1)",
    "INSERT INTO keyframes (id) VALUES (1)",
    "INSERT INTO keyframes (id, pose, image_jpeg) VALUES (2, x'00', x'ffd8')",
]), max_size=8)


@fuzz_settings(300)
@given(statements=schema_sql)
def test_wrong_schema(tmp_path, statements):
    p = tmp_path / "map.db"
    p.unlink(missing_ok=True)
    db = sqlite3.connect(p)
    for sql in statements:
        try:
            db.execute(sql)
        except sqlite3.DatabaseError:
            pass  # e.g. the table does not exist in this combination
    db.commit()
    db.close()
    read_checked(p)
