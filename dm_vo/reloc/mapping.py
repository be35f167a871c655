"""Build a relocalization map (``map.db``) from an already-posed frame sequence.

RGB-D frames store their depth; monocular frames get sparse depth by triangulating matches against the previous
keyframes with the known poses (as hloc triangulates against reference poses), so a detector-free matcher works:
the stored points are pixels with depth, not tracks.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Iterable

import cv2
import numpy as np

from dm_vo.errors import DmVoError
from dm_vo.mapdb import MapWriter
from dm_vo.matchers.base import Matcher
from dm_vo.reloc.descriptor import DESCRIPTOR_KIND, global_descriptor
from dm_vo.transforms import invert_pose
from dm_vo.types import Frame, Intrinsics


@dataclass
class MappingConfig:
    every: int = 1  # keep every N-th posed frame as a keyframe
    triangulate_with: int = 2  # monocular: triangulate each keyframe against this many previous keyframes
    min_parallax_deg: float = 1.0
    max_reproj_px: float = 2.0  # at 640 px width
    min_depth_valid: float = 0.01  # fraction of valid depth pixels below which a depth map counts as absent


def orthonormalize(T: np.ndarray) -> np.ndarray:
    """Nearest proper rotation (SVD) for the 3x3 block: datasets store slightly non-orthonormal matrices."""
    T = np.array(T, dtype=np.float64)
    U, _, Vt = np.linalg.svd(T[:3, :3])
    R = U @ Vt
    if np.linalg.det(R) < 0:
        U[:, -1] *= -1
        R = U @ Vt
    T[:3, :3] = R
    T[3] = [0, 0, 0, 1]
    return T


def depth_on_colour_grid(depth: np.ndarray, K_depth: Intrinsics, K_colour: Intrinsics) -> np.ndarray:
    """Resample a depth map taken with camera ``K_depth`` (same optical centre and orientation as the colour
    camera, e.g. ScanNet's registered depth) so that its pixels follow ``K_colour`` scaled to the depth size."""
    h, w = depth.shape[:2]
    Kc = K_colour.scaled(w, h) if (K_colour.width, K_colour.height) != (w, h) else K_colour
    Kd = K_depth.scaled(w, h) if (K_depth.width, K_depth.height) != (w, h) else K_depth
    if np.allclose([Kc.fx, Kc.fy, Kc.cx, Kc.cy], [Kd.fx, Kd.fy, Kd.cx, Kd.cy], atol=1e-3):
        return depth
    uu, vv = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    map_x = (uu - Kc.cx) / Kc.fx * Kd.fx + Kd.cx
    map_y = (vv - Kc.cy) / Kc.fy * Kd.fy + Kd.cy
    return cv2.remap(depth.astype(np.float32), map_x, map_y, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def _normalized(uv: np.ndarray, K: Intrinsics) -> np.ndarray:
    pts = np.asarray(uv, np.float64).reshape(-1, 1, 2)
    dist = None if K.dist is None else np.asarray(K.dist)
    return cv2.undistortPoints(pts, K.K, dist).reshape(-1, 2)


def triangulate_pair(
    uv_a: np.ndarray, uv_b: np.ndarray, T_wa: np.ndarray, T_wb: np.ndarray, K_a: Intrinsics, K_b: Intrinsics,
    min_parallax_deg: float, max_reproj_px: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Triangulate matched pixels of two posed cameras (camera-to-world ``T_wa``, ``T_wb``).

    Returns world points [N,3] and a mask of the trustworthy ones (in front of both cameras, reprojection
    error below ``max_reproj_px`` in both images, rays at least ``min_parallax_deg`` apart).
    """
    if len(uv_a) == 0:
        return np.zeros((0, 3)), np.zeros(0, bool)
    na, nb = _normalized(uv_a, K_a), _normalized(uv_b, K_b)
    T_aw, T_bw = invert_pose(T_wa), invert_pose(T_wb)
    Xh = cv2.triangulatePoints(T_aw[:3], T_bw[:3], na.T, nb.T)
    with np.errstate(divide="ignore", invalid="ignore"):
        X = (Xh[:3] / Xh[3]).T
    ok = np.all(np.isfinite(X), axis=1)
    X = np.where(ok[:, None], X, 0.0)
    Xa = X @ T_aw[:3, :3].T + T_aw[:3, 3]
    Xb = X @ T_bw[:3, :3].T + T_bw[:3, 3]
    ok &= (Xa[:, 2] > 1e-6) & (Xb[:, 2] > 1e-6)
    with np.errstate(divide="ignore", invalid="ignore"):
        ea = np.linalg.norm(Xa[:, :2] / Xa[:, 2:3] - na, axis=1) * K_a.fx
        eb = np.linalg.norm(Xb[:, :2] / Xb[:, 2:3] - nb, axis=1) * K_b.fx
    ok &= (ea < max_reproj_px) & (eb < max_reproj_px)
    ra = X - T_wa[:3, 3]
    rb = X - T_wb[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        cosang = np.sum(ra * rb, 1) / (np.linalg.norm(ra, axis=1) * np.linalg.norm(rb, axis=1))
    ok &= np.degrees(np.arccos(np.clip(np.nan_to_num(cosang, nan=1.0), -1, 1))) >= min_parallax_deg
    return X, ok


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
