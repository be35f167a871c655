"""MCAP with Foxglove protobuf schemas: CompressedImage, CameraCalibration, RawImage (16UC1 depth), PoseInFrame."""

from __future__ import annotations

import numpy as np
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from mcap_protobuf.writer import Writer

from dm_vo.geometry.transforms import rot_to_quat
from dm_vo.synth.writers.base import SequenceWriter, depth_to_u16, encode_jpeg, time_ns
from dm_vo.types import Frame, Intrinsics

IMAGE_TOPIC = "/camera/image/compressed"
CALIB_TOPIC = "/camera/calibration"
DEPTH_TOPIC = "/camera/depth"
GT_TOPIC = "/camera/pose_gt"
CAMERA_FRAME = "camera"
WORLD_FRAME = "world"


def calibration_matrices(K: Intrinsics) -> tuple[list[float], list[float], list[float], list[float]]:
    """D, K (9), R (9), P (12) as ROS / Foxglove expect them for an undistorted pinhole camera."""
    D = list(K.dist) if K.dist else [0.0] * 5
    Km = [K.fx, 0.0, K.cx, 0.0, K.fy, K.cy, 0.0, 0.0, 1.0]
    R = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    P = [K.fx, 0.0, K.cx, 0.0, 0.0, K.fy, K.cy, 0.0, 0.0, 0.0, 1.0, 0.0]
    return D, Km, R, P


class FoxgloveMcapWriter(SequenceWriter):
    single_file = True

    def __init__(self, root, **kw):
        super().__init__(root, **kw)
        self._file = open(self.root, "wb")
        self._writer = Writer(self._file)

    def write(self, frame: Frame) -> None:
        self._check(frame)
        ns = time_ns(frame.timestamp)
        K = frame.intrinsics
        sec, nsec = divmod(ns, 1_000_000_000)

        cal = CameraCalibration(frame_id=CAMERA_FRAME, width=K.width, height=K.height, distortion_model="plumb_bob")
        cal.timestamp.seconds, cal.timestamp.nanos = sec, nsec
        D, Km, R, P = calibration_matrices(K)
        cal.D.extend(D)
        cal.K.extend(Km)
        cal.R.extend(R)
        cal.P.extend(P)
        self._writer.write_message(CALIB_TOPIC, cal, log_time=ns, publish_time=ns, sequence=self.count)

        img = CompressedImage(frame_id=CAMERA_FRAME, format="jpeg", data=encode_jpeg(frame.image, self.jpeg_quality))
        img.timestamp.seconds, img.timestamp.nanos = sec, nsec
        self._writer.write_message(IMAGE_TOPIC, img, log_time=ns, publish_time=ns, sequence=self.count)

        if self.depth:
            d = depth_to_u16(frame.depth, 1000.0).astype("<u2")
            raw = RawImage(frame_id=CAMERA_FRAME, width=d.shape[1], height=d.shape[0], encoding="16UC1",
                           step=2 * d.shape[1], data=d.tobytes())
            raw.timestamp.seconds, raw.timestamp.nanos = sec, nsec
            self._writer.write_message(DEPTH_TOPIC, raw, log_time=ns, publish_time=ns, sequence=self.count)

        if frame.gt_pose is not None:
            T = np.asarray(frame.gt_pose, dtype=float)
            q = rot_to_quat(T[:3, :3])
            pose = PoseInFrame(frame_id=WORLD_FRAME)
            pose.timestamp.seconds, pose.timestamp.nanos = sec, nsec
            pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = (float(v) for v in T[:3, 3])
            o = pose.pose.orientation
            o.x, o.y, o.z, o.w = (float(v) for v in q)
            self._writer.write_message(GT_TOPIC, pose, log_time=ns, publish_time=ns, sequence=self.count)
        self.count += 1

    def close(self) -> None:
        try:
            self._writer.finish()
        finally:
            self._file.close()
