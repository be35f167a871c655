"""MCAP with ROS 2 messages (CDR): sensor_msgs CompressedImage / CameraInfo / Image (16UC1), geometry_msgs PoseStamped."""

from __future__ import annotations

import numpy as np
from mcap_ros2.writer import Writer

from dm_vo.geometry.transforms import rot_to_quat
from dm_vo.synth.writers.base import SequenceWriter, depth_to_u16, encode_jpeg, time_ns
from dm_vo.synth.writers.mcap_foxglove import CAMERA_FRAME, DEPTH_TOPIC, GT_TOPIC, IMAGE_TOPIC, WORLD_FRAME, calibration_matrices
from dm_vo.types import Frame

INFO_TOPIC = "/camera/camera_info"
_SEP = "=" * 80 + "\n"

_TIME = "int32 sec\nuint32 nanosec\n"
_HEADER = "builtin_interfaces/Time stamp\nstring frame_id\n"


def _msgdef(main: str, *deps: tuple[str, str]) -> str:
    """A ROS 2 message definition with its dependencies appended (the layout rosbag2 stores in MCAP)."""
    return main + "".join(f"{_SEP}MSG: {name}\n{text}" for name, text in deps)


HEADER_DEPS = (("std_msgs/Header", _HEADER), ("builtin_interfaces/Time", _TIME))
COMPRESSED_IMAGE = _msgdef("std_msgs/Header header\nstring format\nuint8[] data\n", *HEADER_DEPS)
IMAGE = _msgdef("std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\n"
                "uint32 step\nuint8[] data\n", *HEADER_DEPS)
CAMERA_INFO = _msgdef(
    "std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\nfloat64[] d\nfloat64[9] k\n"
    "float64[9] r\nfloat64[12] p\nuint32 binning_x\nuint32 binning_y\nsensor_msgs/RegionOfInterest roi\n",
    *HEADER_DEPS,
    ("sensor_msgs/RegionOfInterest", "uint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\nbool do_rectify\n"),
)
POSE_STAMPED = _msgdef(
    "std_msgs/Header header\ngeometry_msgs/Pose pose\n",
    *HEADER_DEPS,
    ("geometry_msgs/Pose", "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation\n"),
    ("geometry_msgs/Point", "float64 x\nfloat64 y\nfloat64 z\n"),
    ("geometry_msgs/Quaternion", "float64 x\nfloat64 y\nfloat64 z\nfloat64 w\n"),
)


class Ros2McapWriter(SequenceWriter):
    single_file = True

    def __init__(self, root, **kw):
        super().__init__(root, **kw)
        self._file = open(self.root, "wb")
        self._writer = Writer(self._file)
        self._s_img = self._writer.register_msgdef("sensor_msgs/msg/CompressedImage", COMPRESSED_IMAGE)
        self._s_info = self._writer.register_msgdef("sensor_msgs/msg/CameraInfo", CAMERA_INFO)
        self._s_depth = self._writer.register_msgdef("sensor_msgs/msg/Image", IMAGE) if self.depth else None
        self._s_pose = self._writer.register_msgdef("geometry_msgs/msg/PoseStamped", POSE_STAMPED)

    def write(self, frame: Frame) -> None:
        self._check(frame)
        ns = time_ns(frame.timestamp)
        sec, nsec = divmod(ns, 1_000_000_000)
        K = frame.intrinsics

        def header(frame_id: str) -> dict:
            return {"stamp": {"sec": sec, "nanosec": nsec}, "frame_id": frame_id}

        D, Km, R, P = calibration_matrices(K)
        info = {"header": header(CAMERA_FRAME), "height": K.height, "width": K.width, "distortion_model": "plumb_bob",
                "d": D, "k": Km, "r": R, "p": P, "binning_x": 0, "binning_y": 0,
                "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False}}
        w = self._writer
        w.write_message(INFO_TOPIC, self._s_info, info, log_time=ns, publish_time=ns, sequence=self.count)
        img = {"header": header(CAMERA_FRAME), "format": "jpeg", "data": encode_jpeg(frame.image, self.jpeg_quality)}
        w.write_message(IMAGE_TOPIC, self._s_img, img, log_time=ns, publish_time=ns, sequence=self.count)
        if self.depth:
            d = depth_to_u16(frame.depth, 1000.0).astype("<u2")
            depth = {"header": header(CAMERA_FRAME), "height": d.shape[0], "width": d.shape[1], "encoding": "16UC1",
                     "is_bigendian": 0, "step": 2 * d.shape[1], "data": d.tobytes()}
            w.write_message(DEPTH_TOPIC, self._s_depth, depth, log_time=ns, publish_time=ns, sequence=self.count)
        if frame.gt_pose is not None:
            T = np.asarray(frame.gt_pose, dtype=float)
            q = rot_to_quat(T[:3, :3])
            pose = {"header": header(WORLD_FRAME), "pose": {
                "position": {"x": float(T[0, 3]), "y": float(T[1, 3]), "z": float(T[2, 3])},
                "orientation": {"x": float(q[0]), "y": float(q[1]), "z": float(q[2]), "w": float(q[3])}}}
            w.write_message(GT_TOPIC, self._s_pose, pose, log_time=ns, publish_time=ns, sequence=self.count)
        self.count += 1

    def close(self) -> None:
        try:
            self._writer.finish()
        finally:
            self._file.close()
