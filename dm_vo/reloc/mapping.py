"""Build a relocalization map (``map.db``) from an already-posed frame sequence.

RGB-D frames store their depth; monocular frames get sparse depth by triangulating matches against the previous
keyframes with the known poses (as hloc triangulates against reference poses), so a detector-free matcher works:
the stored points are pixels with depth, not tracks.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Iterable

import numpy as np

from dm_vo.errors import DmVoError
from dm_vo.geometry.depth_grid import depth_on_grid
from dm_vo.geometry.transforms import invert_pose, orthonormalize
from dm_vo.geometry.triangulate import triangulate_pair
from dm_vo.mapdb import MapWriter
from dm_vo.matchers.base import Matcher
from dm_vo.reloc.descriptor import DESCRIPTOR_KIND, global_descriptor
from dm_vo.types import Frame, Intrinsics


@dataclass
class MappingConfig:
    every: int = 1  # keep every N-th posed frame as a keyframe
    triangulate_with: int = 2  # monocular: triangulate each keyframe against this many previous keyframes
    min_parallax_deg: float = 1.0
    max_reproj_px: float = 2.0  # at 640 px width
    min_depth_valid: float = 0.01  # fraction of valid depth pixels below which a depth map counts as absent


def depth_on_colour_grid(depth: np.ndarray, K_depth: Intrinsics, K_colour: Intrinsics) -> np.ndarray:
    """Resample a depth map taken with camera ``K_depth`` (same optical centre and orientation as the colour
    camera, e.g. ScanNet's registered depth) so that its pixels follow ``K_colour`` scaled to the depth size."""
    h, w = depth.shape[:2]
    Kc = K_colour.scaled(w, h) if (K_colour.width, K_colour.height) != (w, h) else K_colour
    return depth_on_grid(depth.astype(np.float32, copy=False), K_depth, Kc, atol=1e-3)


@dataclass
class _MonoKeyframe:
    id: int
    pose: np.ndarray
    intrinsics: Intrinsics
    feats: object


@dataclass
class MapStats:
    keyframes: int = 0
    with_depth: int = 0
    points: int = 0
    skipped_no_pose: int = 0


def build_map(
    frames: Iterable[Frame],
    writer: MapWriter,
    matcher: Matcher,
    cfg: MappingConfig | None = None,
    pose_of: Callable[[Frame], np.ndarray | None] | None = None,
    progress: Callable[[], None] | None = None,
) -> MapStats:
    """Write every ``cfg.every``-th posed frame of ``frames`` as a keyframe of ``writer``.

    ``pose_of(frame)`` gives its camera-to-world pose (default: ``frame.gt_pose``); frames without a pose are
    skipped. Monocular frames (no usable depth) get triangulated sparse points.
    """
    cfg = cfg or MappingConfig()
    pose_of = pose_of or (lambda f: f.gt_pose)
    stats = MapStats()
    recent: list[_MonoKeyframe] = []
    n_posed = 0
    writer.set_meta("descriptor_kind", DESCRIPTOR_KIND)
    writer.set_meta("matcher", getattr(matcher, "name", type(matcher).__name__))
    for frame in frames:
        if progress:
            progress()
        pose = pose_of(frame)
        if pose is None or not np.all(np.isfinite(pose)):
            stats.skipped_no_pose += 1
            continue
        n_posed += 1
        if (n_posed - 1) % max(1, cfg.every):
            continue
        pose = orthonormalize(pose)
        depth = frame.depth
        if depth is not None and float(np.mean(depth > 0)) < cfg.min_depth_valid:
            depth = None
        if depth is not None and isinstance(frame.meta.get("depth_intrinsics"), Intrinsics):
            depth = depth_on_colour_grid(depth, frame.meta["depth_intrinsics"], frame.intrinsics)
        kf_id = stats.keyframes
        writer.add_keyframe(
            kf_id, frame.timestamp, pose, frame.intrinsics, frame.image, depth, global_descriptor(frame.image),
            frame.name,
        )
        stats.keyframes += 1
        if depth is not None:
            stats.with_depth += 1
            continue
        kf = _MonoKeyframe(kf_id, pose, frame.intrinsics, matcher.extract(frame.image))
        for other in recent[-cfg.triangulate_with:]:
            m = matcher.match_features(other.feats, kf.feats)
            thr = cfg.max_reproj_px * frame.intrinsics.width / 640.0
            X, ok = triangulate_pair(
                m.kpts0, m.kpts1, other.pose, kf.pose, other.intrinsics, kf.intrinsics, cfg.min_parallax_deg, thr
            )
            if not np.any(ok):
                continue
            for k, uv in ((other, m.kpts0), (kf, m.kpts1)):
                Tcw = invert_pose(k.pose)
                z = (X[ok] @ Tcw[:3, :3].T + Tcw[:3, 3])[:, 2]
                writer.add_points(k.id, uv[ok], z)
                stats.points += int(ok.sum())
        recent = (recent + [kf])[-cfg.triangulate_with:]
    writer.set_meta("keyframes", stats.keyframes)
    writer.set_meta("map_kind", "rgbd" if stats.with_depth == stats.keyframes and stats.keyframes else
                    ("mono" if stats.with_depth == 0 else "mixed"))
    if stats.keyframes == 0:
        raise DmVoError("source: no frame has a pose, so the map would be empty; use a sequence with ground truth (--poses gt) or pass a trajectory file")
    return stats
