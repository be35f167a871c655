"""ROS 1 .bag reading on small bags written here (bag format 2.0, uncompressed and bz2 chunks), plus a
truncated bag and the real T265 bag (data marker)."""

from __future__ import annotations

import bz2
import io
import struct

import numpy as np
import pytest

from dm_vo.errors import DmVoError
from dm_vo.sources import open_source

W, H = 64, 48
SEP = "=" * 80 + "\n"
HDR_DEF = "MSG: std_msgs/Header\nuint32 seq\ntime stamp\nstring frame_id\n"
IMG_DEF = ("Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\nuint32 step\nuint8[] data\n"
           + SEP + HDR_DEF)
INFO_DEF = ("Header header\nuint32 height\nuint32 width\nstring distortion_model\nfloat64[] D\nfloat64[9] K\n"
            "float64[9] R\nfloat64[12] P\nuint32 binning_x\nuint32 binning_y\nRegionOfInterest roi\n" + SEP + HDR_DEF
            + SEP + "MSG: sensor_msgs/RegionOfInterest\nuint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\n"
                    "bool do_rectify\n")


def _fields(**kv: bytes) -> bytes:
    out = b""
    for k, v in kv.items():
        f = k.encode() + b"=" + v
        out += struct.pack("<i", len(f)) + f
    return out


def _record(header: bytes, data: bytes) -> bytes:
    return struct.pack("<i", len(header)) + header + struct.pack("<i", len(data)) + data


def image(i: int) -> np.ndarray:
    return np.random.default_rng(100 + i).integers(0, 256, (H, W), dtype=np.uint8)


def write_bag(path, n=4, compression="none", info=True, msgs_per_chunk=2):
    """A minimal ROS bag 2.0: mono8 images (+ CameraInfo) in chunks, then connection and chunk-info index records."""
    from mcap_ros1._vendor.genpy import dynamic

    Image = dynamic.generate_dynamic("sensor_msgs/Image", IMG_DEF)["sensor_msgs/Image"]
    Info = dynamic.generate_dynamic("sensor_msgs/CameraInfo", INFO_DEF)["sensor_msgs/CameraInfo"]
    conns = {0: ("/cam/image_raw", "sensor_msgs/Image", IMG_DEF)}
    if info:
        conns[1] = ("/cam/camera_info", "sensor_msgs/CameraInfo", INFO_DEF)

    def conn_record(cid):
        topic, typ, d = conns[cid]
        return _record(_fields(op=b"\x07", conn=struct.pack("<i", cid), topic=topic.encode()),
                       _fields(topic=topic.encode(), type=typ.encode(), md5sum=b"*", message_definition=d.encode()))

    msgs = []
    for i in range(n):
        secs, nsecs = 100 + i // 10, (i % 10) * 100_000_000
        if info:
            m = Info()
            m.header.stamp.secs, m.header.stamp.nsecs = secs, nsecs
            m.width, m.height, m.K = W, H, [40.0, 0, 31.5, 0, 41.0, 23.5, 0, 0, 1]
            msgs.append((1, secs, nsecs, m))
        m = Image()
        m.header.stamp.secs, m.header.stamp.nsecs = secs, nsecs
        m.width, m.height, m.encoding, m.step, m.data = W, H, "mono8", W, image(i).tobytes()
        msgs.append((0, secs, nsecs, m))
    body = b""
    chunk_infos = []
    per = msgs_per_chunk * (2 if info else 1)
    for c in range(0, len(msgs), per):
        inner = b"".join(conn_record(cid) for cid in conns)
        counts: dict[int, int] = {}
        for cid, s, ns, m in msgs[c:c + per]:
            buf = io.BytesIO()
            m.serialize(buf)
            inner += _record(_fields(op=b"\x02", conn=struct.pack("<i", cid), time=struct.pack("<II", s, ns)),
                             buf.getvalue())
            counts[cid] = counts.get(cid, 0) + 1
        data = bz2.compress(inner) if compression == "bz2" else inner
        chunk_infos.append(counts)
        body += _record(_fields(op=b"\x05", compression=compression.encode(), size=struct.pack("<i", len(inner))), data)
    header_len = 4096  # rosbag pads the bag header record to 4096 bytes
    index = b"".join(conn_record(cid) for cid in conns)
    for counts in chunk_infos:
        index += _record(_fields(op=b"\x06", ver=struct.pack("<i", 1), chunk_pos=struct.pack("<Q", 0),
                                 start_time=struct.pack("<II", 0, 0), end_time=struct.pack("<II", 0, 0),
                                 count=struct.pack("<i", len(counts))),
                         b"".join(struct.pack("<ii", k, v) for k, v in counts.items()))
    hdr = _fields(op=b"\x03", index_pos=struct.pack("<Q", 0), conn_count=struct.pack("<i", len(conns)),
                  chunk_count=struct.pack("<i", len(chunk_infos)))
    bag_header = _record(hdr, b" " * (header_len - len(hdr)))
    index_pos = 13 + len(bag_header) + len(body)
    hdr = _fields(op=b"\x03", index_pos=struct.pack("<Q", index_pos), conn_count=struct.pack("<i", len(conns)),
                  chunk_count=struct.pack("<i", len(chunk_infos)))
    bag_header = _record(hdr, b" " * (header_len - len(hdr)))
    path.write_bytes(b"#ROSBAG V2.0\n" + bag_header + body + index)
    return path


@pytest.mark.parametrize("compression", ["none", "bz2"])
def test_bag_frames(tmp_path, compression):
    p = write_bag(tmp_path / "a.bag", n=5, compression=compression)
    src = open_source(p)
    assert src.image_topic == "/cam/image_raw" and src.calib_topic == "/cam/camera_info"
    assert src.length_hint() == 5
    frames = list(src)
    assert len(frames) == 5
    for i, f in enumerate(frames):
        np.testing.assert_array_equal(f.image, image(i))
        assert f.timestamp == pytest.approx(100 + i * 0.1)
        assert (f.intrinsics.fx, f.intrinsics.fy, f.intrinsics.width) == (40.0, 41.0, W)


def test_bag_missing_calibration(tmp_path):
    p = write_bag(tmp_path / "n.bag", n=2, info=False)
    with pytest.raises(DmVoError) as e:
        open_source(p)
    assert "no camera calibration" in str(e.value) and "\n" not in str(e.value)
    assert len(list(open_source(p, intrinsics="40,40,31.5,23.5"))) == 2


def test_truncated_bag(tmp_path, caplog):
    p = write_bag(tmp_path / "full.bag", n=8, msgs_per_chunk=1)
    data = p.read_bytes()
    cut = tmp_path / "cut.bag"
    cut.write_bytes(data[: len(data) * 2 // 3])
    src = open_source(cut)
    assert src.length_hint() is None  # index gone: count unknown
    frames = list(src)
    assert 0 < len(frames) < 8 and src.stats.truncated
    np.testing.assert_array_equal(frames[-1].image, image(len(frames) - 1))
    with pytest.raises(DmVoError) as e:
        list(open_source(cut, on_truncated="error"))
    assert "truncated" in str(e.value)


def test_not_a_bag(tmp_path):
    (tmp_path / "x.bag").write_bytes(b"#ROSBAG V1.2\nold")
    with pytest.raises(DmVoError) as e:
        open_source(tmp_path / "x.bag")
    assert "not supported" in str(e.value)
    (tmp_path / "y.bag").write_bytes(b"")
    with pytest.raises(DmVoError):
        open_source(tmp_path / "y.bag")


@pytest.mark.data
def test_real_t265_bag_matches_its_mcap_conversion(shared_data):
    d = shared_data / "kapture" / "t265"
    a = list(open_source(d / "trimmed_locoffice.bag", intrinsics="285,285,424,400"))
    b = list(open_source(d / "derived" / "trimmed_locoffice_ros2_mcap", intrinsics="285,285,424,400"))
    assert len(a) == len(b) == 3
    for fa, fb in zip(a, b):
        assert fa.timestamp == fb.timestamp
        np.testing.assert_array_equal(fa.image, fb.image)


# ---------------------------------------------------------------- found by fuzzing (tests/test_fuzz_sources_ros1_bag.py)
def _records(data: bytes) -> list[tuple[int, int, int]]:
    """(offset, op, total length) of the top-level records of a bag written by write_bag."""
    out, pos = [], 13
    while pos + 8 <= len(data):
        hlen = struct.unpack_from("<i", data, pos)[0]
        header = data[pos + 4:pos + 4 + hlen]
        dlen = struct.unpack_from("<i", data, pos + 4 + hlen)[0]
        op = header[header.index(b"op=") + 3]
        out.append((pos, op, 8 + hlen + dlen))
        pos += 8 + hlen + dlen
    return out


def test_bag_cut_at_a_record_boundary_warns(tmp_path):
    # Before: a bag cut exactly between two chunks read as complete (3 of 8 frames, no warning).
    p = write_bag(tmp_path / "full.bag", n=8, msgs_per_chunk=1)
    data = p.read_bytes()
    off, _, length = [r for r in _records(data) if r[1] == 0x05][2]
    cut = tmp_path / "cut.bag"
    cut.write_bytes(data[:off + length])
    src = open_source(cut)
    assert len(list(src)) == 3 and "before its index" in src.stats.truncated


def test_bag_with_cut_index_scans_its_chunks(tmp_path):
    # Before: an index cut between its connection records lost /cam/camera_info: "no camera calibration".
    p = write_bag(tmp_path / "full.bag", n=4)
    data = p.read_bytes()
    conns = [r for r in _records(data) if r[1] == 0x07]
    cut = tmp_path / "cut.bag"
    cut.write_bytes(data[:conns[0][0] + conns[0][2]])  # the first connection record of the index only
    frames = list(open_source(cut))
    assert len(frames) == 4
    np.testing.assert_array_equal(frames[-1].image, image(3))


def test_bag_cut_short_says_truncated(tmp_path):
    # Before: "no image topics" for a bag cut inside its first chunk (or after the magic line).
    p = write_bag(tmp_path / "full.bag", n=4)
    data = p.read_bytes()
    for n in (13, 6000):
        cut = tmp_path / "cut.bag"
        cut.write_bytes(data[:n])
        with pytest.raises(DmVoError) as e:
            open_source(cut)
        msg = str(e.value)
        assert "truncated or damaged" in msg and "no image topics" not in msg and "\n" not in msg


def test_bag_corrupt_connection_record_in_index(tmp_path):
    # Before: ValueError ("bad header field length") from the index reader.
    p = write_bag(tmp_path / "a.bag", n=4)
    data = bytearray(p.read_bytes())
    off, _, _ = [r for r in _records(bytes(data)) if r[1] == 0x07][-1]
    hlen = struct.unpack_from("<i", data, off)[0]
    struct.pack_into("<i", data, off + 4 + hlen + 4, 999)  # first field length inside the connection's data
    p.write_bytes(bytes(data))
    assert len(list(open_source(p))) == 4  # the chunks carry the connections too


def test_bag_damaged_chunk_costs_only_its_own_frames(tmp_path):
    # Before: the first undecompressable chunk ended the bag.
    p = write_bag(tmp_path / "a.bag", n=6, compression="bz2", msgs_per_chunk=1)
    data = bytearray(p.read_bytes())
    off, _, length = [r for r in _records(bytes(data)) if r[1] == 0x05][2]
    data[off + length - 20:off + length] = bytes(20)
    p.write_bytes(bytes(data))
    src = open_source(p)
    frames = list(src)
    assert [int(round((f.timestamp - 100) * 10)) for f in frames] == [0, 1, 3, 4, 5]
    assert src.stats.skipped_damaged == 1
