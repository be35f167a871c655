"""MCAP sources (Foxglove protobuf, ROS 2, ROS 1) on small logs written here with the mcap writers, plus the
bad-input cases: truncated log, no image topic, unknown encoding, corrupt message, missing calibration,
non-monotonic timestamps, depth/colour count mismatch, mixed sizes."""

from __future__ import annotations

import logging

import cv2
import numpy as np
import pytest

from dm_vo.errors import DmVoError
from dm_vo.geometry.transforms import make_pose, rot_to_quat
from dm_vo.sources import SourceConfig, open_source
from dm_vo.sources.mcap_source import LogChannel, LogFrameSource, LogMessage

W, H = 64, 48
K = (50.0, 52.0, 31.5, 23.5)


def textured(i: int, w: int = W, h: int = H) -> np.ndarray:
    rng = np.random.default_rng(i)
    return rng.integers(0, 256, (h, w, 3), dtype=np.uint8)


def gt_pose(i: int) -> np.ndarray:
    R = cv2.Rodrigues(np.array([0.01 * i, 0.02, -0.005 * i]))[0]
    return make_pose(R, [0.1 * i, -0.05 * i, 0.02])


def depth_mm(i: int) -> np.ndarray:
    d = (1000 + 10 * i + np.arange(W * H).reshape(H, W) % 500).astype(np.uint16)
    d[0, 0] = 0
    return d


# ---------------------------------------------------------------- Foxglove writer
def _ts(ns: int):
    from google.protobuf.timestamp_pb2 import Timestamp

    return Timestamp(seconds=ns // 1_000_000_000, nanos=ns % 1_000_000_000)


def write_foxglove(path, n=5, *, t0=1_000_000_000_000, dt=100_000_000, calib=True, calib_size=(W, H), depth=True,
                   depth_offsets=None, gt=True, stamps=None, image_override=None, size_of=None, extra_image_topic=None,
                   calib_after_first=False, raw_encoding=None, depth_32f=False):
    """A Foxglove MCAP: PNG colour on /camera/image/compressed (or RawImage), calibration, depth, GT poses."""
    from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
    from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
    from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
    from mcap_protobuf.writer import Writer

    def calib_msg(ns):
        fx, fy, cx, cy = K
        return CameraCalibration(timestamp=_ts(ns), frame_id="cam", width=calib_size[0], height=calib_size[1],
                                 distortion_model="plumb_bob", D=[0.0] * 5, K=[fx, 0, cx, 0, fy, cy, 0, 0, 1])

    with open(path, "wb") as f:
        w = Writer(f)
        if calib and not calib_after_first:
            w.write_message("/camera/calibration", calib_msg(t0 - 1), log_time=t0 - 1, publish_time=t0 - 1)
        for i in range(n):
            ns = stamps[i] if stamps is not None else t0 + i * dt
            log_ns = t0 + i * dt + 5_000_000  # log time differs from the message stamp on purpose
            img = textured(i, *(size_of(i) if size_of else (W, H)))
            if raw_encoding:
                data = image_override(i) if image_override else (img[:, :, ::-1] if raw_encoding == "rgb8" else img).tobytes()
                msg = RawImage(timestamp=_ts(ns), frame_id="cam", width=img.shape[1], height=img.shape[0],
                               encoding=raw_encoding, step=img.shape[1] * 3, data=data)
                w.write_message("/camera/image", msg, log_time=log_ns, publish_time=log_ns)
            else:
                data = image_override(i) if image_override else cv2.imencode(".png", img)[1].tobytes()
                msg = CompressedImage(timestamp=_ts(ns), frame_id="cam", data=data, format="png")
                w.write_message("/camera/image/compressed", msg, log_time=log_ns, publish_time=log_ns)
            if extra_image_topic:
                other = CompressedImage(timestamp=_ts(ns), frame_id="cam2", format="png",
                                        data=cv2.imencode(".png", 255 - img)[1].tobytes())
                w.write_message(extra_image_topic, other, log_time=log_ns, publish_time=log_ns)
            if calib and calib_after_first and i == 0:
                w.write_message("/camera/calibration", calib_msg(ns + 1), log_time=log_ns + 1, publish_time=log_ns + 1)
            if depth and (depth_offsets is None or depth_offsets[i] is not None):
                dns = ns + (depth_offsets[i] if depth_offsets else 0)
                if depth_32f:
                    d = depth_mm(i).astype(np.float32) / 1000.0
                    dm = RawImage(timestamp=_ts(dns), width=W, height=H, encoding="32FC1", step=W * 4, data=d.tobytes())
                else:
                    dm = RawImage(timestamp=_ts(dns), width=W, height=H, encoding="16UC1", step=W * 2,
                                  data=depth_mm(i).tobytes())
                w.write_message("/camera/depth", dm, log_time=log_ns + 2, publish_time=log_ns + 2)
            if gt:
                T = gt_pose(i)
                q = rot_to_quat(T[:3, :3])
                pm = PoseInFrame(timestamp=_ts(ns), frame_id="world")
                pm.pose.position.x, pm.pose.position.y, pm.pose.position.z = T[:3, 3]
                pm.pose.orientation.x, pm.pose.orientation.y, pm.pose.orientation.z, pm.pose.orientation.w = q
                w.write_message("/camera/pose_gt", pm, log_time=log_ns + 3, publish_time=log_ns + 3)
        w.finish()
    return path


# ---------------------------------------------------------------- ROS 2 writer
ROS2_TIME = "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
ROS2_HEADER = "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
SEP = "=" * 80 + "\n"
ROS2_IMAGE = ("std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\nuint32 step\n"
              "uint8[] data\n" + SEP + ROS2_HEADER + SEP + ROS2_TIME)
ROS2_INFO = ("std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\nfloat64[] d\nfloat64[9] k\n"
             "float64[9] r\nfloat64[12] p\nuint32 binning_x\nuint32 binning_y\nsensor_msgs/RegionOfInterest roi\n"
             + SEP + ROS2_HEADER + SEP + ROS2_TIME + SEP
             + "MSG: sensor_msgs/RegionOfInterest\nuint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\n"
               "bool do_rectify\n")
ROS2_POSE = ("std_msgs/Header header\ngeometry_msgs/Pose pose\n" + SEP + ROS2_HEADER + SEP + ROS2_TIME + SEP
             + "MSG: geometry_msgs/Pose\ngeometry_msgs/Point position\ngeometry_msgs/Quaternion orientation\n" + SEP
             + "MSG: geometry_msgs/Point\nfloat64 x\nfloat64 y\nfloat64 z\n" + SEP
             + "MSG: geometry_msgs/Quaternion\nfloat64 x\nfloat64 y\nfloat64 z\nfloat64 w\n")


def write_ros2(path, n=4, *, encoding="mono8", info=True, t0=2_000_000_000_000, dt=50_000_000):
    from mcap_ros2.writer import Writer

    with open(path, "wb") as f:
        w = Writer(f)
        s_img = w.register_msgdef("sensor_msgs/msg/Image", ROS2_IMAGE)
        s_info = w.register_msgdef("sensor_msgs/msg/CameraInfo", ROS2_INFO)
        s_pose = w.register_msgdef("geometry_msgs/msg/PoseStamped", ROS2_POSE)
        for i in range(n):
            ns = t0 + i * dt
            hdr = {"stamp": {"sec": ns // 10**9, "nanosec": ns % 10**9}, "frame_id": "cam"}
            if info:
                fx, fy, cx, cy = K
                w.write_message("/cam/camera_info", s_info, {
                    "header": hdr, "height": H, "width": W, "distortion_model": "plumb_bob", "d": [0.1, -0.01, 0, 0, 0],
                    "k": [fx, 0, cx, 0, fy, cy, 0, 0, 1], "r": [1, 0, 0, 0, 1, 0, 0, 0, 1], "p": [0.0] * 12,
                    "binning_x": 0, "binning_y": 0,
                    "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False}}, log_time=ns)
            gray = cv2.cvtColor(textured(i), cv2.COLOR_BGR2GRAY)
            data, step = gray.tobytes(), W
            w.write_message("/cam/image_raw", s_img, {"header": hdr, "height": H, "width": W, "encoding": encoding,
                                                      "is_bigendian": 0, "step": step, "data": data}, log_time=ns + 1)
            T = gt_pose(i)
            q = rot_to_quat(T[:3, :3])
            w.write_message("/ground_truth/pose", s_pose, {"header": hdr, "pose": {
                "position": dict(zip("xyz", map(float, T[:3, 3]))),
                "orientation": dict(zip("xyzw", map(float, q)))}}, log_time=ns + 2)
        w.finish()
    return path


def one_line(e: pytest.ExceptionInfo) -> str:
    msg = str(e.value)
    assert "\n" not in msg and msg
    return msg


# ---------------------------------------------------------------- good input
def test_foxglove_full(tmp_path):
    p = write_foxglove(tmp_path / "a.mcap", n=5)
    src = open_source(p)
    assert src.image_topic == "/camera/image/compressed" and src.depth_topic == "/camera/depth"
    assert src.gt_topic == "/camera/pose_gt" and src.has_depth and src.has_ground_truth
    assert src.length_hint() == 5
    frames = list(src)
    assert [f.index for f in frames] == list(range(5))
    for i, f in enumerate(frames):
        np.testing.assert_array_equal(f.image, textured(i))  # PNG is lossless: exact round trip
        assert f.timestamp == pytest.approx(1000.0 + 0.1 * i, abs=1e-9)  # message stamp, not log time (+5 ms)
        assert (f.intrinsics.fx, f.intrinsics.fy, f.intrinsics.cx, f.intrinsics.cy) == K
        assert (f.intrinsics.width, f.intrinsics.height) == (W, H) and f.intrinsics.dist is None
        assert f.depth.dtype == np.float32
        np.testing.assert_allclose(f.depth, depth_mm(i) / 1000.0, rtol=1e-6)
        assert f.depth[0, 0] == 0
        np.testing.assert_allclose(f.gt_pose, gt_pose(i), atol=1e-9)
        assert f.meta["depth_intrinsics"] == f.intrinsics
    # iterating again restarts the stream
    assert len(list(src)) == 5


def test_foxglove_raw_bgr_and_32f_depth_tolerance(tmp_path):
    offs = [0, 10_000_000, 30_000_000, -15_000_000, 0]  # 10 ms and -15 ms pair; 30 ms is beyond 20 ms
    p = write_foxglove(tmp_path / "b.mcap", n=5, raw_encoding="bgr8", depth_32f=True, depth_offsets=offs, gt=False)
    frames = list(open_source(p))
    assert len(frames) == 5
    np.testing.assert_array_equal(frames[1].image, textured(1))
    assert [f.depth is not None for f in frames] == [True, True, False, True, True]
    np.testing.assert_allclose(frames[3].depth, depth_mm(3) / 1000.0, rtol=1e-6)
    assert frames[1].meta["depth_dt"] == pytest.approx(0.01)
    frames = list(open_source(p, depth_tolerance_s=0.05))
    assert all(f.depth is not None for f in frames)
    assert all(f.depth is None for f in open_source(p, depth_topic="none"))


def test_rgb8_raw_is_converted_to_bgr(tmp_path):
    p = write_foxglove(tmp_path / "c.mcap", n=2, raw_encoding="rgb8", depth=False, gt=False)
    np.testing.assert_array_equal(next(iter(open_source(p))).image, textured(0))


def test_ros2_mono8_camera_info_and_pose(tmp_path):
    p = write_ros2(tmp_path / "r2.mcap", n=4)
    src = open_source(p)
    assert src.calib_topic == "/cam/camera_info" and src.gt_topic == "/ground_truth/pose"
    frames = list(src)
    assert len(frames) == 4 and src.length_hint() == 4
    f = frames[2]
    np.testing.assert_array_equal(f.image, cv2.cvtColor(textured(2), cv2.COLOR_BGR2GRAY))
    assert f.image.ndim == 2 and f.timestamp == pytest.approx(2000.1)
    assert f.intrinsics.dist == (0.1, -0.01, 0.0, 0.0, 0.0)
    np.testing.assert_allclose(f.gt_pose, gt_pose(2), atol=1e-9)


def test_ros1_mcap(tmp_path):
    from mcap_ros1._vendor.genpy import dynamic
    from mcap_ros1.writer import Writer

    hdr_def = "MSG: std_msgs/Header\nuint32 seq\ntime stamp\nstring frame_id\n"
    img_def = ("Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\nuint32 step\n"
               "uint8[] data\n" + SEP + hdr_def)
    info_def = ("Header header\nuint32 height\nuint32 width\nstring distortion_model\nfloat64[] D\nfloat64[9] K\n"
                "float64[9] R\nfloat64[12] P\nuint32 binning_x\nuint32 binning_y\nRegionOfInterest roi\n" + SEP + hdr_def
                + SEP + "MSG: sensor_msgs/RegionOfInterest\nuint32 x_offset\nuint32 y_offset\nuint32 height\n"
                        "uint32 width\nbool do_rectify\n")
    Image = dynamic.generate_dynamic("sensor_msgs/Image", img_def)["sensor_msgs/Image"]
    Info = dynamic.generate_dynamic("sensor_msgs/CameraInfo", info_def)["sensor_msgs/CameraInfo"]
    p = tmp_path / "r1.mcap"
    with open(p, "wb") as f:
        w = Writer(f)
        for i in range(3):
            ns = 3_000_000_000_000 + i * 100_000_000
            info = Info()
            info.header.stamp.secs, info.header.stamp.nsecs = ns // 10**9, ns % 10**9
            info.width, info.height, info.K = W, H, [K[0], 0, K[2], 0, K[1], K[3], 0, 0, 1]
            w.write_message("/camera/camera_info", info, log_time=ns)
            m = Image()
            m.header.stamp.secs, m.header.stamp.nsecs = ns // 10**9, ns % 10**9
            m.width, m.height, m.encoding, m.step = W, H, "rgb8", W * 3
            m.data = textured(i)[:, :, ::-1].tobytes()
            w.write_message("/camera/image_raw", m, log_time=ns + 1)
        w.finish()
    frames = list(open_source(p))
    assert len(frames) == 3
    np.testing.assert_array_equal(frames[2].image, textured(2))
    assert frames[1].timestamp == pytest.approx(3000.1) and frames[0].intrinsics.fy == K[1]


def test_topic_choice(tmp_path):
    p = write_foxglove(tmp_path / "t.mcap", n=3, depth=False, gt=False, extra_image_topic="/aux/image")
    assert open_source(p).image_topic == "/camera/image/compressed"
    frames = list(open_source(p, topic="/aux/image"))
    np.testing.assert_array_equal(frames[0].image, 255 - textured(0))
    with pytest.raises(DmVoError) as e:
        open_source(p, topic="/nope")
    assert "/aux/image" in one_line(e) and "/camera/image/compressed" in str(e.value)


def test_selection_start_step_max(tmp_path):
    p = write_foxglove(tmp_path / "s.mcap", n=10, depth=False, gt=False)
    src = open_source(p, start=1, step=3, max_frames=2)
    assert src.length_hint() == 2
    frames = list(src)
    assert [f.meta["source_index"] for f in frames] == [1, 4] and [f.index for f in frames] == [0, 1]
    np.testing.assert_array_equal(frames[1].image, textured(4))


def test_calibration_first_in_file_when_after_image(tmp_path):
    p = write_foxglove(tmp_path / "late.mcap", n=3, calib_after_first=True, depth=False, gt=False)
    frames = list(open_source(p))
    assert len(frames) == 3 and frames[0].intrinsics.fx == K[0]


def test_calibration_resolution(tmp_path):
    # calibration for 128x96 (exactly twice the image): scaled with the pixel-centre convention
    p = write_foxglove(tmp_path / "x2.mcap", n=2, calib_size=(2 * W, 2 * H), depth=False, gt=False)
    f = next(iter(open_source(p)))
    assert f.intrinsics.fx == pytest.approx(K[0] / 2) and f.intrinsics.cx == pytest.approx((K[2] + 0.5) / 2 - 0.5)
    p = write_foxglove(tmp_path / "bad.mcap", n=2, calib_size=(100, 90), depth=False, gt=False)
    with pytest.raises(DmVoError) as e:
        list(open_source(p))
    assert "100x90" in one_line(e) and "--intrinsics" in str(e.value)


def test_intrinsics_override_calibration(tmp_path):
    p = write_foxglove(tmp_path / "o.mcap", n=2, depth=False, gt=False)
    f = next(iter(open_source(p, intrinsics="40,41,30,20,0.1,0.01,0,0")))
    assert (f.intrinsics.fx, f.intrinsics.cy) == (40.0, 20.0) and f.intrinsics.dist == (0.1, 0.01, 0.0, 0.0)


def test_streams_lazily():
    """The first frame comes out before the backend has been read to the end (one frame of lookahead)."""
    consumed = []

    class Msg:
        def __init__(self, i):
            self.data = cv2.imencode(".png", textured(i))[1].tobytes()
            self.format = "png"

    class Backend:
        path = "fake.mcap"

        def channels(self):
            return [LogChannel("/img", "foxglove.CompressedImage", 1000)]

        def messages(self, topics):
            for i in range(1000):
                consumed.append(i)
                yield LogMessage("/img", 10**9 + i * 10**8, Msg(i % 7))

        def first_messages(self, topic):
            return iter(())

    src = LogFrameSource(Backend(), SourceConfig(intrinsics="50,50,31.5,23.5"))
    it = iter(src)
    first = next(it)
    assert first.index == 0 and len(consumed) <= 2
    it.close()


# ---------------------------------------------------------------- bad input
def test_missing_file(tmp_path):
    with pytest.raises(DmVoError) as e:
        open_source(tmp_path / "nope.mcap")
    assert "no such file" in one_line(e)


def test_not_an_mcap(tmp_path):
    (tmp_path / "junk.mcap").write_bytes(b"hello world")
    with pytest.raises(DmVoError) as e:
        open_source(tmp_path / "junk.mcap")
    assert "bad magic" in one_line(e)


def test_truncated_mcap_yields_readable_part_then_warns(tmp_path, caplog):
    from mcap.writer import CompressionType
    import mcap_protobuf.writer as pw

    # small chunks so that half a file still holds whole chunks
    orig = pw.Writer.__init__

    def small_chunks(self, output, **kw):
        orig(self, output, chunk_size=2048, compression=CompressionType.NONE)

    pw.Writer.__init__ = small_chunks
    try:
        p = write_foxglove(tmp_path / "full.mcap", n=12)
    finally:
        pw.Writer.__init__ = orig
    data = p.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    with caplog.at_level(logging.WARNING, logger="dm_vo.sources"):
        src = open_source(cut)
        frames = list(src)
    assert 0 < len(frames) < 12
    for f in frames:  # what was read is intact
        np.testing.assert_array_equal(f.image, textured(f.meta["source_index"]))
    assert src.stats.truncated and any("truncated" in r.message for r in caplog.records)
    with pytest.raises(DmVoError) as e:
        list(open_source(cut, on_truncated="error"))
    assert "truncated" in one_line(e)
    tiny = tmp_path / "tiny.mcap"
    tiny.write_bytes(data[:200])
    with pytest.raises(DmVoError) as e:
        list(open_source(tiny))
    one_line(e)


def test_no_image_topics(tmp_path):
    p = write_foxglove(tmp_path / "noimg.mcap", n=0, depth=False)
    from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
    from mcap_protobuf.writer import Writer

    with open(p, "wb") as f:
        w = Writer(f)
        w.write_message("/camera/pose_gt", PoseInFrame(frame_id="world"), log_time=1, publish_time=1)
        w.finish()
    with pytest.raises(DmVoError) as e:
        open_source(p)
    assert "no image topics" in one_line(e) and "/camera/pose_gt" in str(e.value)


def test_unknown_encoding(tmp_path):
    p = write_foxglove(tmp_path / "enc.mcap", n=3, raw_encoding="bgr8", depth=False, gt=False)
    # rewrite with an unknown encoding on frame 1 by writing a fresh log
    from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
    from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
    from mcap_protobuf.writer import Writer

    with open(p, "wb") as f:
        w = Writer(f)
        w.write_message("/cal", CameraCalibration(width=W, height=H, K=[50, 0, 31.5, 0, 50, 23.5, 0, 0, 1]), log_time=1,
                        publish_time=1)
        for i, enc in enumerate(["bgr8", "yuv420_weird", "bgr8"]):
            m = RawImage(timestamp=_ts(10**9 + i), width=W, height=H, encoding=enc, step=W * 3,
                         data=textured(i).tobytes())
            w.write_message("/camera/image", m, log_time=10 + i, publish_time=10 + i)
        w.finish()
    with pytest.raises(DmVoError) as e:
        list(open_source(p))
    assert "unknown image encoding 'yuv420_weird'" in one_line(e)
    src = open_source(p, on_bad_frame="skip")
    assert [f.meta["source_index"] for f in src] == [0, 2] and src.stats.skipped_bad == 1


def test_corrupt_image_message(tmp_path):
    good = lambda i: cv2.imencode(".png", textured(i))[1].tobytes()  # noqa: E731
    p = write_foxglove(tmp_path / "bad.mcap", n=4, depth=False, gt=False,
                       image_override=lambda i: b"\x89PNG garbage" if i == 2 else good(i))
    with pytest.raises(DmVoError) as e:
        list(open_source(p))
    assert "cannot decode" in one_line(e) and "message 2" in str(e.value)
    assert len(list(open_source(p, on_bad_frame="skip"))) == 3


def test_corrupt_raw_size(tmp_path):
    p = write_foxglove(tmp_path / "short.mcap", n=2, raw_encoding="bgr8", depth=False, gt=False,
                       image_override=lambda i: b"\x00" * 100)
    with pytest.raises(DmVoError) as e:
        list(open_source(p))
    assert "bytes of pixel data" in one_line(e)


def test_missing_calibration(tmp_path):
    p = write_foxglove(tmp_path / "nocal.mcap", n=2, calib=False, depth=False, gt=False)
    with pytest.raises(DmVoError) as e:
        open_source(p)
    assert "no camera calibration" in one_line(e) and "--intrinsics" in str(e.value)
    assert len(list(open_source(p, intrinsics="50,50,31.5,23.5"))) == 2


def test_nonmonotonic_timestamps(tmp_path):
    t = [10**12, 10**12 + 10**8, 10**12 + 5 * 10**7, 10**12 + 3 * 10**8]
    p = write_foxglove(tmp_path / "nm.mcap", n=4, stamps=t, depth=False, gt=False)
    with pytest.raises(DmVoError) as e:
        list(open_source(p))
    assert "non-monotonic" in one_line(e)
    src = open_source(p, on_nonmonotonic="skip")
    assert [f.meta["source_index"] for f in src] == [0, 1, 3] and src.stats.skipped_nonmonotonic == 1


def test_depth_count_mismatch_is_graceful(tmp_path):
    p = write_foxglove(tmp_path / "dm.mcap", n=6, depth_offsets=[0, None, 0, None, None, 0])
    src = open_source(p)
    frames = list(src)
    assert len(frames) == 6 and [f.depth is not None for f in frames] == [True, False, True, False, False, True]
    assert src.stats.with_depth == 3


def test_mixed_image_sizes(tmp_path):
    p = write_foxglove(tmp_path / "mix.mcap", n=3, depth=False, gt=False, calib=False,
                       size_of=lambda i: (W, H) if i < 2 else (W // 2, H // 2))
    with pytest.raises(DmVoError) as e:
        list(open_source(p, intrinsics="50,50,15,10"))
    assert "mixed image sizes" in one_line(e)


def test_unsupported_distortion_model(tmp_path):
    from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
    from mcap_protobuf.writer import Writer

    p = tmp_path / "fe.mcap"
    with open(p, "wb") as f:
        w = Writer(f)
        w.write_message("/cal", CameraCalibration(width=W, height=H, distortion_model="kannala_brandt", D=[0.1, 0, 0, 0],
                                                  K=[50, 0, 31.5, 0, 50, 23.5, 0, 0, 1]), log_time=1, publish_time=1)
        w.write_message("/img", CompressedImage(format="png", data=cv2.imencode(".png", textured(0))[1].tobytes()),
                        log_time=2, publish_time=2)
        w.finish()
    with pytest.raises(DmVoError) as e:
        list(open_source(p))
    assert "kannala_brandt" in one_line(e)


@pytest.mark.data
def test_real_ros2_mcap_t265(shared_data):
    d = shared_data / "kapture" / "t265" / "derived" / "trimmed_locoffice_ros2_mcap"
    with pytest.raises(DmVoError) as e:
        open_source(d)  # no CameraInfo in this log
    assert "no camera calibration" in one_line(e)
    frames = list(open_source(d, intrinsics="285,285,424,400"))
    assert len(frames) == 3 and frames[0].image.shape == (800, 848) and frames[0].image.dtype == np.uint8
    assert all(b.timestamp > a.timestamp for a, b in zip(frames, frames[1:]))


# ---------------------------------------------------------------- found by fuzzing (tests/test_fuzz_sources_mcap.py)
def _chunks(path) -> list[tuple[int, int]]:
    """(offset, length) of the Chunk records of an MCAP file, from the record framing (opcode, length) alone, so
    files written without an index are read too."""
    import struct

    data, pos, out = path.read_bytes(), 8, []
    while pos + 9 <= len(data):
        opcode, length = struct.unpack_from("<BQ", data, pos)
        if opcode == 0x06:
            out.append((pos, 9 + length))
        if opcode == 0x02:  # footer
            break
        pos += 9 + length
    return out


def _write_small_chunks(path, compression: str, n: int = 8, index: bool = True):
    import mcap_protobuf.writer as pw
    from mcap.writer import CompressionType, IndexType, Writer

    orig = pw.McapWriter
    comp = {"none": CompressionType.NONE, "zstd": CompressionType.ZSTD}[compression]
    extra = {} if index else {"index_types": IndexType.NONE}
    pw.McapWriter = lambda out, **kw: Writer(out, **{**kw, "chunk_size": 2048, "compression": comp, **extra})
    try:
        return write_foxglove(path, n=n)
    finally:
        pw.McapWriter = orig


def _zero_chunk_records(path, k: int) -> None:
    """Overwrite the records of chunk ``k`` with zeros (its framing stays intact)."""
    import struct

    data = bytearray(path.read_bytes())
    off, length = _chunks(path)[k]
    name_len_at = off + 9 + 28
    start = name_len_at + 4 + struct.unpack_from("<I", data, name_len_at)[0] + 8
    data[start:off + length] = bytes(off + length - start)
    path.write_bytes(bytes(data))


def test_mcap_in_one_chunk_cut_short_says_truncated(tmp_path):
    # The default writer puts a small log in one chunk: any cut used to say "no image topics".
    p = write_foxglove(tmp_path / "one.mcap", n=5)
    data = p.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 10])
    with pytest.raises(DmVoError) as e:
        open_source(cut)
    msg = one_line(e)
    assert "truncated or damaged" in msg and "no image topics" not in msg
    assert f"0 message(s) readable in the first 8 of {len(data) // 10:,} bytes" in msg and "no image messages" in msg


@pytest.mark.parametrize("index", [True, False], ids=["indexed", "no-index"])
@pytest.mark.parametrize("compression", ["none", "zstd"])
def test_damaged_chunk_costs_only_its_own_frames(tmp_path, compression, index, caplog):
    # Before: reading stopped at the damaged chunk (every later frame lost); an uncompressed chunk of zeros was
    # even dropped silently (CRCs were not checked). A log without an index stopped there until session 12.
    p = _write_small_chunks(tmp_path / "c.mcap", compression, index=index)
    if not index:
        from mcap.reader import SeekingReader

        with open(p, "rb") as f:
            assert not SeekingReader(f).get_summary().chunk_indexes  # read front to back
    intact = {f.timestamp for f in open_source(p)}
    _zero_chunk_records(p, len(_chunks(p)) // 2)
    with caplog.at_level(logging.WARNING, logger="dm_vo.sources"):
        src = open_source(p)
        frames = list(src)
    got = {f.timestamp for f in frames}
    assert got < intact and len(intact) - len(got) <= 1  # a 2 KiB chunk holds at most one 64x48 PNG
    assert max(got) == max(intact)  # frames after the damage are read
    for f in frames:
        np.testing.assert_array_equal(f.image, textured(int(round((f.timestamp - 1000.0) / 0.1))))
    assert src.stats.skipped_damaged == 1 and any("corrupt" in r.message for r in caplog.records)
    with pytest.raises(DmVoError) as e:
        list(open_source(p, on_truncated="error"))
    assert "corrupt" in one_line(e)


def _foxglove_descriptor(module) -> bytes:
    from google.protobuf import descriptor_pb2

    fds, seen = descriptor_pb2.FileDescriptorSet(), set()

    def add(fd):
        if fd.name not in seen:
            seen.add(fd.name)
            for dep in fd.dependencies:
                add(dep)
            fds.file.add().ParseFromString(fd.serialized_pb)

    add(module.DESCRIPTOR)
    return fds.SerializeToString()


def _write_raw(path, channels) -> None:
    """An MCAP written with the plain mcap writer: (topic, schema name, schema data, payloads) per channel."""
    from mcap.writer import Writer

    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        for topic, name, schema, payloads in channels:
            cid = w.register_channel(topic, "protobuf", w.register_schema(name, "protobuf", schema))
            for i, data in enumerate(payloads):
                w.add_message(cid, log_time=1000 + i, data=data, publish_time=1000 + i)
        w.finish()


def test_corrupt_schema_record_is_one_line_error(tmp_path):
    # Before: the protobuf decoder factory's DecodeError / TypeError escaped as a traceback.
    p = tmp_path / "s.mcap"
    _write_raw(p, [("/camera/image/compressed", "foxglove.CompressedImage", b"\x0a\xff\x01garbage", [b"\x01\x02"])])
    with pytest.raises(DmVoError) as e:
        list(open_source(p, intrinsics="50,50,31.5,23.5"))
    assert "unusable schema 'foxglove.CompressedImage'" in one_line(e)


def test_schema_that_does_not_fit_its_messages(tmp_path):
    # A RawImage schema whose "width" field is renamed (one flipped byte): before, AttributeError from msg.width.
    import foxglove_schemas_protobuf.RawImage_pb2 as ri
    from foxglove_schemas_protobuf.RawImage_pb2 import RawImage

    schema = _foxglove_descriptor(ri).replace(b"\x05width", b"\x05vidth")
    msg = RawImage(width=W, height=H, encoding="mono8", step=W, data=bytes(W * H)).SerializeToString()
    p = tmp_path / "f.mcap"
    _write_raw(p, [("/camera/image", "foxglove.RawImage", schema, [msg, msg])])
    with pytest.raises(DmVoError) as e:
        list(open_source(p, intrinsics="50,50,31.5,23.5"))
    assert "lacks the fields of an image" in one_line(e)
    with pytest.raises(DmVoError) as e:  # skipping every frame leaves none
        list(open_source(p, intrinsics="50,50,31.5,23.5", on_bad_frame="skip"))
    assert "no usable frames" in one_line(e)


def test_control_characters_in_topic_and_schema_names(tmp_path):
    # Before: a newline in a topic / schema name split the error message over two lines.
    p = tmp_path / "n.mcap"
    _write_raw(p, [("/a\nb", "x\ny", b"", [b""])])
    with pytest.raises(DmVoError) as e:
        open_source(p)
    assert "/a\\nb (x\\ny)" in one_line(e)
