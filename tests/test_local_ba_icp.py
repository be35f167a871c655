"""KeyframeICP: the depth ICP of keyframe pairs and of tracking frames, computed once per pair and kept only where
it can be trusted."""

from __future__ import annotations

import cv2
import numpy as np

from dm_vo.geometry.transforms import invert_pose, make_pose, rotation_angle_deg
from dm_vo.local_ba import LocalBAConfig
from dm_vo.local_ba_icp import KeyframeICP
from dm_vo.types import Intrinsics

W, H = 320, 240
INTR = Intrinsics(250.0, 250.0, 159.5, 119.5, W, H)
# Inside a four-sided pyramid whose apex lies 2 m ahead: every face at 37 deg to the view, every direction constrained.
PLANES = [(np.array(n), 1.6) for n in ((0.6, 0.0, 0.8), (-0.6, 0.0, 0.8), (0.0, 0.6, 0.8), (0.0, -0.6, 0.8))]


def pyramid_depth(T_wc: np.ndarray) -> np.ndarray:
    """Rendered depth (z in the camera) of the pyramid's inside seen from camera-to-world ``T_wc``: each ray leaves
    through the face it meets first."""
    u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    ray_c = np.stack(((u - INTR.cx) / INTR.fx, (v - INTR.cy) / INTR.fy, np.ones_like(u)), -1)
    ray_w, c = ray_c @ T_wc[:3, :3].T, T_wc[:3, 3]
    t = np.full(u.shape, np.inf)
    for n, d in PLANES:
        denom = ray_w @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            tp = (d - c @ n) / denom
        t = np.where((tp > 0) & (tp < t), tp, t)
    return np.where(np.isfinite(t), t, 0.0).astype(np.float32)  # t along ray_c (z = 1) is the camera depth


def poses() -> tuple[np.ndarray, np.ndarray]:
    Ta = make_pose(np.eye(3), [0.0, 0.0, 0.0])
    Tb = make_pose(cv2.Rodrigues(np.array([0.02, -0.03, 0.01]))[0], [0.05, -0.02, 0.04])
    return Ta, Tb


def icp(config: LocalBAConfig | None = None) -> KeyframeICP:
    Ta, Tb = poses()
    depth = {0: pyramid_depth(Ta), 1: pyramid_depth(Tb)}
    return KeyframeICP(config or LocalBAConfig(), (0.05, 50.0), depth, {0: INTR, 1: INTR})


def test_a_keyframe_pair_icp_corrects_the_start_and_is_computed_once():
    Ta, Tb = poses()
    k = icp()
    start = {0: Ta, 1: Tb @ make_pose(cv2.Rodrigues(np.array([0.0, 0.004, 0.0]))[0], [0.006, 0.0, -0.004])}
    (a, b, T_ab, info), = k.factors([(0, 1), (0, 1)], start, {1}, {0})
    truth = invert_pose(Ta) @ Tb
    d = invert_pose(truth) @ T_ab
    assert (a, b) == (0, 1) and np.linalg.norm(d[:3, 3]) < 1e-3 and rotation_angle_deg(d[:3, :3]) < 0.05
    assert info.shape == (6, 6) and np.all(np.linalg.eigvalsh(info) > 0) and k.used == 1
    k.factors([(0, 1)], {0: Ta, 1: Tb}, {1}, {0})  # cached: not run again from the new poses
    assert k.used == 1
    assert k.factors([(0, 1)], start, set(), {0, 1}) == []  # a pair of fixed keyframes needs no factor


def test_untrusted_or_impossible_icp_gives_nothing():
    Ta, Tb = poses()
    off = {0: Ta, 1: Tb @ make_pose(np.eye(3), [0.02, 0.0, 0.0])}  # 2 cm off: beyond a 5 mm correction limit
    assert icp(LocalBAConfig(icp_max_correction_m=0.005)).factors([(0, 1)], off, {1}, {0}) == []
    k = icp()
    k._depth.pop(1)  # a keyframe without depth (the shared dict of the bundle adjustment)
    assert k.factors([(0, 1)], {0: Ta, 1: Tb}, {1}, {0}) == [] and k.used == 0


def test_a_tracking_frame_aligns_to_its_keyframe_and_old_keyframes_are_forgotten():
    Ta, Tb = poses()
    k = icp()
    start = Tb @ make_pose(np.eye(3), [0.004, -0.003, 0.0])
    T_kc, info = k.to_keyframe(0, pyramid_depth(Tb), INTR, invert_pose(Ta) @ start)
    assert np.linalg.norm((invert_pose(invert_pose(Ta) @ Tb) @ T_kc)[:3, 3]) < 1e-3 and info.shape == (6, 6)
    k.factors([(0, 1)], {0: Ta, 1: Tb}, {1}, {0})
    k.prune({1})  # keyframe 0 left the window: its cloud and its pair go
    assert not k._pairs and list(k._clouds) == [1]
    assert k.to_keyframe(0, pyramid_depth(Tb), INTR, invert_pose(Ta) @ start) is not None  # rebuilt from its depth
