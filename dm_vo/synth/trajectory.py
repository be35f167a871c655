"""Handheld-like camera trajectories: smooth, occasionally fast, with optional pure-rotation and static segments.

A trajectory is two smooth periodic curves, one for the camera centre (inside the scene's free ellipsoid) and one
for the viewing angles (yaw sweeping around the room, pitch and roll small), each driven by its own progress
variable. Per-frame speeds of the progress variables make the segments: both zero = static, translation zero =
pure rotation, a burst = fast motion. A loop trajectory's progress ends exactly one period after it began, so the
camera returns to its starting pose.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dm_vo.synth.scene import Scene


@dataclass
class TrajectoryConfig:
    fps: float = 30.0
    speed: float = 0.3  # mean translation speed, m/s
    turn_rate: float = 20.0  # mean yaw rate, deg/s
    fast_motion: float = 0.1  # fraction of frames inside fast-motion bursts
    fast_factor: float = 3.0  # speed multiplier in a burst
    pure_rotation: bool = False  # include a pure-rotation segment
    static: bool = False  # include a static segment
    loop: bool = False  # end where it started
    pitch_range_deg: float = 15.0
    roll_range_deg: float = 5.0


def look_rotation(yaw: float, pitch: float, roll: float) -> np.ndarray:
    """Camera-to-world rotation (OpenCV axes) looking along ``yaw``/``pitch`` in a z-up world, rolled by ``roll``."""
    f = np.array([np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw), np.sin(pitch)])
    r = np.cross(f, [0.0, 0.0, 1.0])
    r /= np.linalg.norm(r)
    d = np.cross(f, r)
    c, s = np.cos(roll), np.sin(roll)
    r, d = c * r + s * d, -s * r + c * d
    return np.stack([r, d, f], axis=1)


def _fourier(rng: np.random.Generator, n_terms: int, decay: float = 1.3):
    """A random smooth 1-periodic function of zero mean, max about 1."""
    k = np.arange(1, n_terms + 1)
    amp = rng.normal(size=n_terms) / k**decay
    ph = rng.uniform(0, 2 * np.pi, size=n_terms)
    scale = 1.0 / max(np.sum(np.abs(amp)), 1e-9)

    def f(u: np.ndarray) -> np.ndarray:
        return scale * np.sum(amp[None, :] * np.sin(2 * np.pi * k[None, :] * np.asarray(u)[:, None] + ph[None, :]), axis=1)

    return f


def _segments(rng: np.random.Generator, n: int, cfg: TrajectoryConfig) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame speed multipliers for translation and rotation progress."""
    vt = np.ones(n)
    vr = np.ones(n)
    # smooth speed variation
    t = np.arange(n) / max(n, 1)
    vt *= 1.0 + 0.4 * _fourier(rng, 4)(t)
    vr *= 1.0 + 0.4 * _fourier(rng, 4)(t)
    if cfg.fast_motion > 0 and n >= 20:
        n_fast = int(round(cfg.fast_motion * n))
        while n_fast > 0:
            L = int(min(n_fast, rng.integers(4, 12)))
            s = int(rng.integers(0, n - L))
            ramp = np.sin(np.linspace(0, np.pi, L)) * (cfg.fast_factor - 1.0) + 1.0
            vt[s:s + L] *= ramp
            vr[s:s + L] *= ramp
            n_fast -= L
    # pure rotation in the first half, static in the second, so the two never overlap
    if cfg.pure_rotation and n >= 20:
        L = max(5, n // 6)
        s = int(rng.integers(n // 10, max(n // 10 + 1, n // 2 - L)))
        vt[s:s + L] = 0.0
        vr[s:s + L] *= 1.5
    if cfg.static and n >= 20:
        L = max(4, n // 10)
        s = int(rng.integers(n // 2, max(n // 2 + 1, n - L - n // 10)))
        vt[s:s + L] = 0.0
        vr[s:s + L] = 0.0
    return vt, vr


def make_trajectory(rng: np.random.Generator, scene: Scene, n_frames: int, cfg: TrajectoryConfig | None = None) -> np.ndarray:
    """Camera-to-world poses [n_frames, 4, 4] for a handheld-like scan of ``scene``."""
    cfg = cfg or TrajectoryConfig()
    n = int(n_frames)
    if n <= 0:
        return np.zeros((0, 4, 4))
    fx, fy, fz = (_fourier(rng, 5) for _ in range(3))
    fyaw, fpitch, froll = _fourier(rng, 4), _fourier(rng, 5), _fourier(rng, 6)
    vt, vr = _segments(rng, n, cfg)
    # path length of the position curve per unit progress (numerically), to convert m/s into progress per frame
    uu = np.linspace(0, 1, 2001)
    P = np.stack([fx(uu) * scene.free_radius[0], fy(uu) * scene.free_radius[1], fz(uu) * scene.free_radius[2]], 1)
    path_len = float(np.sum(np.linalg.norm(np.diff(P, axis=0), axis=1)))
    dt = 1.0 / cfg.fps
    du_t = vt * cfg.speed * dt / max(path_len, 1e-6)
    yaw_dir = 1.0 if rng.random() < 0.5 else -1.0
    dyaw = vr * np.radians(cfg.turn_rate) * dt * yaw_dir
    if cfg.loop and n > 1:
        # the progress of every curve covers exactly one period between the first and the last frame
        du_t = du_t / du_t[1:].sum()
        dyaw = dyaw / np.abs(dyaw[1:]).sum() * 2 * np.pi * yaw_dir
    u_t = rng.uniform(0, 1) + np.concatenate([[0.0], np.cumsum(du_t[1:])])
    yaw = rng.uniform(-np.pi, np.pi) + np.concatenate([[0.0], np.cumsum(dyaw[1:])])
    # orientation wobble follows rotation progress, in periods of a full yaw turn
    u_r = rng.uniform(0, 1) + (yaw - yaw[0]) * yaw_dir / (2 * np.pi)
    pos = scene.free_center[None, :] + np.stack(
        [fx(u_t) * scene.free_radius[0], fy(u_t) * scene.free_radius[1], fz(u_t) * scene.free_radius[2]], 1)
    # yaw also wanders back and forth around its sweep
    yaw = yaw + 0.5 * fyaw(u_r)
    pitch = np.radians(-8.0 + cfg.pitch_range_deg * fpitch(u_r))
    roll = np.radians(cfg.roll_range_deg * froll(u_r))
    poses = np.repeat(np.eye(4)[None], n, axis=0)
    for i in range(n):
        poses[i, :3, :3] = look_rotation(yaw[i], pitch[i], roll[i])
        poses[i, :3, 3] = pos[i]
    return poses
