"""map.db: round trip, atomic writing, read-only access, and clear errors for foreign, corrupt or newer files."""

from __future__ import annotations

import hashlib
import sqlite3

import cv2
import numpy as np
import pytest

from dm_vo.errors import DmVoError
from dm_vo.mapdb import FORMAT_NAME, SCHEMA_VERSION, MapReader, MapWriter
from dm_vo.types import Intrinsics


def _digest(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _write_map(path, n=3):
    rng = np.random.default_rng(0)
    K = Intrinsics(60.0, 61.0, 31.5, 23.5, 64, 48, (0.1, -0.05, 0.0, 0.0))
    data = []
    with MapWriter(path, meta={"pose_source": "gt", "matcher": "sift"}) as w:
        for i in range(n):
            img = cv2.resize((rng.random((6, 8, 3)) * 255).astype(np.uint8), (64, 48), interpolation=cv2.INTER_CUBIC)
            depth = rng.uniform(0.5, 5.0, (24, 32)).astype(np.float32)
            pose = np.eye(4)
            pose[:3, 3] = rng.normal(size=3)
            desc = rng.normal(size=16).astype(np.float32)
            w.add_keyframe(i, 0.5 * i, pose, K, img, depth if i != 1 else None, desc, name=f"kf{i}")
            data.append((img, depth, pose, desc))
        w.add_points(1, np.array([[3.0, 4.0], [10.5, 20.25]]), np.array([1.5, 2.5]))
        w.update_pose(2, np.diag([1.0, 1.0, 1.0, 1.0]))
    return K, data


def test_round_trip(tmp_path):
    path = tmp_path / "map.db"
    K, data = _write_map(path)
    with MapReader(path) as r:
        assert r.meta["format"] == FORMAT_NAME and int(r.meta["schema_version"]) == SCHEMA_VERSION
        assert r.meta["pose_source"] == "gt" and r.meta["matcher"] == "sift"
        assert len(r) == 3 and r.keyframe_ids() == [0, 1, 2]
        kf = r.keyframe(0)
        assert kf.intrinsics == K and kf.name == "kf0" and kf.timestamp == 0.0
        np.testing.assert_array_equal(kf.pose, data[0][2])
        np.testing.assert_allclose(kf.depth, data[0][1], atol=0.0006)  # millimetre PNG
        assert np.abs(kf.image.astype(int) - data[0][0]).mean() < 4  # JPEG: lossy but the same image
        np.testing.assert_array_equal(kf.descriptor, data[0][3])
        assert r.keyframe(1).depth is None
        np.testing.assert_array_equal(r.poses()[2], np.eye(4))
        uv, d = r.points(1)
        np.testing.assert_allclose(uv, [[3.0, 4.0], [10.5, 20.25]])
        np.testing.assert_allclose(d, [1.5, 2.5])
        assert r.points(0)[0].shape == (0, 2)
        ids, descs = r.descriptors()
        assert ids == [0, 1, 2] and descs.shape == (3, 16)
        with pytest.raises(DmVoError, match="no keyframe 7"):
            r.keyframe(7)


def test_failed_write_leaves_no_file(tmp_path):
    path = tmp_path / "map.db"
    with pytest.raises(RuntimeError):
        with MapWriter(path) as w:
            w.add_keyframe(0, 0.0, np.eye(4), Intrinsics(1, 1, 0, 0, 8, 8), np.zeros((8, 8), np.uint8))
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


def test_failed_write_keeps_previous_map(tmp_path):
    path = tmp_path / "map.db"
    _write_map(path)
    before = _digest(path)
    with pytest.raises(RuntimeError):
        with MapWriter(path):
            raise RuntimeError("boom")
    assert _digest(path) == before and [p.name for p in tmp_path.iterdir()] == ["map.db"]


def test_reader_is_read_only_and_never_modifies(tmp_path):
    path = tmp_path / "map.db"
    _write_map(path)
    before, mtime = _digest(path), path.stat().st_mtime_ns
    with MapReader(path) as r:
        list(r.keyframes())
        r.points(1)
        with pytest.raises(sqlite3.OperationalError, match="readonly"):
            r._db.execute("DELETE FROM keyframes")
    assert _digest(path) == before and path.stat().st_mtime_ns == mtime
    assert sorted(p.name for p in tmp_path.iterdir()) == ["map.db"]  # no journal / wal files left behind


def _assert_rejected(path, match):
    before = _digest(path)
    with pytest.raises(DmVoError, match=match) as e:
        MapReader(path)
    assert "\n" not in str(e.value)
    assert _digest(path) == before


def test_missing_file(tmp_path):
    with pytest.raises(DmVoError, match="no such map file"):
        MapReader(tmp_path / "nope.db")


def test_foreign_sqlite_file(tmp_path):
    path = tmp_path / "other.db"
    db = sqlite3.connect(path)
    db.execute("CREATE TABLE t (x)")
    db.commit()
    db.close()
    _assert_rejected(path, "not a dm-vo map")
    path2 = tmp_path / "other2.db"
    db = sqlite3.connect(path2)
    db.execute("CREATE TABLE meta (key TEXT, value TEXT)")
    db.execute("INSERT INTO meta VALUES ('format', 'colmap')")
    db.commit()
    db.close()
    _assert_rejected(path2, "not a dm-vo map")


@pytest.mark.parametrize("content", [b"", b"hello, this is not sqlite" * 10, bytes(range(256)) * 8])
def test_non_sqlite_file(tmp_path, content):
    path = tmp_path / "junk.db"
    path.write_bytes(content)
    _assert_rejected(path, "not a dm-vo map|corrupt")


def test_truncated_map(tmp_path):
    path = tmp_path / "map.db"
    _write_map(path, n=6)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 3])
    before = _digest(path)
    try:
        with MapReader(path) as r:  # the header may survive: then reading keyframes must fail cleanly
            for kf_id in r.keyframe_ids():
                r.keyframe(kf_id)
    except DmVoError as e:
        assert "\n" not in str(e)
    except sqlite3.DatabaseError as e:  # pragma: no cover - reported as a failure below
        pytest.fail(f"raw sqlite error escaped: {e}")
    assert _digest(path) == before


def test_newer_schema(tmp_path):
    path = tmp_path / "map.db"
    _write_map(path)
    db = sqlite3.connect(path)
    db.execute("UPDATE meta SET value=? WHERE key='schema_version'", (str(SCHEMA_VERSION + 1),))
    db.commit()
    db.close()
    _assert_rejected(path, "newer than this dm-vo")


def test_unreadable_schema_version(tmp_path):
    path = tmp_path / "map.db"
    _write_map(path)
    db = sqlite3.connect(path)
    db.execute("UPDATE meta SET value='one' WHERE key='schema_version'")
    db.commit()
    db.close()
    _assert_rejected(path, "unreadable schema version")


def test_points_many_at_once_and_length_mismatch(tmp_path):
    path = tmp_path / "map.db"
    rng = np.random.default_rng(1)
    uv, z = rng.uniform(0, 60, (500, 2)), rng.uniform(0.5, 4.0, 500)
    K = Intrinsics(60.0, 61.0, 31.5, 23.5, 64, 48)
    with MapWriter(path) as w:
        w.add_keyframe(4, 0.0, np.eye(4), K, np.zeros((48, 64), np.uint8))
        w.add_points(4, uv.astype(np.float32), z)
        w.add_points(4, np.zeros((0, 2)), np.zeros(0))
        with pytest.raises(DmVoError, match="500 points but 3 depths"):
            w.add_points(4, uv, z[:3])
    with MapReader(path) as r:
        got_uv, got_z = r.points(4)
        np.testing.assert_allclose(got_uv, uv.astype(np.float32))
        np.testing.assert_allclose(got_z, z)
    db = sqlite3.connect(path)
    assert db.execute("SELECT DISTINCT typeof(keyframe_id) FROM keyframe_points").fetchall() == [("integer",)]
    db.close()


# ---------------------------------------------------------------- found by fuzzing (tests/test_fuzz_mapdb.py)
@pytest.mark.parametrize("column, value, match", [
    ("depth_png", b"\x89PNG not really", "depth is not a 16-bit PNG"),  # before: AttributeError on None.astype
    ("pose", np.eye(4).tobytes()[:64], "pose is not 16 finite float64"),  # before: ValueError from reshape
    ("pose", np.full(16, np.nan).tobytes(), "pose is not 16 finite float64"),
    ("dist", "[0.1,", "dist is not a JSON list"),  # before: JSONDecodeError
    ("dist", 7, "dist is not a JSON list"),  # before: TypeError
    ("fx", "sixty", "intrinsics are not finite numbers"),
    ("fx", 0.0, "focal lengths > 0"),
    ("width", -3, "image size"),
    ("image_jpeg", b"", "image is corrupt"),  # before: cv2.error on an empty buffer
    ("descriptor", b"\x00\x01\x02", "descriptor is not float32"),  # before: ValueError from frombuffer
])
def test_corrupt_keyframe_values(tmp_path, column, value, match):
    path = tmp_path / "map.db"
    _write_map(path, n=3)
    db = sqlite3.connect(path)
    db.execute(f"UPDATE keyframes SET {column}=? WHERE id=1", (value,))
    db.commit()
    db.close()
    before = _digest(path)
    with MapReader(path) as r:
        r.keyframe(0)  # the other keyframes still read
        with pytest.raises(DmVoError, match=match) as e:
            r.keyframe(1)
        assert "\n" not in str(e.value) and "rebuild" in str(e.value)
        if column == "pose":
            with pytest.raises(DmVoError, match="pose"):
                r.poses()
    assert _digest(path) == before


def test_descriptors_of_different_lengths(tmp_path):
    path = tmp_path / "map.db"
    _write_map(path, n=3)
    db = sqlite3.connect(path)
    db.execute("UPDATE keyframes SET descriptor=? WHERE id=2", (np.ones(8, np.float32).tobytes(),))
    db.commit()
    db.close()
    with MapReader(path) as r, pytest.raises(DmVoError, match="common length"):
        r.descriptors()  # before: ValueError from np.stack


def test_invalid_utf8_text_and_bad_points(tmp_path):
    path = tmp_path / "map.db"
    _write_map(path, n=2)
    db = sqlite3.connect(path)
    db.execute("UPDATE meta SET value=CAST(x'80ff' AS TEXT) WHERE key='matcher'")
    db.commit()
    db.close()
    with pytest.raises(DmVoError, match="not a dm-vo map"):
        MapReader(path)  # before: UnicodeDecodeError from the sqlite3 module
    _write_map(path, n=2)
    db = sqlite3.connect(path)
    db.execute("INSERT INTO keyframe_points VALUES (1, 'u', 2.0, 3.0)")
    db.commit()
    db.close()
    with MapReader(path) as r, pytest.raises(DmVoError, match="sparse point"):
        r.points(1)  # before: ValueError from np.asarray
