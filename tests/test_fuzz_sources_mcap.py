"""Property-based fuzzing of the MCAP reader (dm_vo/sources/mcap_source.py), marked slow.

Logs are written with the real mcap writers first (Foxglove protobuf in one zstd chunk, in many small plain or
zstd chunks and without chunks; ROS 2 cdr), then damaged: cut at every fraction, bytes flipped, record lengths
overwritten, chunk payloads corrupted, and channels written with wrong or random schemas. The property: every
input gives valid frames or a one-line DmVoError, never another exception or a hang; a cut log yields exactly
the image messages the mcap library itself can still read, each intact, with a "truncated" warning.
"""

from __future__ import annotations

import contextlib
import struct
from pathlib import Path

import cv2
import numpy as np
import pytest
pytest.importorskip("hypothesis")  # the test extra; without it the default suite still collects
from hypothesis import given, strategies as st  # noqa: E402

from dm_vo.sources import open_source
from tests.fuzz_support import IntactFiles, check_log_frames, flip_bytes, fuzz_settings, outcome, quiet_sources  # noqa: F401 (quiet_sources: autouse fixture)
from tests.test_sources_mcap import H, W, _foxglove_descriptor, textured, write_foxglove, write_ros2

pytestmark = pytest.mark.slow
N_FRAMES = 8
MAGIC_LEN = 8
OP_CHUNK = 0x06
VARIANTS = ("fox_one_chunk", "fox_small_plain", "fox_small_zstd", "fox_unchunked", "ros2")


@contextlib.contextmanager
def mcap_writer_options(**kw):
    """Make the protobuf writer build its mcap.writer.Writer with ``kw`` (chunk size, compression, chunking)."""
    import mcap_protobuf.writer as pw
    from mcap.writer import Writer

    orig = pw.McapWriter
    pw.McapWriter = lambda output, **call_kw: Writer(output, **{**call_kw, **kw})  # ours win over its defaults
    try:
        yield
    finally:
        pw.McapWriter = orig


def write_variant(path: Path, variant: str) -> Path:
    from mcap.writer import CompressionType

    if variant == "ros2":
        return write_ros2(path, n=N_FRAMES)
    opts = {
        "fox_one_chunk": {},
        "fox_small_plain": {"chunk_size": 2048, "compression": CompressionType.NONE},
        "fox_small_zstd": {"chunk_size": 2048, "compression": CompressionType.ZSTD},
        "fox_unchunked": {"use_chunking": False},
    }[variant]
    with mcap_writer_options(**opts):
        return write_foxglove(path, n=N_FRAMES)


def expected_image(variant: str, timestamp: float) -> np.ndarray:
    """What the writer put at ``timestamp`` (frame stamps are t0 + i * dt in both writers)."""
    t0, dt = (2000.0, 0.05) if variant == "ros2" else (1000.0, 0.1)
    img = textured(int(round((timestamp - t0) / dt)))
    return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if variant == "ros2" else img


IMAGE_TOPIC = {"ros2": "/cam/image_raw"}


@pytest.fixture(scope="module")
def logs(tmp_path_factory) -> IntactFiles:
    d = tmp_path_factory.mktemp("mcap_bases")
    return IntactFiles("logs", {v: write_variant(d / f"{v}.mcap", v).read_bytes() for v in VARIANTS})


def outer_records(data: bytes) -> list[tuple[int, int, int]]:
    """(offset, opcode, body length) of every top-level record of an intact MCAP file."""
    out, pos = [], MAGIC_LEN
    while pos + 9 <= len(data) - MAGIC_LEN:
        op, n = data[pos], struct.unpack_from("<Q", data, pos + 1)[0]
        out.append((pos, op, n))
        pos += 9 + n
    return out


def images_mcap_can_read(path: Path, topic: str) -> int:
    """How many messages on ``topic`` the mcap library itself yields from a (possibly cut) file, in file order."""
    from mcap.reader import NonSeekingReader

    n = 0
    with open(path, "rb") as f:
        try:
            for _, channel, _ in NonSeekingReader(f).iter_messages(log_time_order=False):
                n += channel.topic == topic
        except Exception:  # noqa: BLE001 - the oracle: everything before the first failure counts
            pass
    return n


def read_frames(path: Path, **options):
    src = open_source(path, **options)
    return src, list(src)


def check_frames(frames, variant: str | None) -> None:
    """Frames are well formed and in time order; with ``variant`` their images equal what was written."""
    check_log_frames(frames, (H, W), None if variant is None else lambda t: expected_image(variant, t))


@fuzz_settings(300)
@given(variant=st.sampled_from(VARIANTS), frac=st.floats(0.0, 1.0, exclude_max=True), data=st.data())
def test_truncated_at_any_fraction(tmp_path, logs, variant, frac, data):
    """Cut at any fraction of the file, or exactly at a record boundary (where a reader may see a clean end)."""
    log = logs[variant]
    boundaries = [r[0] for r in outer_records(log)]
    cut = data.draw(st.one_of(st.just(int(len(log) * frac)), st.sampled_from(boundaries)))
    p = tmp_path / "cut.mcap"
    p.write_bytes(log[:cut])
    readable = images_mcap_can_read(p, IMAGE_TOPIC.get(variant, "/camera/image/compressed")) if cut >= MAGIC_LEN else 0
    got, err = outcome(read_frames, p)
    if readable == 0:
        assert err is not None, "a cut log with no readable image must raise"
        assert any(w in err.replace(str(p), "") for w in ("truncated", "damaged", "bad magic")), err
        return
    assert err is None, f"{readable} image(s) readable, but: {err}"
    src, frames = got
    assert len(frames) == readable
    check_frames(frames, variant)
    assert src.stats.truncated and any("truncated" in w for w in src.stats.warnings)


@fuzz_settings(300)
@given(variant=st.sampled_from(VARIANTS), policy=st.sampled_from(["skip", "error"]), data=st.data())
def test_byte_flips(tmp_path, logs, variant, policy, data):
    buf = flip_bytes(logs[variant], data)
    p = tmp_path / "flipped.mcap"
    p.write_bytes(bytes(buf))
    got, _ = outcome(read_frames, p, on_bad_frame=policy)
    if got is not None:
        check_frames(got[1], None)


@fuzz_settings(200)
@given(variant=st.sampled_from(VARIANTS), data=st.data())
def test_record_length_overwritten(tmp_path, logs, variant, data):
    buf = bytearray(logs[variant])
    recs = outer_records(bytes(buf))
    off, _, _ = data.draw(st.sampled_from(recs))
    value = data.draw(st.one_of(st.integers(0, 2**64 - 1), st.integers(0, 4 * len(buf)),
                                st.sampled_from([0, 1, 2**31, 2**32, 2**63, 2**64 - 1])))
    struct.pack_into("<Q", buf, off + 1, value)
    p = tmp_path / "badlen.mcap"
    p.write_bytes(bytes(buf))
    got, _ = outcome(read_frames, p, on_bad_frame="skip")
    if got is not None:
        check_frames(got[1], None)


def images_in_chunk(path: Path, offset: int, topic: str) -> int:
    """Messages on ``topic`` in the chunk at ``offset`` of an intact file (read with mcap's own records API)."""
    from mcap.reader import SeekingReader
    from mcap.records import Chunk
    from mcap.data_stream import ReadDataStream
    from mcap.stream_reader import breakup_chunk

    with open(path, "rb") as f:
        summary = SeekingReader(f).get_summary()
        ids = {cid for cid, c in summary.channels.items() if c.topic == topic}
        f.seek(offset + 9)
        return sum(getattr(r, "channel_id", None) in ids for r in breakup_chunk(Chunk.read(ReadDataStream(f))))


@fuzz_settings(150)
@given(variant=st.sampled_from(("fox_small_plain", "fox_small_zstd")), data=st.data())
def test_corrupt_chunk_loses_only_its_own_frames(tmp_path, logs, variant, data):
    """One chunk's payload overwritten, summary intact: every frame of the other chunks is read, with a warning
    (CRC or decompression catches the damage); when the damage takes the calibration, a one-line error says so."""
    buf = bytearray(logs[variant])
    chunks = [(o, n) for o, op, n in outer_records(bytes(buf)) if op == OP_CHUNK]
    k = data.draw(st.integers(0, len(chunks) - 1))
    off, n = chunks[k]
    name_len_at = off + 9 + 8 + 8 + 8 + 4  # past start/end time, uncompressed size, uncompressed crc
    start = name_len_at + 4 + struct.unpack_from("<I", buf, name_len_at)[0] + 8  # past compression name, records length
    end = off + 9 + n
    lo = data.draw(st.integers(start, end - 1))
    hi = data.draw(st.integers(lo + 1, end))
    junk = data.draw(st.sampled_from(["zeros", "random", "ones"]))
    fill = {"zeros": b"\0" * (hi - lo), "ones": b"\xff" * (hi - lo)}.get(junk) or bytes(
        np.random.default_rng(data.draw(st.integers(0, 2**32 - 1))).integers(0, 256, hi - lo, dtype=np.uint8))
    if fill == bytes(buf[lo:hi]):
        return
    buf[lo:hi] = fill
    p = tmp_path / "badchunk.mcap"
    p.write_bytes(bytes(buf))
    intact = tmp_path / "intact.mcap"
    intact.write_bytes(logs[variant])
    lost = images_in_chunk(intact, off, "/camera/image/compressed")
    calib_lost = images_in_chunk(intact, off, "/camera/calibration") > 0
    got, err = outcome(read_frames, p, on_bad_frame="skip")
    if calib_lost:
        assert err is not None and "corrupt" in err.replace(str(p), ""), err
        return
    assert err is None, err
    src, frames = got
    check_frames(frames, variant)
    assert len(frames) == N_FRAMES - lost
    assert src.stats.skipped_damaged == 1 and any("corrupt" in w for w in src.stats.warnings)


# --------------------------------------------------------------------------- wrong / random schemas
SCHEMA_NAMES = ["foxglove.CompressedImage", "foxglove.RawImage", "sensor_msgs/msg/Image", "sensor_msgs/Image",
                "sensor_msgs/msg/CompressedImage", "foxglove.CameraCalibration", "sensor_msgs/msg/CameraInfo",
                "foxglove.PoseInFrame", "geometry_msgs/msg/PoseStamped", "std_msgs/String"]
ENCODINGS = ["protobuf", "ros2msg", "ros2idl", "ros1msg", "jsonschema", "", "flatbuffer"]
MSG_ENCODINGS = ["protobuf", "cdr", "ros1", "json", "", "cbor"]


def _descriptor_of(name: str) -> bytes:
    """A FileDescriptorSet for a real foxglove message (possibly not the one the channel claims)."""
    import foxglove_schemas_protobuf.CompressedImage_pb2 as ci
    import foxglove_schemas_protobuf.PoseInFrame_pb2 as pf

    return _foxglove_descriptor(ci if "Image" in name else pf)


channel_spec = st.fixed_dictionaries({
    "topic": st.sampled_from(["/camera/image/compressed", "/cam/image_raw", "/camera/depth", "/camera/calibration",
                              "/x"]),
    "schema_name": st.one_of(st.sampled_from(SCHEMA_NAMES), st.text(max_size=20)),
    "schema_encoding": st.sampled_from(ENCODINGS),
    "schema_data": st.one_of(st.binary(max_size=64), st.sampled_from(["image_desc", "pose_desc", "ros2_image"])),
    "message_encoding": st.sampled_from(MSG_ENCODINGS),
    "payloads": st.lists(st.binary(max_size=96), min_size=0, max_size=4),
})


@fuzz_settings(300)
@given(chans=st.lists(channel_spec, min_size=1, max_size=3), with_intrinsics=st.booleans())
def test_wrong_schemas(tmp_path, chans, with_intrinsics):
    from mcap.writer import Writer

    from tests.test_sources_mcap import ROS2_IMAGE

    p = tmp_path / "schemas.mcap"
    with open(p, "wb") as f:
        w = Writer(f)
        w.start()
        t = 1_000
        for c in chans:
            sd = c["schema_data"]
            if isinstance(sd, str):
                sd = ROS2_IMAGE.encode() if sd == "ros2_image" else _descriptor_of("Image" if sd == "image_desc" else "Pose")
            sid = w.register_schema(c["schema_name"], c["schema_encoding"], sd)
            cid = w.register_channel(c["topic"], c["message_encoding"], sid)
            for payload in c["payloads"]:
                t += 1000
                w.add_message(cid, log_time=t, data=payload, publish_time=t)
        w.finish()
    opts = {"intrinsics": "50,50,31.5,23.5"} if with_intrinsics else {}
    got, _ = outcome(read_frames, p, on_bad_frame="skip", **opts)
    if got is not None:
        for f in got[1]:
            assert f.image.dtype == np.uint8 and f.image.ndim in (2, 3) and f.image.size > 0


