"""The synthetic sequence generator: scene + trajectory + renderer + camera effects -> ``Frame`` objects.

Python API::

    from dm_vo.synth import generate_sequence, make_sequence
    frames = generate_sequence(60, size=(320, 240), seed=3)      # list of Frame (image, depth, gt_pose, intrinsics)
    seq = make_sequence(300, size=(640, 480), seed=3, loop=True)  # lazy: seq.intrinsics, seq.poses, iter(seq)

Options (keywords of both functions) are the fields of ``SynthConfig``, ``TrajectoryConfig`` and
``PhotometricConfig``, e.g. ``fps``, ``speed``, ``pure_rotation``, ``static``, ``loop``, ``noise_sigma``,
``motion_blur``, ``exposure``, ``jpeg_quality``, ``n_objects``, ``textures``, ``keep_surface``;
``clean=True`` turns every photometric effect off. The output is a deterministic function of the seed, the
options and whether the photo collection is present (``textures="procedural"`` removes that dependency).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field, replace
from typing import Iterator

import cv2
import numpy as np

from dm_vo.synth.photometric import PhotometricConfig, apply_sensor, exposure_curve, motion_blur, vignette
from dm_vo.synth.render import Renderer, RenderOutput
from dm_vo.synth.rolling_shutter import RollingShutterRenderer, pose_at
from dm_vo.synth.scene import Scene, make_scene
from dm_vo.synth.trajectory import TrajectoryConfig, make_trajectory
from dm_vo.types import Frame, Intrinsics


@dataclass
class SynthConfig:
    width: int = 640
    height: int = 480
    focal_factor: float = 0.9  # fx = fy = focal_factor * width (0.9: ~58 deg horizontal field of view, as ScanNet)
    n_objects: int = 10
    textures: str = "auto"  # auto | photos | procedural
    photo_dir: str | None = None  # default: $DMVO_PHOTOS, $DMVO_DATA/photos, ../shared/data/photos
    texture_size: int = 512
    keep_surface: bool = False  # put surface ids / coordinates into Frame.meta (for tests)
    readout_s: float = 0.0  # rolling shutter: rows read over this many seconds, centred on the timestamp (0: global)
    trajectory: TrajectoryConfig = field(default_factory=TrajectoryConfig)
    photometric: PhotometricConfig = field(default_factory=PhotometricConfig)


def make_config(size: tuple[int, int] = (640, 480), **options) -> SynthConfig:
    """A ``SynthConfig`` from flat keyword options (any field of the three config dataclasses)."""
    cfg = SynthConfig(width=int(size[0]), height=int(size[1]))
    traj_fields = {f.name for f in dataclasses.fields(TrajectoryConfig)}
    photo_fields = {f.name for f in dataclasses.fields(PhotometricConfig)}
    top_fields = {f.name for f in dataclasses.fields(SynthConfig)} - {"trajectory", "photometric"}
    if options.pop("clean", False):
        cfg.photometric = PhotometricConfig(exposure=0.0, exposure_steps=0, noise_sigma=0.0, shot_noise=0.0,
                                            motion_blur=0.0, vignetting=0.0, jpeg_quality=None)
    for k, v in options.items():
        if k in top_fields:
            setattr(cfg, k, v)
        elif k in traj_fields:
            setattr(cfg.trajectory, k, v)
        elif k in photo_fields:
            setattr(cfg.photometric, k, v)
        else:
            raise TypeError(f"unknown synth option {k!r}; known: {sorted(top_fields | traj_fields | photo_fields)}")
    if cfg.width < 16 or cfg.height < 16:
        raise ValueError(f"image size {cfg.width}x{cfg.height} is too small (minimum 16x16)")
    return cfg


def make_intrinsics(width: int, height: int, focal_factor: float = 0.9) -> Intrinsics:
    """The synthetic pinhole camera; the principal point is slightly off-centre so conventions get exercised."""
    f = focal_factor * width
    return Intrinsics(f, f, (width - 1) / 2 + 0.01 * width, (height - 1) / 2 - 0.01 * height, width, height)


class SynthSequence:
    """A lazily rendered synthetic sequence. Iterating renders frames in order; ``len()`` is the frame count."""

    def __init__(self, n_frames: int, size: tuple[int, int] = (640, 480), seed: int = 0, **options):
        if int(n_frames) < 1:
            raise ValueError(f"n_frames must be >= 1, got {n_frames}")
        self.config = make_config(size, **options)
        self.seed = int(seed)
        self.n_frames = int(n_frames)
        ss_scene, ss_traj, ss_photo, ss_noise = np.random.SeedSequence(self.seed).spawn(4)
        c = self.config
        self.intrinsics = replace(make_intrinsics(c.width, c.height, c.focal_factor), readout_s=float(c.readout_s))
        self.scene: Scene = make_scene(np.random.default_rng(ss_scene), c.n_objects, c.textures, c.photo_dir,
                                       c.texture_size)
        self.poses = make_trajectory(np.random.default_rng(ss_traj), self.scene, self.n_frames, c.trajectory)
        self.timestamps = np.arange(self.n_frames) / c.trajectory.fps
        self.gains = exposure_curve(np.random.default_rng(ss_photo), self.n_frames, c.photometric)
        self._noise_seed = ss_noise
        self.renderer = Renderer(self.scene, self.intrinsics)
        self._rolling = RollingShutterRenderer(self.scene, self.intrinsics) if c.readout_s > 0 else None
        self._vig = vignette((c.height, c.width), c.photometric.vignetting) if c.photometric.vignetting > 0 else None

    def __len__(self) -> int:
        return self.n_frames

    def render(self, i: int) -> RenderOutput:
        """The clean render (no camera effects) of frame ``i`` (row by row with a rolling shutter)."""
        if self._rolling is not None:
            fps = self.config.trajectory.fps
            return self._rolling.render(lambda s: pose_at(self.poses, i + s * fps))
        return self.renderer.render(self.poses[i])

    def _flow(self, i: int, depth: np.ndarray, step: int = 4) -> np.ndarray:
        """Pixel motion during the shutter of frame ``i``, from the neighbouring poses and this frame's depth.

        Computed on every ``step``-th pixel and upsampled: blur only needs the flow to within a fraction of itself.
        """
        n = self.n_frames
        a, b = max(i - 1, 0), min(i + 1, n - 1)
        H, W = depth.shape
        if a == b:
            return np.zeros((H, W, 2), np.float32)
        K = self.intrinsics
        dirs = self.renderer.dirs[::step, ::step]
        X_c = dirs * depth[::step, ::step, None]
        X_w = X_c @ self.poses[i][:3, :3].T + self.poses[i][:3, 3]
        proj = []
        for j in (a, b):
            T = np.linalg.inv(self.poses[j])
            Y = X_w @ T[:3, :3].T + T[:3, 3]
            z = np.maximum(Y[..., 2], 1e-3)
            proj.append(np.stack([K.fx * Y[..., 0] / z + K.cx, K.fy * Y[..., 1] / z + K.cy], -1))
        scale = self.config.photometric.motion_blur / (b - a)
        small = ((proj[1] - proj[0]) * scale).astype(np.float32)
        return cv2.resize(small, (W, H), interpolation=cv2.INTER_LINEAR)

    def frame(self, i: int) -> Frame:
        """Frame ``i`` with camera effects, exact depth (float32 metres) and the ground-truth pose."""
        out = self.render(i)
        pc = self.config.photometric
        img = out.image
        if pc.motion_blur > 0:
            img = motion_blur(img, self._flow(i, out.depth.astype(np.float64)), pc.blur_samples)
        rng = np.random.default_rng(np.random.SeedSequence(entropy=self._noise_seed.entropy,
                                                           spawn_key=self._noise_seed.spawn_key + (i,)))
        img = apply_sensor(img, float(self.gains[i]), rng, pc, self._vig)
        meta = {"exposure_gain": float(self.gains[i]), "seed": self.seed}
        if self.config.keep_surface:
            meta["surface_id"] = out.surface_id
            meta["st"] = out.st
        return Frame(index=i, timestamp=float(self.timestamps[i]), image=img, intrinsics=self.intrinsics,
                     depth=out.depth, gt_pose=self.poses[i].copy(), name=f"synth-{self.seed}-{i:06d}", meta=meta)

    def __iter__(self) -> Iterator[Frame]:
        for i in range(self.n_frames):
            yield self.frame(i)


def make_sequence(n_frames: int, size: tuple[int, int] = (640, 480), seed: int = 0, **options) -> SynthSequence:
    """A lazy synthetic sequence (see the module docstring for the options)."""
    return SynthSequence(n_frames, size, seed, **options)


def generate_sequence(n_frames: int, size: tuple[int, int] = (640, 480), seed: int = 0, **options) -> list[Frame]:
    """All frames of a synthetic sequence as a list (keep ``n_frames`` x size modest; use ``make_sequence`` else)."""
    return list(make_sequence(n_frames, size, seed, **options))
