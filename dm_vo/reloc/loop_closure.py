"""Loop-closure detection for the VO frontend: the relocalization machinery applied to the keyframe stream.

For every new keyframe, ``RetrievalLoopDetector.propose`` retrieves similar OLD keyframes (``retrieval``,
skipping the most recent ones, which VO already connects), matches them with the VO matcher, lifts the old
keyframe's matched pixels to 3-D (``keyframe_geometry``: its depth, or the sparse triangulated depth the frontend
registered with ``add_points``; failing that the new keyframe's depth is used the other way round), and passes
the PnP gate of ``verify``. A verified pair becomes a ``dm_vo.types.LoopConstraint`` with the relative pose
between the two keyframes, for a robust factor in the graph.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import cv2
import numpy as np

from dm_vo.config_merge import FRACTION, NON_NEGATIVE, POSITIVE, at_least, between, merge_config
from dm_vo.geometry.transforms import invert_pose, make_pose
from dm_vo.matchers.base import Matcher
from dm_vo.reloc.descriptor import global_descriptor, is_blank
from dm_vo.reloc.keyframe_geometry import KeyframeGeometry, LiftConfig
from dm_vo.reloc.retrieval import KeyframeIndex
from dm_vo.reloc.verify import PnPGate, pnp_gate
from dm_vo.types import Frame, LoopConstraint


@dataclass
class LoopConfig:
    """Loop-closure settings. Stricter than relocalization: a false loop bends the whole trajectory."""

    skip_recent: int = 10  # never propose against the last N keyframes (VO already links them)
    top_k: int = 3  # old keyframes verified per new keyframe
    min_score: float = 0.0  # descriptor cosine similarity a candidate needs
    min_inliers: int = 40
    min_inlier_ratio: float = 0.3
    ransac_px: float = 3.0  # at 640 px width
    ransac_iters: int = 2000
    max_reproj_rms_px: float = 2.0  # at 640 px width
    max_proposals: int = 1  # constraints returned per keyframe (best first)
    sigma_rot: float = 0.01  # rad, at min_inliers inliers; shrinks as 1/sqrt(inliers)
    sigma_trans: float = 0.03  # map units, idem
    depth_max_width: int = 320  # stored depth is downsampled (nearest) to at most this width, float16
    min_texture_std: float = 3.0

    RANGES: ClassVar[dict] = {  # checked by dm_vo.config_merge.merge_config
        "skip_recent": NON_NEGATIVE, "top_k": at_least(1), "min_score": between(-1, 1), "min_inliers": at_least(4),
        "min_inlier_ratio": FRACTION, "ransac_px": POSITIVE, "ransac_iters": at_least(1),
        "max_reproj_rms_px": POSITIVE, "max_proposals": at_least(1), "sigma_rot": POSITIVE,
        "sigma_trans": POSITIVE, "depth_max_width": at_least(1), "min_texture_std": NON_NEGATIVE,
    }

    @classmethod
    def from_mapping(cls, values: dict | None, where: str = "config") -> "LoopConfig":
        return merge_config(cls(), dict(values or {}), where, "loop-closure option")

    def pnp_gate(self) -> PnPGate:
        return PnPGate(self.min_inliers, self.min_inlier_ratio, self.ransac_px, self.ransac_iters,
                       self.max_reproj_rms_px)


@dataclass
class _Entry:
    feats: Any
    geo: KeyframeGeometry  # pose = identity: 3-D is lifted in the keyframe's own camera frame


class RetrievalLoopDetector:
    """Keeps descriptors, matcher features and depth of past keyframes; proposes loop constraints that retrieval
    found and the PnP gate verified (the ``loop_detector`` a ``dm_vo.frontend.Frontend`` takes)."""

    def __init__(self, matcher: Matcher, config: LoopConfig | None = None):
        self.matcher = matcher
        self.cfg = config or LoopConfig()
        self.index = KeyframeIndex()
        self._entries: dict[int, _Entry] = {}
        self._order: list[int] = []
        self._lift_cfg = LiftConfig()
        self._gate = self.cfg.pnp_gate()
        self.stats = {"queries": 0, "candidates": 0, "verified": 0}

    def __len__(self) -> int:
        return len(self._order)

    def add_points(self, kf_id: int, uv: np.ndarray, depth: np.ndarray) -> None:
        """Register sparse depth (pixels ``uv`` [P,2], depth along z [P]) for a monocular keyframe already seen by
        ``propose``; points accumulate (call again after each triangulation)."""
        e = self._entries.get(int(kf_id))
        if e is None:
            raise KeyError(f"keyframe {kf_id} is unknown to the loop detector; call propose() for it first")
        uv = np.asarray(uv, np.float64).reshape(-1, 2)
        depth = np.asarray(depth, np.float64).reshape(-1)
        keep = np.isfinite(depth) & (depth > 0)
        g = e.geo
        g.point_uv = uv[keep] if g.point_uv is None else np.concatenate([g.point_uv, uv[keep]])
        g.point_depth = depth[keep] if g.point_depth is None else np.concatenate([g.point_depth, depth[keep]])
        g._tree = None

    def propose(self, kf_id: int, frame: Frame, feats: Any = None,
                points: tuple[np.ndarray, np.ndarray] | None = None,
                descriptor: np.ndarray | None = None) -> list[LoopConstraint]:
        """Loop constraints between old keyframes and the new keyframe ``kf_id`` (best first), then remember it.

        ``feats``: the matcher's features of ``frame.image`` if the caller has them (else they are extracted).
        ``points``: sparse depth ``(uv [P,2], depth [P])`` of a monocular keyframe (same as ``add_points``).
        ``descriptor``: its ``global_descriptor`` if the caller has it (the VO frontend's retrieval index does).
        Each constraint has ``kf_i`` = the old keyframe, ``kf_j`` = ``kf_id`` and ``pose_j = pose_i @ T_ij``.
        """
        cfg = self.cfg
        if feats is None:
            feats = self.matcher.extract(frame.image)
        desc = global_descriptor(frame.image) if descriptor is None else descriptor
        entry = _Entry(feats, KeyframeGeometry(int(kf_id), np.eye(4), frame.intrinsics, self._small_depth(frame.depth)))
        self._entries[int(kf_id)] = entry  # not yet in the index: it cannot retrieve itself
        if points is not None:
            self.add_points(kf_id, *points)
        out: list[LoopConstraint] = []
        if len(self._order) > cfg.skip_recent and not is_blank(frame.image, cfg.min_texture_std):
            self.stats["queries"] += 1
            recent = set(self._order[-cfg.skip_recent:]) if cfg.skip_recent > 0 else set()
            found = self.index.search(desc, cfg.top_k, lambda c: self._verify(c.keyframe_id, int(kf_id), entry),
                                      exclude=recent, min_score=cfg.min_score)
            self.stats["candidates"] += len(found)
            out = sorted((c for _, c in found if c is not None), key=lambda c: -c.inliers)
            out = out[: cfg.max_proposals]
            self.stats["verified"] += len(out)
        self._order.append(int(kf_id))
        self.index.add(int(kf_id), desc)
        return out

    def _small_depth(self, depth: np.ndarray | None) -> np.ndarray | None:
        if depth is None or not np.any(depth > 0):
            return None
        h, w = depth.shape[:2]
        if w > self.cfg.depth_max_width:
            s = self.cfg.depth_max_width / w
            depth = cv2.resize(depth, (self.cfg.depth_max_width, max(1, round(h * s))), interpolation=cv2.INTER_NEAREST)
        return depth.astype(np.float16)

    def _verify(self, i: int, j: int, ej: _Entry) -> LoopConstraint | None:
        """Old keyframe ``i`` against the new keyframe ``j``: a loop constraint if the PnP gate passes."""
        ei = self._entries[i]
        m = self.matcher.match_features(ei.feats, ej.feats)  # kpts0 in keyframe i, kpts1 in keyframe j
        # 3-D from the old keyframe when it has any, else from the new one (then the PnP gives T_ij directly).
        if ei.geo.has_3d:
            X, valid = ei.geo.lift(m.kpts0, self._lift_cfg)
            uv, K, invert, kf_3d = m.kpts1, ej.geo.intrinsics, True, i
        elif ej.geo.has_3d:
            X, valid = ej.geo.lift(m.kpts1, self._lift_cfg)
            uv, K, invert, kf_3d = m.kpts0, ei.geo.intrinsics, False, j
        else:
            return None
        v = pnp_gate(X[valid], uv[valid], len(m), K, self._gate, kf_3d)
        if not v.ok:
            return None
        T = make_pose(v.pnp.R, v.pnp.t)  # maps the 3-D keyframe's camera into the 2-D keyframe's camera
        T_ij = invert_pose(T) if invert else T
        n = v.pnp.num_inliers
        shrink = float(np.sqrt(self.cfg.min_inliers / n))
        return LoopConstraint(i, j, T_ij, sigma_rot=self.cfg.sigma_rot * shrink, sigma_trans=self.cfg.sigma_trans * shrink,
                              inliers=n)
