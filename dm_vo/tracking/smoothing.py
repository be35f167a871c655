"""Smooth the tracked frames' poses with a constant-velocity motion prior (GTSAM, at the end of a run).

Every tracking frame is posed on its own (PnP against its keyframe and the local map), so consecutive frames carry
independent errors of a few millimetres: on TUM fr1 xyz a frame's error changes by 6.2 mm RMS from one frame to the
next (2.1 mm after this). A camera that is carried or driven cannot move like that at 30 Hz. Here each frame's estimate
becomes a robust (Huber) measurement of a ``gtsam.NavState`` (attitude, position, velocity), and consecutive
states are joined by ``gtsam.ConstantVelocityFactor`` under a white-noise-acceleration model (velocity a random
walk with density ``accel_sigma``) under a Huber kernel, so a real jolt is kept rather than smeared; then
Levenberg-Marquardt solves all of it at once (a fixed-interval smoother). The keyframes' frames are held where the
pose graph and the local BA put them. Frames far apart in time are barely coupled (the factor's sigmas grow with
the gap), so low-rate sequences keep their poses; chains break at a new segment and at gaps above ``max_gap_s``.

Units: positions and ``accel_sigma`` / ``position_sigma`` are in scene depths (the median depth of the keyframes),
so a monocular run, whose map unit is arbitrary, is smoothed exactly as the same run with metric depth.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Callable, ClassVar

import gtsam
import numpy as np

from dm_vo.config_merge import NON_NEGATIVE, POSITIVE, at_least
from dm_vo.tracking.keyframes import KeyframeInfo
from dm_vo.tracking.results import VOTrajectory

_FREE = 1e3  # sigma of a component a factor does not constrain
_HELD = 1e-7  # sigma of a pose that is held (rad, scene depths)


@dataclass
class SmoothingConfig:
    """``dm_vo/configs/vo.yaml`` section ``smoothing``."""

    enabled: bool = True
    position_sigma: float = 0.003  # a frame's measured position, in scene depths (3 mm at 1 m)
    rotation_sigma_deg: float = 0.2  # its measured attitude
    accel_sigma: float = 0.2  # white-noise acceleration density, scene depths / s^1.5 (random-walk velocity)
    rotation_rate_sigma_deg: float = 60.0  # the attitude's random walk, deg / s^0.5 (loose: rotations stay measured)
    huber_k: float = 1.345  # measurement kernel, in sigmas (a frame off by much more is down-weighted)
    motion_kernel_k: float = 0.5  # Huber kernel on the motion prior, in sigmas (0: Gaussian): a real jolt stays
    max_gap_s: float = 0.5  # frames further apart in time are not joined
    min_chain: int = 3  # shorter chains are left as they are
    max_iters: int = 20

    RANGES: ClassVar[dict] = {  # checked by dm_vo.config_merge.merge_config
        "position_sigma": POSITIVE, "rotation_sigma_deg": POSITIVE, "accel_sigma": POSITIVE,
        "rotation_rate_sigma_deg": POSITIVE, "huber_k": POSITIVE, "motion_kernel_k": NON_NEGATIVE,
        "max_gap_s": POSITIVE, "min_chain": at_least(3), "max_iters": at_least(1),
    }


def chains(timestamps: np.ndarray, segments: np.ndarray, max_gap_s: float) -> list[np.ndarray]:
    """Index runs (in time order) of frames that are joined: same segment, time steps in (0, ``max_gap_s``]."""
    order = np.argsort(timestamps, kind="stable")
    t, seg = timestamps[order], segments[order]
    dt = np.diff(t)
    breaks = np.flatnonzero((dt > max_gap_s) | (dt <= 0) | (np.diff(seg) != 0)) + 1
    return [c for c in np.split(order, breaks) if len(c)]


def smooth_poses(timestamps: np.ndarray, poses: np.ndarray, segments: np.ndarray, scene_depth: float,
                 cfg: SmoothingConfig | None = None, fixed: np.ndarray | None = None) -> np.ndarray | None:
    """[N,4,4] camera-to-world ``poses`` at ``timestamps`` [N] (seconds), ``segments`` [N] -> the smoothed poses
    (None where GTSAM's solver fails).

    ``scene_depth`` (> 0, map units) converts the config's sigmas into map units; ``fixed`` [N] bool: frames that
    keep their pose (the keyframes, whose poses the pose graph and the local BA decided)."""
    cfg = cfg or SmoothingConfig()
    poses = np.asarray(poses, np.float64)
    out = poses.copy()
    timestamps = np.asarray(timestamps, np.float64)
    if not np.isfinite(scene_depth) or scene_depth <= 0:
        return out
    s = float(scene_depth)
    rot = np.deg2rad(cfg.rotation_sigma_deg)
    meas = gtsam.noiseModel.Robust.Create(
        gtsam.noiseModel.mEstimator.Huber.Create(cfg.huber_k),
        gtsam.noiseModel.Diagonal.Sigmas(np.r_[[rot] * 3, [cfg.position_sigma * s] * 3, [_FREE * s] * 3]))
    hold = gtsam.noiseModel.Diagonal.Sigmas(np.r_[[_HELD] * 3, [_HELD * s] * 3, [_FREE * s] * 3])
    fixed = np.zeros(len(poses), bool) if fixed is None else np.asarray(fixed, bool)
    q, w = cfg.accel_sigma * s, np.deg2rad(cfg.rotation_rate_sigma_deg)
    motion_kernel = gtsam.noiseModel.mEstimator.Huber.Create(cfg.motion_kernel_k) if cfg.motion_kernel_k > 0 else None
    graph, values, keys = gtsam.NonlinearFactorGraph(), gtsam.Values(), []
    for chain in chains(timestamps, np.asarray(segments), cfg.max_gap_s):
        if len(chain) < cfg.min_chain:
            continue
        t = timestamps[chain]
        vel = np.gradient(poses[chain, :3, 3], t, axis=0)  # start: central differences (chains have >= 3 frames)
        for j, i in enumerate(chain):
            state = gtsam.NavState(gtsam.Rot3(poses[i, :3, :3]), poses[i, :3, 3], vel[j])
            values.insert(int(i), state)
            graph.add(gtsam.PriorFactorNavState(int(i), state, hold if fixed[i] else meas))
        for j in range(len(chain) - 1):
            dt = float(t[j + 1] - t[j])
            sig = np.r_[[w * np.sqrt(dt)] * 3, [q * np.sqrt(dt ** 3 / 3.0)] * 3, [q * np.sqrt(dt)] * 3]
            model = gtsam.noiseModel.Diagonal.Sigmas(sig)
            if motion_kernel is not None:
                model = gtsam.noiseModel.Robust.Create(motion_kernel, model)
            graph.add(gtsam.ConstantVelocityFactor(int(chain[j]), int(chain[j + 1]), dt, model))
        keys.extend(int(i) for i in chain)
    if not keys:
        return out
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(cfg.max_iters)
    try:
        result = gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()
    except RuntimeError:  # an indeterminate system: the caller keeps the poses as measured rather than fail the run
        return None
    for i in keys:
        if fixed[i]:
            continue
        state = result.atNavState(i)
        out[i, :3, :3] = state.attitude().matrix()
        out[i, :3, 3] = state.position()
    return out


def smooth_trajectory(traj: VOTrajectory, keyframes: dict[int, KeyframeInfo], frame_kf: np.ndarray,
                      cfg: SmoothingConfig, warn: Callable[[str], None] | None = None) -> VOTrajectory:
    """``traj`` with its tracking frames smoothed and its keyframes held (``unsmoothed_poses`` keeps the input).
    ``frame_kf`` [N]: each frame's keyframe id, whose ``keyframes`` entry gives its segment. Where the solver
    fails, ``traj`` unchanged and a line to ``warn``."""
    depths = np.asarray([k.median_depth for k in keyframes.values()], np.float64)
    depths = depths[np.isfinite(depths) & (depths > 0)]
    if not cfg.enabled or not len(depths) or len(traj.poses) < cfg.min_chain:
        return traj
    segments = np.array([keyframes[int(k)].segment if int(k) in keyframes else -1 for k in frame_kf], np.int64)
    fixed = np.isin(np.asarray(traj.frame_indices), [k.frame_index for k in keyframes.values()])
    poses = smooth_poses(traj.timestamps, traj.poses, segments, float(np.median(depths)), cfg, fixed)
    if poses is None:
        if warn is not None:
            warn("smoothing: GTSAM's solver failed on the motion prior; the trajectory is as tracked, not smoothed")
        return traj
    return dataclasses.replace(traj, poses=poses, unsmoothed_poses=traj.poses)
