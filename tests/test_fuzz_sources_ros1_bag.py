"""Property-based fuzzing of the ROS 1 bag reader (dm_vo/sources/ros1_bag.py), marked slow.

Bags (format 2.0, plain and bz2 chunks, written by the test writer of test_sources_ros1_bag) are cut at every
fraction, bytes are flipped, record header / data lengths overwritten and chunk payloads corrupted. The
property: valid frames or a one-line DmVoError, never another exception or a hang; a cut bag yields every image
of its complete chunks with a "truncated" warning, and a corrupt chunk costs only its own frames.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest
pytest.importorskip("hypothesis")  # the test extra; without it the default suite still collects
from hypothesis import given, strategies as st  # noqa: E402

from dm_vo.sources import open_source
from tests.fuzz_support import IntactFiles, check_log_frames, flip_bytes, fuzz_settings, outcome, quiet_sources  # noqa: F401 (quiet_sources: autouse fixture)
from tests.test_sources_ros1_bag import H, W, image, write_bag

pytestmark = pytest.mark.slow
N_FRAMES = 8
MAGIC_LEN = 13
VARIANTS = {  # name -> (compression, frames per chunk)
    "plain_1": ("none", 1),
    "plain_3": ("none", 3),
    "bz2_1": ("bz2", 1),
    "bz2_2": ("bz2", 2),
}


@pytest.fixture(scope="module")
def bags(tmp_path_factory) -> IntactFiles:
    d = tmp_path_factory.mktemp("bag_bases")
    return IntactFiles("bags", {v: write_bag(d / f"{v}.bag", n=N_FRAMES, compression=c, msgs_per_chunk=m).read_bytes()
                 for v, (c, m) in VARIANTS.items()})


def bag_records(data: bytes) -> list[tuple[int, int, int, int]]:
    """(offset, op, header length, data length) of every top-level record of an intact bag."""
    out, pos = [], MAGIC_LEN
    while pos + 8 <= len(data):
        hlen = struct.unpack_from("<i", data, pos)[0]
        header = data[pos + 4:pos + 4 + hlen]
        dlen = struct.unpack_from("<i", data, pos + 4 + hlen)[0]
        op, hp = -1, 0
        while hp + 4 <= len(header):
            n = struct.unpack_from("<i", header, hp)[0]
            name, _, value = header[hp + 4:hp + 4 + n].partition(b"=")
            if name == b"op":
                op = value[0]
            hp += 4 + n
        out.append((pos, op, hlen, dlen))
        pos += 8 + hlen + dlen
    return out


def read_frames(path: Path, **options):
    src = open_source(path, **options)
    return src, list(src)


def check_frames(frames, exact: bool) -> None:
    # the writer stamps frame i at 100 + i / 10 s
    check_log_frames(frames, (H, W), (lambda t: image(int(round((t - 100.0) * 10)))) if exact else None)


@fuzz_settings(300)
@given(variant=st.sampled_from(sorted(VARIANTS)), frac=st.floats(0.0, 1.0, exclude_max=True), data=st.data())
def test_truncated_at_any_fraction(tmp_path, bags, variant, frac, data):
    """Cut at any fraction of the file, or exactly at a record boundary (where a reader may see a clean end)."""
    log = bags[variant]
    boundaries = [r[0] for r in bag_records(log)]
    cut = data.draw(st.one_of(st.just(int(len(log) * frac)), st.sampled_from(boundaries)))
    p = tmp_path / "cut.bag"
    p.write_bytes(log[:cut])
    per_chunk = VARIANTS[variant][1]
    complete = sum(1 for off, op, hl, dl in bag_records(log) if op == 0x05 and off + 8 + hl + dl <= cut)
    readable = min(N_FRAMES, complete * per_chunk)
    got, err = outcome(read_frames, p)
    if readable == 0:
        assert err is not None, "a cut bag with no complete chunk must raise"
        assert any(w in err.replace(str(p), "") for w in ("truncated", "damaged", "bad magic", "not a ROS")), err
        return
    assert err is None, f"{readable} image(s) readable, but: {err}"
    src, frames = got
    assert len(frames) == readable
    check_frames(frames, exact=True)
    if readable < N_FRAMES:  # a cut index alone loses nothing: the chunks are scanned instead
        assert src.stats.truncated and any("truncated" in w for w in src.stats.warnings)


@fuzz_settings(300)
@given(variant=st.sampled_from(sorted(VARIANTS)), policy=st.sampled_from(["skip", "error"]), data=st.data())
def test_byte_flips(tmp_path, bags, variant, policy, data):
    buf = flip_bytes(bags[variant], data)
    p = tmp_path / "flipped.bag"
    p.write_bytes(bytes(buf))
    got, _ = outcome(read_frames, p, on_bad_frame=policy)
    if got is not None:
        check_frames(got[1], exact=False)


@fuzz_settings(200)
@given(variant=st.sampled_from(sorted(VARIANTS)), data=st.data())
def test_record_length_overwritten(tmp_path, bags, variant, data):
    buf = bytearray(bags[variant])
    off, _, hlen, _ = data.draw(st.sampled_from(bag_records(bytes(buf))))
    where = data.draw(st.sampled_from([off, off + 4 + hlen]))  # header length or data length
    value = data.draw(st.one_of(st.integers(-2**31, 2**31 - 1), st.sampled_from([0, -1, 2**31 - 1, len(buf)])))
    struct.pack_into("<i", buf, where, value)
    p = tmp_path / "badlen.bag"
    p.write_bytes(bytes(buf))
    got, _ = outcome(read_frames, p, on_bad_frame="skip")
    if got is not None:
        check_frames(got[1], exact=False)


@fuzz_settings(150)
@given(variant=st.sampled_from(sorted(VARIANTS)), data=st.data())
def test_corrupt_chunk_loses_only_its_own_frames(tmp_path, bags, variant, data):
    """A chunk's payload overwritten (its record framing intact): the other chunks' frames are all read with a
    warning; frames read from the damaged chunk itself are at least well formed."""
    buf = bytearray(bags[variant])
    chunks = [(off, hl, dl) for off, op, hl, dl in bag_records(bytes(buf)) if op == 0x05]
    k = data.draw(st.integers(0, len(chunks) - 1))
    off, hl, dl = chunks[k]
    start, end = off + 8 + hl, off + 8 + hl + dl
    lo = data.draw(st.integers(start, end - 1))
    hi = data.draw(st.integers(lo + 1, end))
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    buf[lo:hi] = data.draw(st.sampled_from([b"\0", b"\xff"])) * (hi - lo) if data.draw(st.booleans()) else bytes(
        rng.integers(0, 256, hi - lo, dtype=np.uint8))
    p = tmp_path / "badchunk.bag"
    p.write_bytes(bytes(buf))
    per_chunk = VARIANTS[variant][1]
    in_chunk = set(range(k * per_chunk, min(N_FRAMES, (k + 1) * per_chunk)))
    got, err = outcome(read_frames, p, on_bad_frame="skip")
    if err is not None:
        return  # e.g. the damage hit the only calibration the frames could use
    src, frames = got
    check_frames(frames, exact=False)
    got_ids = {int(round((f.timestamp - 100.0) * 10)) for f in frames}
    assert set(range(N_FRAMES)) - in_chunk <= got_ids, f"lost frames of intact chunks: {sorted(got_ids)}"
    if len(frames) < N_FRAMES:
        assert src.stats.warnings


# --------------------------------------------------------------------------- wrong / random message definitions
TYPES = ["sensor_msgs/Image", "sensor_msgs/CompressedImage", "sensor_msgs/CameraInfo", "geometry_msgs/PoseStamped",
         "std_msgs/String", ""]
connection_spec = st.fixed_dictionaries({
    "topic": st.sampled_from(["/cam/image_raw", "/cam/camera_info", "/cam/depth", "/gt", "/x"]),
    "type": st.one_of(st.sampled_from(TYPES), st.text(max_size=12)),
    "definition": st.one_of(st.sampled_from(["image", "info", "uint8 x\n", "", "int32 a\nstring b\n"]),
                            st.text(max_size=40)),
    "payloads": st.lists(st.one_of(st.binary(max_size=96), st.just("image")), max_size=3),
})


def _bag_with(conns: list[dict], compression: str) -> bytes:
    """An unindexed bag 2.0 (index_pos 0, as while recording): one chunk of connection and message records."""
    import bz2
    import io

    from tests.test_sources_ros1_bag import IMG_DEF, INFO_DEF, _fields, _record
    from mcap_ros1._vendor.genpy import dynamic

    Image = dynamic.generate_dynamic("sensor_msgs/Image", IMG_DEF)["sensor_msgs/Image"]
    good = Image()
    good.width, good.height, good.encoding, good.step, good.data = W, H, "mono8", W, image(0).tobytes()
    buf = io.BytesIO()
    good.serialize(buf)
    inner, t = b"", 0
    for cid, c in enumerate(conns):
        d = {"image": IMG_DEF, "info": INFO_DEF}.get(c["definition"], c["definition"])
        inner += _record(_fields(op=b"\x07", conn=struct.pack("<i", cid), topic=c["topic"].encode()),
                         _fields(topic=c["topic"].encode(), type=c["type"].encode(), md5sum=b"*",
                                 message_definition=d.encode()))
        for payload in c["payloads"]:
            t += 1
            inner += _record(_fields(op=b"\x02", conn=struct.pack("<i", cid), time=struct.pack("<II", 100, t)),
                             buf.getvalue() if payload == "image" else payload)
    data = bz2.compress(inner) if compression == "bz2" else inner
    chunk = _record(_fields(op=b"\x05", compression=compression.encode(), size=struct.pack("<i", len(inner))), data)
    hdr = _fields(op=b"\x03", index_pos=struct.pack("<Q", 0), conn_count=struct.pack("<i", 0),
                  chunk_count=struct.pack("<i", 0))
    return b"#ROSBAG V2.0\n" + _record(hdr, b" " * (4096 - len(hdr))) + chunk


@fuzz_settings(300)
@given(conns=st.lists(connection_spec, min_size=1, max_size=3), compression=st.sampled_from(["none", "bz2"]),
       with_intrinsics=st.booleans())
def test_wrong_definitions(tmp_path, conns, compression, with_intrinsics):
    p = tmp_path / "defs.bag"
    p.write_bytes(_bag_with(conns, compression))
    opts = {"intrinsics": "40,40,31.5,23.5"} if with_intrinsics else {}
    got, _ = outcome(read_frames, p, on_bad_frame="skip", on_nonmonotonic="skip", **opts)
    if got is not None:
        for f in got[1]:
            assert f.image.dtype == np.uint8 and f.image.ndim in (2, 3) and f.image.size > 0
