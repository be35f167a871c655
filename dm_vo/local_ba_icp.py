"""Depth ICP for the local bundle adjustment (RGB-D runs, ``LocalBAConfig.icp``): a point-to-plane ICP between the
depth images of keyframe pairs (``dm_vo.geometry.icp``), kept only where it can be trusted, as between factors of
the window solve; and the ICP of a tracking frame against its keyframe (``dm_vo.tracking.local_map``)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from dm_vo.geometry.icp import DepthCloud, ICPConfig, align
from dm_vo.geometry.transforms import invert_pose, rotation_angle_deg
from dm_vo.local_ba_config import LocalBAConfig
from dm_vo.types import Intrinsics

IcpResult = tuple[np.ndarray, np.ndarray]  # (T_ab, 6x6 information)


class KeyframeICP:
    """Per keyframe its depth cloud (built on first use), per keyframe pair its ICP (computed once); ``depth`` and
    ``intrinsics`` are the bundle adjustment's own per-keyframe dicts (shared, not copied)."""

    def __init__(self, cfg: LocalBAConfig, depth_range: tuple[float, float], depth: dict[int, np.ndarray],
                 intrinsics: dict[int, Intrinsics]):
        self.cfg, self.depth_range, self._depth, self._intr = cfg, depth_range, depth, intrinsics
        self._icp_cfg = ICPConfig(effective_points=cfg.icp_effective_points, max_condition=cfg.icp_max_condition)
        # A tracking frame aligns fewer of its points: one ICP per frame, not per keyframe pair
        self._track_icp_cfg = replace(self._icp_cfg, max_points=cfg.track_icp_max_points, levels=cfg.track_icp_levels)
        self._clouds: dict[int, DepthCloud] = {}
        self._pairs: dict[tuple[int, int], IcpResult | None] = {}
        self.used = 0  # keyframe-pair ICPs trusted so far

    def prune(self, keep: set[int]) -> None:
        """Forget the clouds and pair results of keyframes outside ``keep``."""
        for k in [k for k in self._clouds if k not in keep]:
            del self._clouds[k]
        self._pairs = {ab: r for ab, r in self._pairs.items() if ab[0] in keep and ab[1] in keep}

    def factors(self, pairs: list[tuple[int, int]], poses: dict[int, np.ndarray], opt: set[int], fixed: set[int]
                ) -> list[tuple[int, int, np.ndarray, np.ndarray]]:
        """(a, b, T_ab, information) of every keyframe pair in ``pairs`` that touches an optimised keyframe, computed
        once per pair from the poses of the first solve that needs it; untrusted pairs are left out."""
        out = []
        for a, b in sorted(set(pairs)):
            if not ({a, b} <= opt | fixed and {a, b} & opt):
                continue
            if (a, b) not in self._pairs:
                r = self._trusted(self._cloud(a), self._cloud(b), invert_pose(poses[a]) @ poses[b])
                self.used += int(r is not None)
                self._pairs[(a, b)] = r
            r = self._pairs[(a, b)]
            if r is not None:
                out.append((a, b, r[0], r[1]))
        return out

    def to_keyframe(self, kf_id: int, depth: np.ndarray, intr: Intrinsics, T_kc: np.ndarray) -> IcpResult | None:
        """The ICP of a tracking frame's ``depth`` in keyframe ``kf_id`` from ``T_kc``: (camera-to-keyframe pose,
        information), or None as for a keyframe pair."""
        ca = self._cloud(int(kf_id))
        if ca is None or not ca.levels:
            return None
        cb = DepthCloud(depth, intr, self._track_icp_cfg, self.depth_range, grid=False)
        return self._trusted(ca, cb, T_kc, (self.cfg.track_icp_iterations,))

    def _cloud(self, k: int) -> DepthCloud | None:
        if k not in self._clouds and k in self._depth:
            self._clouds[k] = DepthCloud(self._depth[k], self._intr[k], self._icp_cfg, self.depth_range)
        return self._clouds.get(k)

    def _trusted(self, ca: DepthCloud | None, cb: DepthCloud | None, T0: np.ndarray,
                 iterations: tuple[int, ...] | None = None) -> IcpResult | None:
        """ICP of cloud b in a from ``T0``, or None where it cannot be trusted (no depth, too few points associated,
        or a correction beyond what the matches' pose can be off by)."""
        cfg = self.cfg
        if ca is None or cb is None or not ca.levels or not cb.levels:
            return None
        r = align(ca, cb, T0, iterations)
        if (r.inlier_fraction < cfg.icp_min_inlier_fraction or not np.any(r.information)
                or not np.all(np.isfinite(r.information))):
            return None
        d = invert_pose(T0) @ r.T_ab
        too_far = np.linalg.norm(d[:3, 3]) > cfg.icp_max_correction_m
        if too_far or rotation_angle_deg(d[:3, :3]) > cfg.icp_max_correction_deg:
            return None
        return r.T_ab, r.information
