"""2D-3D localization of a query image against a map's keyframes.

Detector-free matchers give different keypoints for every image pair, so there are no persistent 2D-3D tracks.
Instead each retrieved keyframe is matched to the query and its matched pixels are lifted to 3-D on the spot:
from the keyframe's depth image (RGB-D maps) or from the keyframe's sparse triangulated points near the matched
pixel (monocular maps). The query pose then follows from ``cv2.solvePnPRansac`` + ``cv2.solvePnPRefineLM``.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
from scipy.spatial import cKDTree

from dm_vo.config_merge import merge_config
from dm_vo.errors import DmVoError
from dm_vo.geometry.pnp import PnPConfig, solve_pnp
from dm_vo.matchers.base import Matcher
from dm_vo.reloc.descriptor import global_descriptor
from dm_vo.reloc.retrieval import Candidate, KeyframeIndex
from dm_vo.transforms import invert_pose, make_pose, rot_to_quat
from dm_vo.types import Intrinsics


@dataclass
class LocalizerConfig:
    """Relocalization settings (defaults; override with a mapping, e.g. from YAML, via ``from_mapping``)."""

    matcher: str = "sift"  # until trained DeepMatcher weights ship
    top_k: int = 5  # keyframes verified by matching
    min_retrieval_score: float = 0.0  # cosine similarity below which a keyframe is not even tried
    min_inliers: int = 25
    min_inlier_ratio: float = 0.15
    ransac_px: float = 4.0  # RANSAC threshold in pixels at 640 px image width (scaled with the query width)
    ransac_iters: int = 3000
    ransac_confidence: float = 0.9999
    max_reproj_rms_px: float = 3.0  # at 640 px width, over the final inliers
    point_radius_px: float = 4.0  # monocular maps: a matched pixel takes the depth of stored points this close
    depth_min: float = 0.05
    depth_max: float = 100.0
    depth_edge_rel: float = 0.05  # reject depth samples whose 3x3 neighbourhood spreads more than this (edges)
    min_texture_std: float = 3.0  # grey-level std below which the query is called blank
    early_accept_inliers: int = 200  # stop verifying further candidates once one has this many inliers
    feature_cache: int = 64  # keyframe features kept in memory

    @classmethod
    def from_mapping(cls, values: dict | None, where: str = "config") -> "LocalizerConfig":
        return merge_config(cls(), dict(values or {}), where, "relocalization option")


@dataclass
class LocalizationResult:
    """Outcome of one query. ``pose`` is camera-to-world in the map frame (None when not localized)."""

    localized: bool
    reason: str
    pose: np.ndarray | None = None
    inliers: int = 0
    inlier_ratio: float = 0.0
    reproj_error_px: float = float("nan")  # RMS over the inliers, in query pixels
    confidence: float = 0.0
    keyframe_id: int | None = None
    matches: int = 0
    candidates: list[Candidate] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    def to_json(self) -> dict:
        d: dict[str, Any] = {
            "localized": self.localized,
            "reason": self.reason,
            "inliers": int(self.inliers),
            "inlier_ratio": round(float(self.inlier_ratio), 4),
            "reproj_error_px": None if not math.isfinite(self.reproj_error_px) else round(float(self.reproj_error_px), 4),
            "confidence": round(float(self.confidence), 4),
            "keyframe_id": self.keyframe_id,
            "matches": int(self.matches),
            "candidates": [{"keyframe_id": c.keyframe_id, "score": round(c.score, 4)} for c in self.candidates],
            "warnings": list(self.warnings),
        }
        if self.pose is not None:
            d["pose"] = [[float(v) for v in row] for row in self.pose]
            d["position"] = [float(v) for v in self.pose[:3, 3]]
            d["quaternion_xyzw"] = [float(v) for v in rot_to_quat(self.pose[:3, :3])]
        else:
            d["pose"] = None
        return d


# ---------------------------------------------------------------------------------------------------------------
# Lifting matched keyframe pixels to 3-D


@dataclass
class KeyframeGeometry:
    """What is needed to lift a keyframe's pixels to 3-D: its pose, camera, and dense depth or sparse points."""

    id: int
    pose: np.ndarray  # 4x4 camera-to-world
    intrinsics: Intrinsics
    depth: np.ndarray | None = None  # float32 metres, registered to the image (any resolution)
    point_uv: np.ndarray | None = None  # [P,2] sparse points (monocular maps)
    point_depth: np.ndarray | None = None  # [P]
    _tree: cKDTree | None = field(default=None, repr=False)

    @property
    def has_3d(self) -> bool:
        return self.depth is not None or (self.point_uv is not None and len(self.point_uv) > 0)

    def lift(self, uv: np.ndarray, cfg: LocalizerConfig) -> tuple[np.ndarray, np.ndarray]:
        """3-D points in the keyframe CAMERA frame for pixels ``uv`` [N,2], and a validity mask [N]."""
        uv = np.asarray(uv, np.float64).reshape(-1, 2)
        if self.depth is not None:
            z, valid = _sample_depth(self.depth, uv, self.intrinsics, cfg)
        elif self.point_uv is not None and len(self.point_uv):
            z, valid = self._sparse_depth(uv, cfg)
        else:
            return np.zeros((len(uv), 3)), np.zeros(len(uv), bool)
        rays = _unproject(uv, self.intrinsics)
        return rays * z[:, None], valid

    def _sparse_depth(self, uv: np.ndarray, cfg: LocalizerConfig) -> tuple[np.ndarray, np.ndarray]:
        if self._tree is None:
            self._tree = cKDTree(np.asarray(self.point_uv, np.float64))
        k = min(3, len(self.point_uv))
        dist, idx = self._tree.query(uv, k=k, distance_upper_bound=cfg.point_radius_px)
        dist, idx = dist.reshape(len(uv), k), idx.reshape(len(uv), k)
        found = np.isfinite(dist)
        safe_idx = np.where(found, idx, 0)
        d = np.where(found, np.asarray(self.point_depth, np.float64)[safe_idx], np.nan)
        any_found = found.any(axis=1)
        d_fill = np.where(found, d, np.where(any_found[:, None], d[np.arange(len(d)), found.argmax(1)][:, None], 1.0))
        z = np.median(d_fill, axis=1)  # neighbours missing take the nearest one's depth: median of what was found
        spread = d_fill.max(axis=1) - d_fill.min(axis=1)
        valid = any_found & (spread <= cfg.depth_edge_rel * 2 * z) & (z > 0)
        z = np.where(any_found, z, 0.0)
        return z, valid


def _unproject(uv: np.ndarray, K: Intrinsics) -> np.ndarray:
    """Rays with z = 1 for pixels of a camera (undistorting first when the camera has distortion)."""
    if K.dist is not None:
        n = cv2.undistortPoints(uv.reshape(-1, 1, 2), K.K, np.asarray(K.dist)).reshape(-1, 2)
    else:
        n = np.stack([(uv[:, 0] - K.cx) / K.fx, (uv[:, 1] - K.cy) / K.fy], 1)
    return np.concatenate([n, np.ones((len(uv), 1))], 1)


def _sample_depth(depth: np.ndarray, uv: np.ndarray, K: Intrinsics, cfg: LocalizerConfig) -> tuple[np.ndarray, np.ndarray]:
    """Nearest depth at image pixels ``uv``; invalid at holes, out of range, or at depth discontinuities."""
    h, w = depth.shape[:2]
    sx, sy = w / K.width, h / K.height
    du = np.rint((uv[:, 0] + 0.5) * sx - 0.5).astype(int)
    dv = np.rint((uv[:, 1] + 0.5) * sy - 0.5).astype(int)
    inside = (du >= 1) & (du < w - 1) & (dv >= 1) & (dv < h - 1)
    du, dv = np.clip(du, 1, w - 2), np.clip(dv, 1, h - 2)
    patch = np.stack([depth[dv + j, du + i] for j in (-1, 0, 1) for i in (-1, 0, 1)], 1).astype(np.float64)
    z = patch[:, 4]
    valid = inside & (z >= cfg.depth_min) & (z <= cfg.depth_max)
    # Only measured neighbours count (sensor holes are common beside edges); a spread means an occlusion edge.
    nb = np.where(patch > 0, patch, z[:, None])
    valid &= (nb.max(1) - nb.min(1)) <= cfg.depth_edge_rel * np.maximum(z, 1e-9)
    valid &= (patch > 0).sum(1) >= 5
    return z, valid


# ---------------------------------------------------------------------------------------------------------------
# Scoring


def confidence_score(inliers: int, inlier_ratio: float, min_inliers: int) -> float:
    """Heuristic confidence in [0, 1): saturates with the inlier count and grows with the inlier ratio.

    Not a calibrated probability; it ranks answers (more inliers and a cleaner match set = more trustworthy).
    """
    if inliers <= 0:
        return 0.0
    return float(min(1.0, inlier_ratio / 0.5) * (1.0 - math.exp(-inliers / max(1, min_inliers))))


# ---------------------------------------------------------------------------------------------------------------
# Localizer


def check_intrinsics(K: Intrinsics, where: str = "intrinsics") -> None:
    """Reject intrinsics that cannot describe a pinhole camera for the image (clear error, not a wrong pose)."""
    vals = [K.fx, K.fy, K.cx, K.cy]
    if not all(math.isfinite(v) for v in vals) or K.fx <= 0 or K.fy <= 0:
        raise DmVoError(f"{where}: focal lengths must be positive numbers (got fx={K.fx}, fy={K.fy}); pass --intrinsics fx,fy,cx,cy in pixels")
    if not (0 <= K.cx <= K.width and 0 <= K.cy <= K.height):
        raise DmVoError(
            f"{where}: principal point ({K.cx:g}, {K.cy:g}) lies outside the {K.width}x{K.height} image; "
            "pass --intrinsics for this image size"
        )
    fov = math.degrees(2 * math.atan(K.width / (2 * K.fx)))
    if not (5.0 <= fov <= 175.0) or not (0.2 <= K.fx / K.fy <= 5.0):
        raise DmVoError(
            f"{where}: fx={K.fx:g}, fy={K.fy:g} give an implausible {fov:.1f} deg field of view for a {K.width} px wide "
            "image; check the units (pixels) and the image size"
        )


def is_blank(image: np.ndarray, min_std: float) -> bool:
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    small = cv2.resize(gray, (160, 120), interpolation=cv2.INTER_AREA).astype(np.float32)
    # Local texture, not just global contrast: a smooth gradient or two flat halves are still featureless.
    lap = cv2.Laplacian(small, cv2.CV_32F)
    return float(small.std()) < min_std or float(np.abs(lap).mean()) < 0.05 * min_std


class Localizer:
    """Localize query images against a map (``MapReader``): retrieve top-k keyframes, match, lift, PnP."""

    def __init__(self, reader, matcher: Matcher, config: LocalizerConfig | None = None):
        self.reader = reader
        self.matcher = matcher
        self.cfg = config or LocalizerConfig()
        self.index = KeyframeIndex.from_map(reader) if len(reader) else KeyframeIndex()
        self._cache: OrderedDict[int, tuple[Any, KeyframeGeometry]] = OrderedDict()

    def default_intrinsics(self, width: int, height: int) -> Intrinsics:
        """The map's camera, rescaled to a query of ``width`` x ``height`` (same aspect ratio required)."""
        ids = self.index.ids
        if not ids:
            raise DmVoError(f"{self.reader.path}: map has no keyframes; build it with 'dm-vo map' or 'dm-vo run'")
        K = self.reader.keyframe(ids[0]).intrinsics
        if abs(K.width / K.height - width / height) > 0.01:
            raise DmVoError(
                f"query is {width}x{height} but the map's camera is {K.width}x{K.height} (another aspect ratio); "
                "pass --intrinsics fx,fy,cx,cy for the query camera"
            )
        return K if (K.width, K.height) == (width, height) else K.scaled(width, height)

    def _keyframe(self, kf_id: int) -> tuple[Any, KeyframeGeometry]:
        if kf_id in self._cache:
            self._cache.move_to_end(kf_id)
            return self._cache[kf_id]
        kf = self.reader.keyframe(kf_id)
        uv, d = self.reader.points(kf_id)
        geo = KeyframeGeometry(kf.id, kf.pose, kf.intrinsics, kf.depth, uv if len(uv) else None, d if len(d) else None)
        entry = (self.matcher.extract(kf.image), geo)
        self._cache[kf_id] = entry
        while len(self._cache) > self.cfg.feature_cache:
            self._cache.popitem(last=False)
        return entry

    def localize(self, image: np.ndarray, intrinsics: Intrinsics | None = None) -> LocalizationResult:
        """Pose of the camera that took ``image`` (uint8 gray/BGR) in the map frame, or a reason why not."""
        if image is None or image.size == 0 or image.ndim not in (2, 3):
            raise DmVoError("query: not an image (empty or wrong shape); pass a colour or grayscale image")
        h, w = image.shape[:2]
        if len(self.index) == 0:
            return LocalizationResult(False, "map has no keyframes")
        K = intrinsics if intrinsics is not None else self.default_intrinsics(w, h)
        if (K.width, K.height) != (w, h):
            raise DmVoError(f"query: intrinsics are for {K.width}x{K.height} but the image is {w}x{h}; pass intrinsics for this image")
        check_intrinsics(K, "query intrinsics")
        warnings = self._intrinsics_warnings(K) if intrinsics is not None else []
        result = self._localize(image, K)
        result.warnings = warnings + result.warnings
        return result

    def _intrinsics_warnings(self, K: Intrinsics) -> list[str]:
        """A focal length far from the map camera's is legitimate for another camera but a typical mistake for the
        same one; a single view of a near-planar scene cannot tell (a wrong focal is absorbed by the pose)."""
        try:
            M = self.default_intrinsics(K.width, K.height)
        except DmVoError:
            return []
        if abs(K.fx / M.fx - 1) > 0.1 or abs(K.fy / M.fy - 1) > 0.1 or abs(K.cx - M.cx) > 0.05 * K.width or abs(K.cy - M.cy) > 0.05 * K.height:
            return [
                f"query intrinsics (fx={K.fx:g}, fy={K.fy:g}, cx={K.cx:g}, cy={K.cy:g}) differ from the map camera's "
                f"(fx={M.fx:g}, fy={M.fy:g}, cx={M.cx:g}, cy={M.cy:g}); if it is the same camera, check --intrinsics"
            ]
        return []

    def _localize(self, image: np.ndarray, K: Intrinsics) -> LocalizationResult:
        cfg = self.cfg
        w = image.shape[1]
        if is_blank(image, cfg.min_texture_std):
            return LocalizationResult(False, "query image has no texture (blank or uniform); nothing to match")

        candidates = self.index.query(global_descriptor(image), cfg.top_k, min_score=cfg.min_retrieval_score)
        if not candidates:
            return LocalizationResult(False, "no keyframe resembles the query (retrieval found no candidate)")
        qfeats = self.matcher.extract(image)
        thr = cfg.ransac_px * w / 640.0
        best: LocalizationResult | None = None
        for cand in candidates:
            r = self._verify(qfeats, cand, K, thr)
            if best is None or (r.localized, r.inliers) > (best.localized, best.inliers):
                best = r
            if best.localized and best.inliers >= cfg.early_accept_inliers:
                break
        assert best is not None
        best.candidates = candidates
        return best

    def _verify(self, qfeats: Any, cand: Candidate, K: Intrinsics, thr: float) -> LocalizationResult:
        cfg = self.cfg
        kfeats, geo = self._keyframe(cand.keyframe_id)
        m = self.matcher.match_features(qfeats, kfeats)
        n = len(m)
        base = dict(keyframe_id=cand.keyframe_id, matches=n)
        if not geo.has_3d:
            return LocalizationResult(False, f"keyframe {cand.keyframe_id} has neither depth nor triangulated points", **base)
        if n < cfg.min_inliers:
            return LocalizationResult(False, f"too few matches ({n} < {cfg.min_inliers}) with the best keyframes", **base)
        Xc, valid = geo.lift(m.kpts1, cfg)
        nv = int(valid.sum())
        if nv < cfg.min_inliers:
            return LocalizationResult(
                False, f"too few matches with 3-D ({nv} of {n}, need {cfg.min_inliers}) on keyframe {cand.keyframe_id}", **base
            )
        Xw = Xc[valid] @ geo.pose[:3, :3].T + geo.pose[:3, 3]
        pnp = solve_pnp(Xw, m.kpts0[valid], K, self._pnp_config(thr))
        if not pnp.ok:
            return LocalizationResult(
                False, f"PnP RANSAC found no consistent pose on keyframe {cand.keyframe_id} ({nv} 2D-3D matches: {pnp.reason})", **base
            )
        n_inl = pnp.num_inliers
        ratio = n_inl / max(1, nv)
        conf = confidence_score(n_inl, ratio, cfg.min_inliers)
        out = dict(inliers=n_inl, inlier_ratio=ratio, reproj_error_px=pnp.rms_px, confidence=conf, **base)
        if ratio < cfg.min_inlier_ratio:  # a pose that failed verification is not an answer: no pose
            return LocalizationResult(
                False, f"inlier ratio too low ({ratio:.2f} < {cfg.min_inlier_ratio}) on keyframe {cand.keyframe_id}", **out
            )
        if pnp.rms_px > cfg.max_reproj_rms_px * K.width / 640.0:
            return LocalizationResult(False, f"reprojection error too high ({pnp.rms_px:.2f} px rms)", **out)
        return LocalizationResult(True, "ok", pose=invert_pose(make_pose(pnp.R, pnp.t)), **out)

    def _pnp_config(self, thr: float) -> PnPConfig:
        c = self.cfg
        return PnPConfig(reproj_px=thr, iterations=c.ransac_iters, confidence=c.ransac_confidence, min_inliers=c.min_inliers)
