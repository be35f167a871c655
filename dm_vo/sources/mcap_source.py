"""Frames from robot logs: MCAP (Foxglove protobuf, ROS 2 cdr, ROS 1) here, ROS 1 ``.bag`` via ``ros1_bag``.

A log backend lists channels and streams decoded messages; ``LogFrameSource`` turns that stream into frames:
it picks the colour / depth / calibration / ground-truth topics, pairs each colour image with the latest
calibration at or before it (else the first in the file), the nearest depth image within ``depth_tolerance_s``
and the nearest ground-truth pose within ``gt_tolerance_s``, holding at most ``max_lookahead_s`` of colour frames
while it waits for later depth / pose messages. Nothing is loaded beyond that window.

A truncated or corrupt log yields every frame that can be read, then warns and stops (``on_truncated="warn"``,
the default) or raises ``DmVoError`` (``"error"``); a log with no readable frame always raises, saying it is
truncated or damaged. A damaged chunk (CRC mismatch, undecompressable) is skipped with a warning and reading goes
on after it, in an indexed MCAP and in one without an index. Names and library errors from the file are escaped
into one-line messages.
"""

from __future__ import annotations

import logging
import re
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from dm_vo.errors import DmVoError
from dm_vo.sources.base import FrameSource
from dm_vo.sources.config import FrameSelector, SourceConfig
from dm_vo.sources.image_decode import (
    decode_compressed_depth,
    decode_compressed_image,
    decode_raw_depth,
    decode_raw_image,
)
from dm_vo.geometry.transforms import make_pose, quat_to_rot
from dm_vo.sources.intrinsics import CameraSpec, check_distortion_model, resolve_intrinsics_arg
from dm_vo.types import Frame, Intrinsics

log = logging.getLogger("dm_vo.sources")

MCAP_MAGIC = b"\x89MCAP0\r\n"

RAW_IMAGE = {"foxglove.RawImage", "sensor_msgs/msg/Image", "sensor_msgs/Image"}
COMPRESSED_IMAGE = {"foxglove.CompressedImage", "sensor_msgs/msg/CompressedImage", "sensor_msgs/CompressedImage"}
CALIBRATION = {"foxglove.CameraCalibration", "sensor_msgs/msg/CameraInfo", "sensor_msgs/CameraInfo"}
POSE = {"foxglove.PoseInFrame", "geometry_msgs/msg/PoseStamped", "geometry_msgs/PoseStamped"}
PREFERRED_IMAGE_TOPIC = "/camera/image/compressed"
PREFERRED_GT_TOPIC = "/camera/pose_gt"
GT_WORDS = {"gt", "groundtruth", "truth", "mocap", "vicon"}
# What reading a field of a decoded message raises when the schema does not fit the data (a damaged schema record)
FIELD_ERRORS = (AttributeError, TypeError, ValueError, OverflowError, IndexError, KeyError)


class LogTruncated(Exception):
    """Raised by a backend when the log cannot be read further (cut short or corrupt)."""


@dataclass
class LogChannel:
    topic: str
    schema: str
    count: int | None = None  # messages on the topic, when the log's index says so


@dataclass
class LogMessage:
    topic: str
    log_time: int  # ns
    msg: Any = None  # decoded message, None when decoding failed
    error: str = ""  # why decoding failed


def kind_of(schema: str) -> str:
    if schema in RAW_IMAGE:
        return "raw"
    if schema in COMPRESSED_IMAGE:
        return "compressed"
    if schema in CALIBRATION:
        return "calib"
    if schema in POSE:
        return "pose"
    return ""


def stamp_ns(msg: Any, log_time: int) -> int:
    """Message time in ns: Foxglove ``timestamp`` or ROS ``header.stamp``; the log time when absent or zero."""
    ns = 0
    ts = getattr(msg, "timestamp", None)
    if ts is not None and hasattr(ts, "seconds"):
        ns = int(ts.seconds) * 1_000_000_000 + int(ts.nanos)
    else:
        st = getattr(getattr(msg, "header", None), "stamp", None)
        if st is not None and hasattr(st, "nanosec"):
            ns = int(st.sec) * 1_000_000_000 + int(st.nanosec)
        elif st is not None and hasattr(st, "secs"):
            ns = int(st.secs) * 1_000_000_000 + int(st.nsecs)
    return ns if ns > 0 else int(log_time)


def _field(msg: Any, *names: str, default: Any = None) -> Any:
    for n in names:
        if hasattr(msg, n):
            return getattr(msg, n)
    return default


def calibration_spec(msg: Any, where: str) -> CameraSpec | None:
    """CameraCalibration / CameraInfo -> CameraSpec; None for an uncalibrated (all-zero K) message."""
    K = np.asarray(list(_field(msg, "K", "k", default=[])), dtype=float)
    if K.size != 9 or not np.any(K):
        return None
    K = K.reshape(3, 3)
    D = [float(v) for v in _field(msg, "D", "d", default=[])]
    check_distortion_model(str(_field(msg, "distortion_model", default="")), D, where)
    if D and not any(D):
        D = []
    while len(D) not in (0, 4, 5, 8, 12, 14):  # pad odd-length coefficient lists with zeros (OpenCV semantics)
        D.append(0.0)
    w, h = int(_field(msg, "width", default=0) or 0), int(_field(msg, "height", default=0) or 0)
    return CameraSpec(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), tuple(D) or None,
                      w or None, h or None, origin=where)


def pose_matrix(msg: Any) -> np.ndarray | None:
    """PoseInFrame / PoseStamped -> 4x4 camera-to-world; None if the quaternion is degenerate."""
    p = msg.pose.position
    o = msg.pose.orientation
    q = np.array([o.x, o.y, o.z, o.w], dtype=float)
    t = np.array([p.x, p.y, p.z], dtype=float)
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(t))) or np.linalg.norm(q) < 1e-9:
        return None
    return make_pose(quat_to_rot(q), t)


def _stamp(item: LogMessage) -> int:
    try:
        return stamp_ns(item.msg, item.log_time) if item.msg is not None else item.log_time
    except FIELD_ERRORS:  # a stamp of the wrong type: the image decode will report the message
        return item.log_time


def _raise_if_damaged(backend: Any, lacks: str) -> None:
    """A log cut short or corrupt before its index raises this instead of "no such topic": the missing topic is a
    symptom of the damage. Backends describe the damage in ``damage`` ("" when the listing was whole)."""
    damage = getattr(backend, "damage", "")
    if damage:
        raise DmVoError(f"{backend.path}: the log is truncated or damaged ({damage}) and its readable part has {lacks}; "
                        f"re-record it or repair it ({getattr(backend, 'repair_tool', 'mcap recover')})")


@dataclass
class _Pending:
    raw_index: int
    stamp: int
    item: LogMessage
    calib: CameraSpec | None


@dataclass
class LogStats:
    """What the source saw, for summaries and for tests."""

    frames: int = 0
    skipped_bad: int = 0
    skipped_nonmonotonic: int = 0
    skipped_damaged: int = 0  # damaged parts (MCAP chunks) of the log skipped
    with_depth: int = 0
    with_gt: int = 0
    truncated: str = ""
    warnings: list[str] = field(default_factory=list)


class _TopicPicker:
    """Which topics of a log ``LogFrameSource`` reads: the configured ones (checked to exist with the right
    message type), else the best guesses by name."""

    def __init__(self, backend: Any, cfg: SourceConfig, chans: list[LogChannel]):
        self.backend, self.cfg, self.path, self.chans = backend, cfg, backend.path, chans
        self.channels = {c.topic: c for c in chans}

    def _topics_of(self, kinds: tuple[str, ...]) -> list[str]:
        return sorted(c.topic for c in self.chans if kind_of(c.schema) in kinds)

    def _require(self, topic: str, kinds: tuple[str, ...], what: str) -> str:
        if topic not in self.channels or kind_of(self.channels[topic].schema) not in kinds:
            have = self._topics_of(kinds)
            found = f"{what} topics here: {', '.join(map(_shown, have))}" if have else f"the log has no {what} topics"
            _raise_if_damaged(self.backend, f"no {what} topic {topic!r}")
            raise DmVoError(f"{self.path}: {topic!r} is not a {what} topic; {found}")
        return topic

    def image(self) -> str:
        """The colour image topic: ``topic`` when configured, else the preferred / colour-named one."""
        if self.cfg.topic:
            return self._require(self.cfg.topic, ("raw", "compressed"), "image")
        images = self._topics_of(("raw", "compressed"))
        colour = [t for t in images if "depth" not in t.lower()]
        if not colour:
            _raise_if_damaged(self.backend, "no image messages")
            listed = ", ".join(f"{_shown(c.topic)} ({_shown(c.schema)})" for c in self.chans) or "none"
            raise DmVoError(
                f"{self.path}: no image topics (foxglove CompressedImage/RawImage or sensor_msgs Image/CompressedImage); "
                f"topics in the log: {listed}"
            )
        colour.sort(key=lambda t: (t != PREFERRED_IMAGE_TOPIC, not any(w in t.lower() for w in ("color", "colour", "rgb")), t))
        if len(colour) > 1:
            log.info("%s: using image topic %s (also: %s); choose another with --topic", self.path, colour[0],
                     ", ".join(colour[1:]))
        return colour[0]

    def depth(self, image_topic: str) -> str | None:
        """The depth topic: ``depth_topic``, else an image topic named depth (aligned / registered first)."""
        if self.cfg.depth_disabled:
            return None
        if self.cfg.depth_topic:
            return self._require(self.cfg.depth_topic, ("raw", "compressed"), "image")
        cands = [t for t in self._topics_of(("raw", "compressed")) if "depth" in t.lower() and t != image_topic]
        cands.sort(key=lambda t: (not any(w in t.lower() for w in ("aligned", "registered")), t))
        return cands[0] if cands else None

    def calib(self, image_topic: str) -> str | None:
        """The calibration topic: ``calib_topic``, else the one sharing most of the image topic's path."""
        if self.cfg.calib_topic:
            return self._require(self.cfg.calib_topic, ("calib",), "calibration")
        cands = self._topics_of(("calib",))
        if not cands:
            return None
        parts = image_topic.strip("/").split("/")

        def shared(t: str) -> int:
            n = 0
            for a, b in zip(parts, t.strip("/").split("/")):
                if a != b:
                    break
                n += 1
            return n

        cands.sort(key=lambda t: (-shared(t), "depth" in t.lower(), t))
        return cands[0]

    def gt(self) -> str | None:
        """The ground-truth pose topic: ``gt_topic``, else the preferred one or one named like ground truth."""
        if self.cfg.gt_topic:
            return self._require(self.cfg.gt_topic, ("pose",), "pose")
        poses = self._topics_of(("pose",))
        if PREFERRED_GT_TOPIC in poses:
            return PREFERRED_GT_TOPIC
        named = [t for t in poses if "ground_truth" in t.lower() or set(re.split(r"[/_\-]", t.lower())) & GT_WORDS]
        if named:
            return named[0]
        if poses:
            log.info("%s: pose topics %s not used as ground truth; choose one with gt_topic", self.path, ", ".join(poses))
        return None


class LogFrameSource(FrameSource):
    """Frames from a log backend (MCAP or ROS 1 bag); see the module docstring for the pairing rules."""

    def __init__(self, backend: Any, cfg: SourceConfig | None = None):
        self.backend = backend
        self.cfg = cfg or SourceConfig()
        self.path = backend.path
        self.stats = LogStats()
        chans = backend.channels()
        self.channels = {c.topic: c for c in chans}
        picker = _TopicPicker(backend, self.cfg, chans)
        self.image_topic = picker.image()
        self.image_kind = kind_of(self.channels[self.image_topic].schema)
        self.depth_topic = picker.depth(self.image_topic)
        self.override = resolve_intrinsics_arg(self.cfg.intrinsics)
        self.calib_topic = None if self.override else picker.calib(self.image_topic)
        self.gt_topic = picker.gt()
        if self.override is None and self.calib_topic is None:
            _raise_if_damaged(self.backend, "no camera calibration message; pass --intrinsics fx,fy,cx,cy")
            raise DmVoError(
                f"{self.path}: no camera calibration (CameraInfo / CameraCalibration) for {_shown(self.image_topic)}; "
                "pass --intrinsics fx,fy,cx,cy[,k1,k2,p1,p2,k3]"
            )

    # -- FrameSource -------------------------------------------------------------------------------------------
    def length_hint(self) -> int | None:
        n = self.channels[self.image_topic].count
        return None if n is None else FrameSelector(self.cfg).count(n)

    @property
    def has_depth(self) -> bool:
        return self.depth_topic is not None

    @property
    def has_ground_truth(self) -> bool:
        return self.gt_topic is not None

    def __iter__(self) -> Iterator[Frame]:
        self.stats = LogStats()
        self._state = _IterState()
        topics = [t for t in (self.image_topic, self.depth_topic, self.calib_topic, self.gt_topic) if t]
        sel = FrameSelector(self.cfg)
        st = self._state
        raw_index = 0
        lookahead = int(self.cfg.max_lookahead_s * 1e9)
        truncated = ""
        stream = self.backend.messages(topics)
        try:
            for item in stream:
                if item.topic == self.image_topic:
                    i, raw_index = raw_index, raw_index + 1
                    if sel.done:
                        continue
                    if sel.keep(i):
                        sel.accept()
                        stamp = _stamp(item)
                        st.pending.append(_Pending(i, stamp, item, st.calib))
                        st.newest_image = max(st.newest_image, stamp)
                elif not item.topic:  # the backend skipped a damaged part of the log
                    self._damaged_part(item.error)
                elif item.msg is None:
                    self._warn(f"{self.path}: skipping an undecodable {_shown(item.topic)} message ({item.error})")
                else:
                    self._side_message(item)
                yield from self._flush(lookahead, final=False)
                if sel.done and not st.pending:
                    break
        except LogTruncated as e:
            truncated = str(e)
        finally:
            close = getattr(stream, "close", None)
            if close:
                close()
        yield from self._flush(lookahead, final=True)
        if truncated:
            self.stats.truncated = truncated
            msg = f"{self.path}: the log is truncated or corrupt ({truncated}); read {self.stats.frames} frame(s) before it"
            if self.stats.frames == 0:
                raise DmVoError(f"{msg}; no frame could be read, re-record or repair the file")
            if self.cfg.on_truncated == "error":
                raise DmVoError(f"{msg}; repair it ({self._repair_tool}) or set on_truncated=warn to use the readable part")
            self._warn(msg + "; stopped there")
        elif self.stats.frames == 0:
            raise DmVoError(f"{self.path}: no usable frames on {_shown(self.image_topic)}; check the topic and the selection options")

    def _side_message(self, item: LogMessage) -> None:
        """Buffer a depth / calibration / ground-truth message; one without the fields its kind needs (a schema
        that does not fit the data) is skipped with a warning."""
        st = self._state
        try:
            if item.topic == self.depth_topic:
                s = stamp_ns(item.msg, item.log_time)
                st.depth.append((s, item.msg))
                st.last_depth = max(st.last_depth, s)
            elif item.topic == self.calib_topic:
                spec = calibration_spec(item.msg, f"{self.path} {_shown(item.topic)}")
                if spec is not None:
                    st.calib = spec
            elif item.topic == self.gt_topic:
                s = stamp_ns(item.msg, item.log_time)
                T = pose_matrix(item.msg)
                if T is not None:
                    st.gt.append((s, T))
                    st.last_gt = max(st.last_gt, s)
        except FIELD_ERRORS as e:
            self._warn(f"{self.path}: skipping a {_shown(item.topic)} message without the expected fields ({_why(e)})")

    # -- pairing -----------------------------------------------------------------------------------------------
    def _ready(self, p: _Pending, lookahead: int) -> bool:
        st = self._state
        if st.newest_image - p.stamp > lookahead or len(st.pending) > 512:
            return True
        depth_ok = self.depth_topic is None or st.last_depth > p.stamp + int(self.cfg.depth_tolerance_s * 1e9)
        gt_ok = self.gt_topic is None or st.last_gt > p.stamp + int(self.cfg.gt_tolerance_s * 1e9)
        return depth_ok and gt_ok

    def _flush(self, lookahead: int, final: bool) -> Iterator[Frame]:
        st = self._state
        while st.pending and (final or self._ready(st.pending[0], lookahead)):
            frame = self._emit(st.pending.popleft())
            if frame is not None:
                yield frame

    @staticmethod
    def _nearest(buf: deque, stamp: int, tol_ns: int) -> tuple[Any, int] | None:
        while buf and buf[0][0] < stamp - tol_ns:  # older than any later frame can use
            buf.popleft()
        while len(buf) > 1024:
            buf.popleft()
        best = None
        for s, v in buf:
            d = abs(s - stamp)
            if d <= tol_ns and (best is None or d < best[1]):
                best = (v, d)
        return best

    def _bad(self, what: str, err: str) -> None:
        if self.cfg.on_bad_frame == "error":
            raise DmVoError(f"{err}; set on_bad_frame=skip to drop such frames")
        self.stats.skipped_bad += 1
        self._warn(f"{err}; skipped")

    @property
    def _repair_tool(self) -> str:
        return getattr(self.backend, "repair_tool", "mcap recover")

    def _damaged_part(self, what: str) -> None:
        msg = f"{self.path}: the log is corrupt ({what})"
        if self.cfg.on_truncated == "error":
            raise DmVoError(f"{msg}; repair it ({self._repair_tool}) or set on_truncated=warn to skip the damaged part")
        self.stats.skipped_damaged += 1
        self._warn(f"{msg}; skipped it, its messages are lost")

    def _warn(self, msg: str) -> None:
        self.stats.warnings.append(msg)
        log.warning(msg)

    def _intrinsics(self, spec: CameraSpec, w: int, h: int, what: str) -> Intrinsics:
        key = (spec, w, h)
        K = self._state.K_cache.get(key)
        if K is None:
            K = self._state.K_cache[key] = spec.for_image(w, h, what)
        return K

    def _emit(self, p: _Pending) -> Frame | None:
        st = self._state
        what = f"{self.path} {_shown(self.image_topic)} message {p.raw_index}"
        if p.item.msg is None:
            self._bad(what, f"{what}: cannot decode the message ({p.item.error})")
            return None
        try:
            image = self._decode_colour(p.item.msg, what)
        except DmVoError as e:
            self._bad(what, str(e))
            return None
        h, w = image.shape[:2]
        if st.size is None:
            st.size = (w, h)
        elif st.size != (w, h):
            raise DmVoError(
                f"{what}: image is {w}x{h} but earlier frames are {st.size[0]}x{st.size[1]}; mixed image sizes are not "
                "supported, split the log or choose another --topic"
            )
        if p.stamp <= st.last_stamp:
            err = (f"{what}: timestamp {p.stamp / 1e9:.6f} s is not after the previous frame's {st.last_stamp / 1e9:.6f} s "
                   "(non-monotonic timestamps)")
            if self.cfg.on_nonmonotonic == "error":
                raise DmVoError(err + "; fix the log's stamps or set on_nonmonotonic=skip")
            self.stats.skipped_nonmonotonic += 1
            self._warn(err + "; skipped")
            return None
        spec = self.override or p.calib or self._first_calib()
        if spec is None:
            if self.stats.skipped_damaged:
                raise DmVoError(f"{self.path}: no readable calibration on {_shown(self.calib_topic)} (the log is corrupt, "
                                f"{self.stats.skipped_damaged} damaged part(s) skipped); pass --intrinsics fx,fy,cx,cy")
            raise DmVoError(
                f"{self.path}: {_shown(self.calib_topic)} has no valid calibration (all-zero K); pass --intrinsics fx,fy,cx,cy"
            )
        K = self._intrinsics(spec, w, h, what)
        meta: dict = {"source_index": p.raw_index, "topic": self.image_topic, "log_time": p.item.log_time}
        depth = None
        if self.depth_topic:
            hit = self._nearest(st.depth, p.stamp, int(self.cfg.depth_tolerance_s * 1e9))
            if hit is not None:
                dwhat = f"{self.path} {_shown(self.depth_topic)} at {p.stamp / 1e9:.6f} s"
                try:
                    depth = self._decode_depth(hit[0], dwhat)
                except DmVoError as e:
                    self._warn(f"{e}; frame {p.raw_index} has no depth")
                if depth is not None:
                    meta["depth_dt"] = hit[1] / 1e9
                    dh, dw = depth.shape
                    if (dw, dh) == (w, h):
                        meta["depth_intrinsics"] = K
                    elif dw * h == dh * w:
                        meta["depth_intrinsics"] = K.scaled(dw, dh)
        gt = None
        if self.gt_topic:
            hit = self._nearest(st.gt, p.stamp, int(self.cfg.gt_tolerance_s * 1e9))
            if hit is not None:
                gt = hit[0]
                meta["gt_dt"] = hit[1] / 1e9
        st.last_stamp = p.stamp
        frame = Frame(self.stats.frames, p.stamp / 1e9, image, K, depth, gt, f"{self.image_topic}#{p.raw_index}", meta)
        self.stats.frames += 1
        self.stats.with_depth += depth is not None
        self.stats.with_gt += gt is not None
        return frame

    def _first_calib(self) -> CameraSpec | None:
        st = self._state
        if st.first_calib is None and self.calib_topic:
            st.first_calib = False
            try:
                for item in self.backend.first_messages(self.calib_topic):
                    if item.msg is not None:
                        try:
                            spec = calibration_spec(item.msg, f"{self.path} {_shown(self.calib_topic)}")
                        except FIELD_ERRORS:
                            continue
                        if spec is not None:
                            st.first_calib = spec
                            break
            except LogTruncated:
                pass
        return st.first_calib or None

    def _decode_colour(self, msg: Any, what: str) -> np.ndarray:
        return decode_image_message(msg, self.image_kind == "compressed", False, what)

    def _decode_depth(self, msg: Any, what: str) -> np.ndarray:
        return decode_image_message(msg, kind_of(self.channels[self.depth_topic].schema) == "compressed", True, what)


def decode_image_message(msg: Any, compressed: bool, depth: bool, what: str) -> np.ndarray:
    """A decoded (Compressed)Image / RawImage message -> colour (uint8) or depth (float32 m) pixels; a message
    without the fields of its kind (a schema that does not fit the data) is a DmVoError like a corrupt one."""
    try:
        if compressed:
            decode = decode_compressed_depth if depth else decode_compressed_image
            return decode(msg.data, str(_field(msg, "format", default="")), what)
        decode = decode_raw_depth if depth else decode_raw_image
        return decode(msg.data, msg.width, msg.height, msg.encoding, int(_field(msg, "step", default=0)),
                      bool(_field(msg, "is_bigendian", default=False)), what)
    except FIELD_ERRORS as e:
        kind = "a depth image" if depth else "an image"
        raise DmVoError(f"{what}: the message lacks the fields of {kind} ({_why(e)}); the log is corrupt") from None

@dataclass
class _IterState:
    pending: deque = field(default_factory=deque)
    depth: deque = field(default_factory=deque)
    gt: deque = field(default_factory=deque)
    calib: CameraSpec | None = None
    first_calib: Any = None  # None = not looked up yet, False = none in the log
    last_depth: int = -(2**62)
    last_gt: int = -(2**62)
    newest_image: int = -(2**62)
    last_stamp: int = -(2**62)
    size: tuple[int, int] | None = None
    K_cache: dict = field(default_factory=dict)


# ---------------------------------------------------------------------------------------------------------------
class McapBackend:
    """Channels and decoded messages of an MCAP file (protobuf, ROS 2 cdr or ROS 1 encodings).

    An indexed file is read through its chunk index in log-time order; a file without a readable summary (cut
    short, or written without one) is read front to back in file order, never loaded whole.
    """

    repair_tool = "mcap recover"  # named in the messages about a damaged log

    def __init__(self, path: str | Path):
        self.path = str(path)
        p = Path(path)
        if not p.is_file():
            raise DmVoError(f"{self.path}: no such file; check the path")
        with open(p, "rb") as f:
            magic = f.read(len(MCAP_MAGIC))
        if magic != MCAP_MAGIC:
            raise DmVoError(f"{self.path}: not an MCAP file (bad magic bytes); check the file")
        self._decoders: dict[int, Any] = {}
        self.damage = ""  # set when the log cannot be listed to its end (cut short or corrupt)
        self._factories = _decoder_factories()
        self._summary = self._read_summary()
        self._channels = self._list_channels()

    def _read_summary(self):
        from mcap.reader import SeekingReader

        try:
            with open(self.path, "rb") as f:
                summary = SeekingReader(f).get_summary()
        except Exception as e:  # noqa: BLE001 - any failure here means "no usable index"; read linearly instead
            log.debug("%s: no readable summary (%s)", self.path, e)
            return None
        if summary is None or not summary.chunk_indexes:
            return None
        return summary

    def _list_channels(self) -> list[LogChannel]:
        if self._summary is not None:
            s = self._summary
            counts = s.statistics.channel_message_counts if s.statistics else {}
            return [
                LogChannel(c.topic, s.schemas[c.schema_id].name if c.schema_id in s.schemas else "", counts.get(cid))
                for cid, c in s.channels.items()
            ]
        # No index: one linear pass over the records (chunk by chunk) to find the channels and count them.
        chans: dict[int, LogChannel] = {}
        counts: dict[int, int] = {}
        readable = len(MCAP_MAGIC)  # bytes up to the end of the last record that gave a message
        with open(self.path, "rb") as f:
            try:
                for schema, channel, _ in _linear_messages(f, None):
                    if channel is None:  # a damaged chunk, skipped: reading it again reports it
                        continue
                    if channel.id not in chans:
                        chans[channel.id] = LogChannel(channel.topic, schema.name if schema else "")
                    counts[channel.id] = counts.get(channel.id, 0) + 1
                    readable = f.tell()
            except LogTruncated as e:  # keep what was listed
                log.debug("%s: listing stopped early (%s)", self.path, e)
                size = Path(self.path).stat().st_size
                self.damage = (f"{sum(counts.values())} message(s) readable in the first {readable:,} of {size:,} bytes; "
                               f"{str(e)[:120]}")
                return list(chans.values())  # counts unknown for a cut file
        for cid, c in chans.items():
            c.count = counts.get(cid, 0)
        return list(chans.values())

    def channels(self) -> list[LogChannel]:
        return list(self._channels)

    def _decoder_for(self, schema, channel) -> Any:
        """A decoder callable for the channel, or a string saying why there is none (unknown encoding, or a
        schema too damaged to build one from)."""
        for fac in self._factories:
            try:
                dec = fac.decoder_for(channel.message_encoding, schema)
            except Exception as e:  # noqa: BLE001 - a corrupt schema record makes its channel undecodable, no more
                name = schema.name if schema is not None else ""
                return _shown(f"unusable schema {name!r} ({e.__class__.__name__}: {e})")[:200]
            if dec is not None:
                return dec
        return f"no decoder for encoding {channel.message_encoding!r}"

    def _decode(self, schema, channel, message) -> LogMessage:
        dec = self._decoders.get(channel.id)
        if dec is None:
            dec = self._decoders[channel.id] = self._decoder_for(schema, channel)
        if isinstance(dec, str):  # why no decoder could be built, kept so it is tried once per channel
            return LogMessage(channel.topic, message.log_time, None, dec)
        try:
            return LogMessage(channel.topic, message.log_time, dec(message.data))
        except Exception as e:  # noqa: BLE001 - a corrupt payload is reported per message, not as a crash
            return LogMessage(channel.topic, message.log_time, None, _why(e))

    def messages(self, topics: list[str]) -> Iterator[LogMessage]:
        """Decoded messages on ``topics``; raises LogTruncated where the file stops being readable. A damaged chunk
        (CRC mismatch, undecompressable) is skipped instead, through the index or without one: it comes as a
        LogMessage with an empty topic saying why."""
        if self._summary is not None:
            yield from self._indexed_messages(topics)
            return
        last_time = 0
        with open(self.path, "rb") as f:
            for schema, channel, message in _linear_messages(f, set(topics)):
                if channel is None:
                    yield LogMessage("", last_time, None, message)
                    continue
                last_time = message.log_time
                yield self._decode(schema, channel, message)

    def _indexed_messages(self, topics: list[str]) -> Iterator[LogMessage]:
        """Log-time ordered messages through the chunk index (mcap's SeekingReader). When a chunk cannot be read
        (corrupt, CRC mismatch) it is reported, left out of the index and reading resumes at the last log time."""
        import copy

        from mcap.reader import SeekingReader

        damaged: set[int] = set()
        resume_at, done_at_resume = None, 0  # log time of the last message yielded, and how many had that time
        with open(self.path, "rb") as raw:
            f = _SeekLog(raw)
            while True:
                summary = copy.copy(self._summary)
                summary.chunk_indexes = [c for c in self._summary.chunk_indexes if c.chunk_start_offset not in damaged]
                repeat = done_at_resume  # messages at resume_at already yielded before this restart
                try:
                    f.seek(0)
                    reader = SeekingReader(f, validate_crcs=True)
                    reader._summary = summary  # reuse the summary already read (avoids a second footer read)
                    for schema, channel, message in reader.iter_messages(topics=topics, log_time_order=True,
                                                                         **_from_time(resume_at)):
                        if repeat and message.log_time == resume_at:
                            repeat -= 1
                            continue
                        if message.log_time == resume_at:
                            done_at_resume += 1
                        else:
                            resume_at, done_at_resume = message.log_time, 1
                        yield self._decode(schema, channel, message)
                    return
                except Exception as e:  # noqa: BLE001 - a chunk that cannot be read is skipped, not a crash
                    bad = (f.last_seek or 0) - 9  # SeekingReader seeks past a chunk's opcode and length to read it
                    if bad not in {c.chunk_start_offset for c in summary.chunk_indexes}:
                        raise LogTruncated(_why(e)) from None
                    damaged.add(bad)
                    yield LogMessage("", resume_at or 0, None, f"damaged chunk at byte {bad:,} ({_why(e)})")

    def first_messages(self, topic: str) -> Iterator[LogMessage]:
        return self.messages([topic])


def _linear_messages(f: Any, topics: set[str] | None) -> Iterator[tuple[Any, Any, Any]]:
    """(schema, channel, message) of the messages on ``topics`` (None: all) in file order, reading the records
    front to back; a chunk whose CRC or compression is damaged gives ``(None, None, why)`` and reading goes on at
    the next record (its framing is intact). Raises LogTruncated where the records themselves stop being readable.
    The chunks are opened here rather than by mcap's NonSeekingReader, which stops at the first damaged one."""
    from mcap.records import Channel, Chunk, Message, Schema
    from mcap.stream_reader import StreamReader, breakup_chunk

    schemas: dict[int, Any] = {}
    channels: dict[int, Any] = {}
    records = StreamReader(f, emit_chunks=True).records
    while True:
        try:
            rec = next(records)
        except StopIteration:
            return
        except Exception as e:  # noqa: BLE001 - the records failing mid-file = truncated / corrupt log
            raise LogTruncated(_why(e)) from None
        inner = [rec]
        if isinstance(rec, Chunk):
            try:
                inner = breakup_chunk(rec, validate_crc=True)
            except Exception as e:  # noqa: BLE001 - a chunk that cannot be opened is skipped, not the rest of the log
                yield None, None, f"damaged chunk ending at byte {f.tell():,} ({_why(e)})"
                continue
        for r in inner:
            if isinstance(r, Schema):
                schemas[r.id] = r
            elif isinstance(r, Channel):
                channels[r.id] = r
            elif isinstance(r, Message):
                ch = channels.get(r.channel_id)
                if ch is not None and (topics is None or ch.topic in topics):
                    yield schemas.get(ch.schema_id), ch, r


class _SeekLog:
    """A file that remembers where it was last seeked to: where an indexed read of a chunk started."""

    def __init__(self, f: Any):
        self._f, self.last_seek = f, None

    def seek(self, pos: int, whence: int = 0) -> int:
        if whence == 0:
            self.last_seek = pos
        return self._f.seek(pos, whence)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._f, name)


def _from_time(t: int | None) -> dict:
    """iter_messages keyword for "log time >= t" (``starting_at`` since mcap 1.2, ``start_time`` before)."""
    import inspect

    from mcap.reader import SeekingReader

    if t is None:
        return {}
    return {"starting_at" if "starting_at" in inspect.signature(SeekingReader.iter_messages).parameters
            else "start_time": t}


def _why(e: Exception) -> str:
    """An mcap reader exception as a short reason."""
    if e.__class__.__name__ == "EndOfFile":
        return "the file ends inside a record"
    text = _shown(str(e))
    return f"{e.__class__.__name__}: {text}"[:200] if text else e.__class__.__name__


def _shown(text: str) -> str:
    """``text`` from a file (a topic, a schema name, a library's error) made safe for a one-line message:
    control characters such as newlines are escaped."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in str(text))


def _decoder_factories() -> list:
    out = []
    for mod in ("mcap_protobuf.decoder", "mcap_ros2.decoder", "mcap_ros1.decoder"):
        try:
            out.append(__import__(mod, fromlist=["DecoderFactory"]).DecoderFactory())
        except ImportError:  # pragma: no cover - all three are core dependencies
            log.debug("decoder %s not installed", mod)
    return out


def McapSource(path: str | Path, cfg: SourceConfig | None = None) -> LogFrameSource:
    """Frames from an MCAP file (Foxglove protobuf, ROS 2 or ROS 1 messages)."""
    return LogFrameSource(McapBackend(path), cfg)


__all__ = ["LogFrameSource", "McapBackend", "McapSource", "LogTruncated", "LogChannel", "LogMessage"]
