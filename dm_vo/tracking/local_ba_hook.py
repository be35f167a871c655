"""The frontend's hook into local bundle adjustment (``dm_vo.local_ba``): every keyframe and keyframe edge is
fed to ``LocalBA``; after each new keyframe the window is solved and its relative poses become (replace) BA
edges of the pose graph, and sparse keyframes take the refined landmarks. With ``track_local_map`` the tracking
frames between keyframes take their pose from the latest window's landmarks (``dm_vo.tracking.local_map``)."""

from __future__ import annotations

from collections import deque
from dataclasses import replace
from typing import Callable, Iterable

import numpy as np
from scipy.spatial import cKDTree

from dm_vo.geometry.pnp import PnPConfig
from dm_vo.geometry.rolling_shutter import is_rolling
from dm_vo.geometry.scale import SparseDepth, backproject
from dm_vo.geometry.two_view import normalize_points
from dm_vo.graph import PoseGraph, sigmas_from_inliers
from dm_vo.local_ba import LocalBA, LocalBAConfig
from dm_vo.tracking.config import FrontendConfig
from dm_vo.tracking.gate import sharpness
from dm_vo.tracking.keyframes import Keyframe, structure_depth
from dm_vo.tracking.local_map import LocalMap, LocalMapTrackingConfig, PosePrior, track
from dm_vo.tracking.relative_pose import Relative
from dm_vo.tracking.timing import Timings
from dm_vo.types import Frame


class LocalBAHook:
    """``add_keyframe`` / ``add_edge`` as the graph grows, ``refine`` after each new keyframe."""

    def __init__(self, cfg: LocalBAConfig, frontend: FrontendConfig, graph: PoseGraph, focal: Callable[[], float],
                 stats: dict[str, int], timings: Timings, monocular: bool | None = None, rgbd: bool | None = None):
        self.ba = LocalBA(cfg, (frontend.depth_min, frontend.depth_max))
        self._ba_cfg = cfg
        self.on_in_mono = cfg.monocular if monocular is None else monocular  # BA in monocular runs
        self.on_in_rgbd = cfg.rgbd if rgbd is None else rgbd  # BA in RGB-D runs
        self.cfg = frontend
        self.graph = graph
        self.focal = focal
        self.stats = stats
        self.timings = timings
        self.active = False
        self.set_mode(None)
        self.local_map = LocalMap(cfg.track_assoc_px) if cfg.track_local_map else None
        self.track_cfg = LocalMapTrackingConfig(cfg.track_min_landmarks, cfg.track_assoc_px, cfg.track_reproj_px,
                                                cfg.track_sigma_px, cfg.track_kernel_k, cfg.track_max_iters,
                                                cfg.track_icp_chi2)
        self._blur = BlurSigma(cfg.blur_sigma_power, cfg.blur_sigma_max)
        stats.setdefault("local_map_tracked", 0)
        stats.setdefault("blurred_keyframes", 0)
        stats.setdefault("icp_factors", 0)  # depth-ICP factors over all window solves, and those the solve agreed with
        stats.setdefault("icp_consistent", 0)
        stats.setdefault("icp_track_tried", 0)  # tracking frames with a trusted depth ICP against their keyframe ...
        stats.setdefault("icp_track_fused", 0)  # ... and those it agreed with the landmarks on

    def set_mode(self, mono: bool | None) -> None:
        """The run's mode (None: not known yet): active when enabled, or in a monocular / RGB-D run with the config's
        ``local_ba.monocular`` / ``local_ba.rgbd`` (the frontend turns both off for a matcher whose keypoints change
        per pair)."""
        self.mono = bool(mono)
        base = self._ba_cfg
        self.ba.cfg = replace(base, window=base.mono_window) if self.mono and base.mono_window else base
        by_mode = self.on_in_mono if self.mono else (self.on_in_rgbd and mono is not None)
        self.active = self.ba.cfg.enabled or by_mode
        if self.active:
            self.timings.setdefault("local_ba", 0.0)
        else:
            self.timings.pop("local_ba", None)

    def add_keyframe(self, kf: Keyframe) -> None:
        if not self.active:
            return
        # RGB-D only: in monocular runs (landmarks from triangulation) it raised the error (docs/vo.md)
        scale = self._blur.sigma_scale(kf.frame.image) if not self.mono else 1.0
        self.stats["blurred_keyframes"] += int(scale > 1.0)
        frame = kf.frame
        self.ba.add_keyframe(kf.id, frame.intrinsics, kf.depth, scale, velocity=lambda: frame.velocity,
                             structure=lambda: kf.sparse)

    def add_edge(self, i: int, j: int, rel: Relative) -> None:
        """The edge's geometric inliers: PnP's, plus the essential matrix's (monocular PnP only sees matches that
        already have triangulated depth, the new points would never enter a track)."""
        if not self.active:
            return
        use = rel.inliers.copy()
        if rel.two_view.ok and len(rel.two_view.inliers) == len(use):
            use |= rel.two_view.inliers
        self.ba.add_pair(i, j, rel.matches.kpts0[use], rel.matches.kpts1[use])

    def refine(self, cached: Iterable[Keyframe]) -> dict[int, float]:
        """Local BA over the newest keyframes; its relative poses of consecutive keyframes become (replace) BA edges
        of the pose graph, so the window's poses, and the tracking frames attached to them, move with it.
        ``cached``: the keyframes tracking uses, whose sparse structure takes the refined landmarks. Returns the
        depth ratio (refined / old) of each keyframe whose structure was replaced: the frames tracked against it
        were posed in the old scale."""
        rescaled: dict[int, float] = {}
        if not self.active:
            return rescaled
        ba = self.ba
        with self.timings.timed("local_ba"):
            res = ba.optimize({k: self.graph.pose(k) for k in ba.keyframes() if k in self.graph})
            if res is None:
                return rescaled
            scale = ba.cfg.mono_edge_sigma_scale if self.mono else ba.cfg.edge_sigma_scale
            edges = []
            for i, j, T, shared, md in res.edges:
                s_rot, s_t = sigmas_from_inliers(shared, res.rms_after_px, self.focal(), md, self.graph.config)
                icp = res.icp_information.get((i, j))  # the pair's depth ICP, where the solve agreed with it
                s = scale * (ba.cfg.icp_edge_sigma_scale if icp is not None else 1.0)
                edges.append((i, j, T, s * s_rot, s * s_t, icp))
            self.stats["icp_factors"] += res.stats["icp_factors"]
            self.stats["icp_consistent"] += res.stats["icp_consistent"]
            self.graph.set_local_ba_edges(edges)
            self.stats["local_ba_runs"] += 1
            if self.local_map is not None:
                self.local_map.update({**res.fixed_poses, **res.poses}, res.landmarks, res.obs_image,
                                      res.obs_landmark, res.obs_uv)
            # Keyframes with sparse (triangulated) structure track and triangulate with the refined landmarks
            # from now on: otherwise their two-view points would carry the pre-BA scale into the next keyframes.
            for kf in cached:
                if kf.depth is None and kf.sparse is not None and kf.id in res.poses:
                    uv, z = res.points_in(kf.id)
                    if len(z) >= self.cfg.min_structure_points:
                        kf.sparse, ratio = merge_sparse(kf.sparse, uv, z, self.cfg.assoc_radius_px)
                        kf.median_depth = float(np.median(kf.sparse.z))
                        if ba.cfg.rescale_frames:
                            rescaled[kf.id] = ratio
        return rescaled

    def track(self, kf: Keyframe, frame: Frame, rel: Relative, pnp: PnPConfig | None = None) -> Relative:
        """A tracking frame's pose against the latest window's landmarks that ``kf`` observes (its other matches
        keep the keyframe's own structure, ``track_with_structure``), fused with the frame's depth ICP against
        ``kf`` where the two agree; ``rel`` itself when ``kf`` was not in the window, the frame was rolling-shutter
        rectified, too few matches have a landmark, or the solve fails."""
        lm = self.local_map
        if lm is None or kf.id not in lm or is_rolling(frame.intrinsics, frame.velocity):
            # A rolling-shutter frame keeps its own rectified pose against the keyframe's depth: against the
            # window's (rectified) landmarks, with its keypoints rectified too, TUM fr1 xyz went 6.4 -> 8.4 mm.
            return rel
        with self.timings.timed("geometry"):
            m = rel.matches
            X = lm.points(kf.id, m.kpts0)
            if np.count_nonzero(np.isfinite(X[:, 0])) < self.track_cfg.min_landmarks:
                return rel
            if self.ba.cfg.track_with_structure:
                miss = np.flatnonzero(~np.isfinite(X[:, 0]))
                z = structure_depth(kf, m.kpts0[miss], self.cfg)
                known = miss[z > 0]
                X[known] = backproject(normalize_points(m.kpts0[known], kf.frame.intrinsics), z[z > 0])
        cfg = self.ba.cfg
        with_icp = not self.mono and cfg.icp and cfg.track_icp and frame.depth is not None
        prior = (lambda T_kc: self._icp_prior(kf, frame, T_kc)) if with_icp else None
        with self.timings.timed("geometry"):
            r = track(X, m.kpts1, frame.intrinsics, self.track_cfg, rel.T_kc, pnp, prior)
        if not r.ok:
            return rel
        self.stats["local_map_tracked"] += 1
        self.stats["icp_track_fused"] += int(r.fused)
        return replace(rel, T_kc=r.T_kc, rms_px=r.rms_px)

    def _icp_prior(self, kf: Keyframe, frame: Frame, T_kc: np.ndarray) -> PosePrior | None:
        """The frame's depth ICP against its keyframe from ``T_kc``, None where it is not trusted."""
        with self.timings.timed("tracking_icp", inside="geometry"):
            r = self.ba.icp_to_keyframe(kf.id, frame.depth, frame.intrinsics, T_kc)
        if r is None:
            return None
        self.stats["icp_track_tried"] += 1
        return PosePrior(*r)


class BlurSigma:
    """Projection-sigma factor of a keyframe from its sharpness against the recent keyframes' median: a blurred
    image places its keypoints less well (along the motion), so its observations pull less in the window."""

    def __init__(self, power: float, max_scale: float, history: int = 30):
        self.power, self.max_scale = power, max_scale
        self._recent: deque[float] = deque(maxlen=history)

    def sigma_scale(self, image: np.ndarray) -> float:
        if self.power <= 0:
            return 1.0
        s = sharpness(image)
        self._recent.append(s)
        med = float(np.median(self._recent))
        return float(np.clip((med / max(s, 1e-12)) ** self.power, 1.0, self.max_scale))


def merge_sparse(old: SparseDepth, uv: np.ndarray, z: np.ndarray, radius: float) -> tuple[SparseDepth, float]:
    """Refined points (``uv``, ``z``) replace a keyframe's sparse depth where they exist; its other points are kept,
    rescaled by the median refined / old depth ratio of the points both have (one scale in the keyframe).
    Returns the merged depth and that ratio."""
    old_z = old.lookup(uv, radius)
    both = old_z > 0
    ratio = float(np.median(z[both] / old_z[both])) if both.sum() >= 5 else 1.0
    far = np.ones(len(old), bool)
    if len(old) and len(uv):
        d, _ = cKDTree(uv).query(old.uv, k=1, distance_upper_bound=radius)
        far = ~np.isfinite(d)
    return SparseDepth(np.vstack((uv, old.uv[far])), np.concatenate((z, ratio * old.z[far]))), ratio
