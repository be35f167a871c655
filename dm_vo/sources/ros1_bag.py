"""ROS 1 ``.bag`` (format 2.0) reader: a small streaming record parser plus genpy message classes generated
from each connection's embedded ``message_definition`` (the same decoder mcap-ros1-support uses), so no ROS
installation and no extra dependency are needed.

The file is read front to back one chunk at a time (chunks are bz2 / lz4 / uncompressed, typically < 1 MB).
The index section at the end (connections and per-chunk message counts) gives the topic list and counts
cheaply; a bag without a readable or complete index (cut short) is scanned instead and yields what it can, and a
bag that ends before the index its header promises counts as truncated. A chunk that cannot be decompressed or
parsed is skipped (reported to the frame source, which warns) when its record framing is intact.
"""

from __future__ import annotations

import bz2
import io
import logging
import struct
from pathlib import Path
from typing import Any, BinaryIO, Iterator

from dm_vo.errors import DmVoError
from dm_vo.sources.config import SourceConfig
from dm_vo.sources.mcap_source import LogChannel, LogFrameSource, LogMessage, LogTruncated, _shown

log = logging.getLogger("dm_vo.sources")

BAG_MAGIC = b"#ROSBAG V2.0\n"
OP_MSG_DATA, OP_BAG_HEADER, OP_INDEX_DATA, OP_CHUNK, OP_CHUNK_INFO, OP_CONNECTION = 0x02, 0x03, 0x04, 0x05, 0x06, 0x07
DAMAGED_CHUNK = -2  # pseudo op yielded by _records for a chunk that cannot be decompressed or parsed
MAX_RECORD = 1 << 31


def _parse_fields(buf: bytes) -> dict[str, bytes]:
    out, pos = {}, 0
    while pos + 4 <= len(buf):
        (n,) = struct.unpack_from("<i", buf, pos)
        pos += 4
        if n < 0 or pos + n > len(buf):
            raise ValueError("bad header field length")
        name, sep, value = buf[pos:pos + n].partition(b"=")
        if not sep:
            raise ValueError("header field without '='")
        out[name.decode("latin-1")] = value
        pos += n
    return out


def _read_record(f: BinaryIO) -> tuple[dict[str, bytes], bytes] | None:
    """One record (header fields, data) from the stream; None at a clean end of file."""
    raw = f.read(4)
    if not raw:
        return None
    if len(raw) < 4:
        raise LogTruncated("file ends inside a record header")
    (hlen,) = struct.unpack("<i", raw)
    if not 0 < hlen < MAX_RECORD:
        raise LogTruncated(f"invalid record header length {hlen}")
    hdr = f.read(hlen)
    raw = f.read(4)
    if len(hdr) < hlen or len(raw) < 4:
        raise LogTruncated("file ends inside a record header")
    (dlen,) = struct.unpack("<i", raw)
    if not 0 <= dlen < MAX_RECORD:
        raise LogTruncated(f"invalid record data length {dlen}")
    data = f.read(dlen)
    if len(data) < dlen:
        raise LogTruncated(f"file ends inside a record ({len(data)} of {dlen} bytes)")
    try:
        return _parse_fields(hdr), data
    except ValueError as e:
        raise LogTruncated(f"corrupt record header ({e})") from None


def _op(fields: dict[str, bytes]) -> int:
    op = fields.get("op", b"")
    return op[0] if op else -1


def _decompress(fields: dict[str, bytes], data: bytes) -> bytes:
    comp = fields.get("compression", b"none").decode("latin-1")
    try:
        if comp == "none":
            return data
        if comp == "bz2":
            return bz2.decompress(data)
        if comp == "lz4":
            import lz4.frame

            return lz4.frame.decompress(data)
    except Exception as e:  # noqa: BLE001 - a damaged chunk ends the readable part of the bag
        raise LogTruncated(f"cannot decompress a {comp} chunk ({e.__class__.__name__})") from None
    raise LogTruncated(f"unsupported chunk compression {comp!r}")


class _Conn:
    def __init__(self, topic: str, fields: dict[str, bytes]):
        self.topic = topic
        self.type = fields.get("type", b"").decode("utf-8", "replace")
        self.definition = fields.get("message_definition", b"").decode("utf-8", "replace")


class Ros1BagBackend:
    """Channels and decoded messages of a ROS 1 bag, read lazily."""

    repair_tool = "rosbag reindex"  # named in the messages about a damaged bag

    def __init__(self, path: str | Path):
        self.path = str(path)
        p = Path(path)
        if not p.is_file():
            raise DmVoError(f"{self.path}: no such file; check the path")
        with open(p, "rb") as f:
            magic = f.read(len(BAG_MAGIC))
            if magic != BAG_MAGIC:
                if magic.startswith(b"#ROSBAG V"):
                    raise DmVoError(f"{self.path}: bag format {magic[9:12].decode(errors='replace')} is not supported; "
                                    "only ROS bag 2.0 (rosbag reindex / rosbag fix can upgrade it)")
                raise DmVoError(f"{self.path}: not a ROS 1 bag (bad magic bytes); check the file")
            try:
                rec = _read_record(f)
            except LogTruncated:
                rec = None
            self._data_start = f.tell() if rec else len(BAG_MAGIC)
        self._index_pos = 0
        self._conn_count: int | None = None  # connections the header says the index lists
        if rec and _op(rec[0]) == OP_BAG_HEADER and "index_pos" in rec[0]:
            try:
                (self._index_pos,) = struct.unpack("<Q", rec[0]["index_pos"][:8])
                if "conn_count" in rec[0]:
                    (self._conn_count,) = struct.unpack("<i", rec[0]["conn_count"][:4])
            except struct.error:  # a damaged header: scan the chunks instead of trusting its offsets
                self._index_pos, self._conn_count = 0, None
        self._types: dict[str, Any] = {}
        self.damage = ""  # set when the bag cannot be scanned to its end (cut short or corrupt)
        self._conns, self._counts = self._read_index()
        if rec is None and not self.damage:
            self.damage = "the file ends before its bag header record"

    def _read_index(self) -> tuple[dict[int, _Conn], dict[int, int] | None]:
        size = Path(self.path).stat().st_size
        if 0 < self._index_pos < size:
            try:
                conns: dict[int, _Conn] = {}
                counts: dict[int, int] = {}
                with open(self.path, "rb") as f:
                    f.seek(self._index_pos)
                    while (rec := _read_record(f)) is not None:
                        fields, data = rec
                        if _op(fields) == OP_CONNECTION:
                            cid = struct.unpack("<i", fields["conn"][:4])[0]
                            conns[cid] = _Conn(fields["topic"].decode("utf-8", "replace"), _parse_fields(data))
                        elif _op(fields) == OP_CHUNK_INFO:
                            for k in range(0, len(data) - 7, 8):
                                cid, n = struct.unpack_from("<ii", data, k)
                                counts[cid] = counts.get(cid, 0) + n
                if conns and (self._conn_count is None or len(conns) >= self._conn_count):
                    return conns, counts
            except (LogTruncated, KeyError, ValueError, struct.error) as e:
                log.debug("%s: unreadable index (%s); scanning", self.path, e)
        # Unindexed or damaged: scan the chunks once for connection records.
        conns = {}
        n_msgs = 0
        try:
            for kind, cid, fields, _ in self._records():
                if kind == OP_CONNECTION and cid not in conns:
                    conns[cid] = fields
                n_msgs += kind == OP_MSG_DATA
        except LogTruncated as e:
            self.damage = f"{n_msgs} message(s) readable, then {e}"
        return conns, None

    def _records(self) -> Iterator[tuple[int, int, Any, Any]]:
        """(op, conn id, connection or (time ns), data) for connection and message records, in file order."""
        with open(self.path, "rb") as f:
            f.seek(self._data_start)
            while True:
                if self._index_pos and f.tell() >= self._index_pos:
                    return
                rec = _read_record(f)
                if rec is None:
                    if self._index_pos > f.tell():  # the header promised an index further on
                        raise LogTruncated(f"file ends at byte {f.tell():,}, before its index at byte {self._index_pos:,}")
                    return
                fields, data = rec
                op = _op(fields)
                if op == OP_CHUNK:
                    start = f.tell() - len(data)
                    try:
                        inner = io.BytesIO(_decompress(fields, data))
                        while (r := _read_record(inner)) is not None:
                            yield from self._record(*r)
                    except LogTruncated as e:  # the chunk's framing held: skip to the next chunk
                        yield DAMAGED_CHUNK, -1, f"damaged chunk at byte {start:,} ({e})", None
                else:
                    yield from self._record(fields, data)

    def _record(self, fields: dict[str, bytes], data: bytes) -> Iterator[tuple[int, int, Any, Any]]:
        op = _op(fields)
        try:
            if op == OP_CONNECTION:
                cid = struct.unpack("<i", fields["conn"][:4])[0]
                yield op, cid, _Conn(fields["topic"].decode("utf-8", "replace"), _parse_fields(data)), None
            elif op == OP_MSG_DATA:
                cid = struct.unpack("<i", fields["conn"][:4])[0]
                secs, nsecs = struct.unpack("<II", fields["time"][:8])
                yield op, cid, secs * 1_000_000_000 + nsecs, data
        except (KeyError, struct.error, ValueError) as e:
            raise LogTruncated(f"corrupt record ({e.__class__.__name__})") from None

    def channels(self) -> list[LogChannel]:
        by_topic: dict[str, LogChannel] = {}
        for cid, c in self._conns.items():
            n = None if self._counts is None else self._counts.get(cid, 0)
            ch = by_topic.get(c.topic)
            if ch is None:
                by_topic[c.topic] = LogChannel(c.topic, c.type, n)
            elif ch.count is not None and n is not None:
                ch.count += n
        return list(by_topic.values())

    def _decoder(self, conn: _Conn):
        cls = self._types.get(conn.type)
        if cls is None:
            try:
                from genpy import dynamic  # type: ignore
            except ImportError:
                from mcap_ros1._vendor.genpy import dynamic  # type: ignore
            cls = self._types[conn.type] = dynamic.generate_dynamic(conn.type, conn.definition)[conn.type]
        return cls

    def messages(self, topics: list[str]) -> Iterator[LogMessage]:
        wanted = set(topics)
        conns: dict[int, _Conn] = dict(self._conns)
        for op, cid, a, data in self._records():
            if op == DAMAGED_CHUNK:
                yield LogMessage("", 0, None, a)
                continue
            if op == OP_CONNECTION:
                conns.setdefault(cid, a)
                continue
            conn = conns.get(cid)
            if conn is None or conn.topic not in wanted:
                continue
            try:
                msg = self._decoder(conn)()
                msg.deserialize(data)
            except Exception as e:  # noqa: BLE001 - a corrupt payload is reported per message
                yield LogMessage(conn.topic, a, None, _shown(f"{e.__class__.__name__}: {e}")[:200])
                continue
            yield LogMessage(conn.topic, a, msg)

    def first_messages(self, topic: str) -> Iterator[LogMessage]:
        return self.messages([topic])


def Ros1BagSource(path: str | Path, cfg: SourceConfig | None = None) -> LogFrameSource:
    """Frames from a ROS 1 bag (``sensor_msgs/Image`` / ``CompressedImage`` + ``CameraInfo``)."""
    return LogFrameSource(Ros1BagBackend(path), cfg)
