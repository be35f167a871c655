"""2D-3D localization of a query image against a map's keyframes.

Detector-free matchers give different keypoints for every image pair, so there are no persistent 2D-3D tracks.
Instead each retrieved keyframe is matched to the query and its matched pixels are lifted to 3-D on the spot:
from the keyframe's depth image (RGB-D maps) or from the keyframe's sparse triangulated points near the matched
pixel (monocular maps). The query pose then follows from ``cv2.solvePnPRansac`` + ``cv2.solvePnPRefineLM``.
"""

from __future__ import annotations

import dataclasses
import math
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any, ClassVar

import cv2
import numpy as np
from scipy.spatial import cKDTree

from dm_vo.config_merge import FRACTION, NON_NEGATIVE, POSITIVE, Range, at_least, between, merge_config
from dm_vo.errors import DmVoError
from dm_vo.geometry.pnp import PnPConfig, PnPResult, reprojection_errors, solve_pnp
from dm_vo.matchers.base import Matcher
from dm_vo.reloc.descriptor import global_descriptor
from dm_vo.reloc.retrieval import Candidate, KeyframeIndex
from dm_vo.reloc.verify import (Check, agreement_check, ambiguous_focal_check, covisible_keyframes, facing_check,
                                focal_check, inliers_at_focal, mirror_check, off_plane_check, spread_check)
from dm_vo.transforms import invert_pose, make_pose, rot_to_quat
from dm_vo.types import Intrinsics


@dataclass
class LocalizerConfig:
    """Relocalization settings (defaults; override with a mapping, e.g. from YAML, via ``from_mapping``)."""

    matcher: str = "auto"  # auto: DeepMatcher where fast and validated for VO, else sift (dm_vo.matchers.auto)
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
    # Independent checks of a PnP answer (dm_vo/reloc/verify.py; docs/relocalization.md says why each exists)
    verify: bool = True  # False: the bare PnP decision (for before/after comparisons only)
    verify_candidates: int = 2  # PnP answers (most inliers first) put through the checks before giving up
    normal_radius_px: float = 6.0  # surface normals from neighbours this far apart (at 640 px width)
    min_front_fraction: float = 0.5  # inliers whose surface the query must see from the front
    min_normals: int = 10  # fewer inliers with a known normal: the surface-side check is skipped
    min_inlier_area: float = 0.04  # convex hull of the inliers / query image area
    focal_search: float = 4.0  # focal scale factors 1/F .. F (steps of sqrt 2) tried against the given focal
    focal_min_gain: float = 1.25  # another focal with this many times the inliers (and focal_min_extra more) fails
    focal_min_extra: int = 10
    focal_ambiguity: float = 0.9  # intrinsics unlike the map's: the map focal must explain < this x the inliers
    second_view: bool = True  # cross-check the pose on another keyframe that sees the same points
    second_view_min_inliers: int = 12
    second_view_min_ratio: float = 0.25
    second_view_tries: int = 2  # partner keyframes asked (nearest to the answer first) before the check fails
    plane_tol_rel: float = 0.02  # on-plane tolerance, relative to the median inlier distance from the query
    min_off_plane: int = 12  # matches off the inliers' dominant plane needed to test the pose
    off_plane_min_rel: float = 0.25  # their agreement rate relative to the on-plane one
    mirror_check: bool = True  # localize the mirrored query too; it must explain clearly fewer matches
    mirror_max_ratio: float = 0.75  # mirrored inliers / inliers at or above which the answer is rejected
    min_confidence: float = 0.3  # answers below this confidence are "not localized"

    RANGES: ClassVar[dict] = {  # checked by dm_vo.config_merge.merge_config
        "top_k": at_least(1), "min_retrieval_score": between(-1, 1), "min_inliers": at_least(4),
        "min_inlier_ratio": FRACTION, "ransac_px": POSITIVE, "ransac_iters": at_least(1),
        "ransac_confidence": Range(0, 1, lo_open=True), "max_reproj_rms_px": POSITIVE,
        "point_radius_px": NON_NEGATIVE, "depth_min": NON_NEGATIVE, "depth_max": POSITIVE,
        "depth_edge_rel": NON_NEGATIVE, "min_texture_std": NON_NEGATIVE, "early_accept_inliers": at_least(1),
        "feature_cache": NON_NEGATIVE, "verify_candidates": at_least(1), "normal_radius_px": POSITIVE,
        "min_front_fraction": FRACTION, "min_normals": NON_NEGATIVE, "min_inlier_area": FRACTION,
        "focal_search": at_least(1), "focal_min_gain": at_least(1), "focal_min_extra": NON_NEGATIVE,
        "focal_ambiguity": FRACTION, "second_view_min_inliers": at_least(1), "second_view_min_ratio": FRACTION,
        "second_view_tries": at_least(1),
        "plane_tol_rel": POSITIVE, "min_off_plane": NON_NEGATIVE, "off_plane_min_rel": NON_NEGATIVE,
        "mirror_max_ratio": POSITIVE, "min_confidence": FRACTION,
    }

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
    checks: list[Check] = field(default_factory=list)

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
            "checks": [c.to_json() for c in self.checks],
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

    def normals(self, uv: np.ndarray, cfg: LocalizerConfig) -> np.ndarray:
        """Unit surface normals [N,3] (keyframe camera frame, facing the keyframe) at pixels ``uv``; NaN where the
        local surface is unknown. Dense depth: cross product of lifted neighbours ``normal_radius_px`` away (at 640
        px width); sparse points: the least-spread direction of the stored points around the pixel."""
        uv = np.asarray(uv, np.float64).reshape(-1, 2)
        out = np.full((len(uv), 3), np.nan)
        if self.depth is not None:
            r = max(1.0, cfg.normal_radius_px * self.intrinsics.width / 640.0)
            lifted = [self.lift(uv + np.array(o), cfg) for o in ((r, 0), (-r, 0), (0, r), (0, -r))]
            ok = np.logical_and.reduce([v for _, v in lifted])
            n = np.cross(lifted[0][0] - lifted[1][0], lifted[2][0] - lifted[3][0])
            out[ok] = n[ok]
        elif self.point_uv is not None and len(self.point_uv) >= 4:
            if self._tree is None:
                self._tree = cKDTree(np.asarray(self.point_uv, np.float64))
            P = _unproject(np.asarray(self.point_uv, np.float64), self.intrinsics) * np.asarray(self.point_depth)[:, None]
            k = min(8, len(self.point_uv))
            radius = 4 * cfg.normal_radius_px * self.intrinsics.width / 640.0
            dist, idx = self._tree.query(uv, k=k, distance_upper_bound=radius)
            for i in range(len(uv)):
                sel = idx[i][np.isfinite(dist[i])]
                if len(sel) < 4:
                    continue
                Q = P[sel] - P[sel].mean(0)
                _, sv, vt = np.linalg.svd(Q, full_matrices=False)
                if sv[1] > 0 and sv[2] < 0.3 * sv[1]:  # the neighbours span a plane, not a line or a blob
                    out[i] = vt[2]
        norm = np.linalg.norm(out, axis=1, keepdims=True)
        with np.errstate(invalid="ignore", divide="ignore"):
            out = out / norm
        X = self.lift(uv, cfg)[0]
        flip = np.einsum("ij,ij->i", np.nan_to_num(out), X) > 0  # the keyframe (at its origin) sees the front side
        out[flip] *= -1
        return out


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


def verified_confidence(inliers: int, inlier_ratio: float, min_inliers: int, second_ratio: float | None) -> float:
    """Confidence of a checked answer: the PnP score times the share of a second keyframe's matches that agree
    with the pose (saturating at 50 %); 0.5x when no second keyframe could be asked. Measured, not a probability:
    docs/relocalization.md gives the precision of "localized" at the default threshold."""
    agree = 0.5 if second_ratio is None or not math.isfinite(second_ratio) else min(1.0, second_ratio / 0.5)
    return confidence_score(inliers, inlier_ratio, min_inliers) * agree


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
        self._kf_intrinsics: dict[int, Intrinsics] = {}
        self._poses: dict[int, np.ndarray] | None = None
        self._pairs: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray, int]] = {}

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
        self._pairs = {}  # this query's 2D-3D matches per keyframe
        answers: list[tuple[LocalizationResult, PnPResult]] = []
        best: LocalizationResult | None = None
        for cand in candidates:
            r, pnp = self._verify(qfeats, cand, K, thr)
            if r.localized:
                answers.append((r, pnp))
            if best is None or (r.localized, r.inliers) > (best.localized, best.inliers):
                best = r
            if best.localized and best.inliers >= cfg.early_accept_inliers:
                break
        assert best is not None
        if cfg.verify and answers:
            answers.sort(key=lambda a: -a[0].inliers)
            checked = []
            for r, pnp in answers[: max(1, cfg.verify_candidates)]:
                checked.append(self._check(r, pnp, qfeats, image, K, thr))
                if checked[-1].localized:
                    break
            best = checked[-1] if checked[-1].localized else checked[0]
        best.candidates = candidates
        return best

    def _matches_3d(self, qfeats: Any, kf_id: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
        """World points, query pixels and keyframe pixels of the query's matches with keyframe ``kf_id`` that have
        3-D, and the number of matches (cached per query: the second-view check may reuse a candidate's)."""
        if kf_id not in self._pairs:
            kfeats, geo = self._keyframe(kf_id)
            m = self.matcher.match_features(qfeats, kfeats)
            if not geo.has_3d or len(m) == 0:
                self._pairs[kf_id] = (np.zeros((0, 3)), np.zeros((0, 2)), np.zeros((0, 2)), len(m))
            else:
                Xc, valid = geo.lift(m.kpts1, self.cfg)
                Xw = Xc[valid] @ geo.pose[:3, :3].T + geo.pose[:3, 3]
                kuv = np.asarray(m.kpts1, np.float64)[valid]
                self._pairs[kf_id] = (Xw, np.asarray(m.kpts0, np.float64)[valid], kuv, len(m))
        return self._pairs[kf_id]

    def _verify(self, qfeats: Any, cand: Candidate, K: Intrinsics, thr: float) -> tuple[LocalizationResult, PnPResult]:
        cfg = self.cfg
        _, geo = self._keyframe(cand.keyframe_id)
        Xw, uv, _, n = self._matches_3d(qfeats, cand.keyframe_id)
        base = dict(keyframe_id=cand.keyframe_id, matches=n)
        none = PnPResult(False)
        if not geo.has_3d:
            return LocalizationResult(False, f"keyframe {cand.keyframe_id} has neither depth nor triangulated points", **base), none
        if n < cfg.min_inliers:
            return LocalizationResult(False, f"too few matches ({n} < {cfg.min_inliers}) with the best keyframes", **base), none
        nv = len(Xw)
        if nv < cfg.min_inliers:
            return LocalizationResult(
                False, f"too few matches with 3-D ({nv} of {n}, need {cfg.min_inliers}) on keyframe {cand.keyframe_id}", **base
            ), none
        pnp = solve_pnp(Xw, uv, K, self._pnp_config(thr))
        if not pnp.ok:
            return LocalizationResult(
                False, f"PnP RANSAC found no consistent pose on keyframe {cand.keyframe_id} ({nv} 2D-3D matches: {pnp.reason})", **base
            ), none
        n_inl = pnp.num_inliers
        ratio = n_inl / max(1, nv)
        conf = confidence_score(n_inl, ratio, cfg.min_inliers)
        out = dict(inliers=n_inl, inlier_ratio=ratio, reproj_error_px=pnp.rms_px, confidence=conf, **base)
        if ratio < cfg.min_inlier_ratio:  # a pose that failed verification is not an answer: no pose
            return LocalizationResult(
                False, f"inlier ratio too low ({ratio:.2f} < {cfg.min_inlier_ratio}) on keyframe {cand.keyframe_id}", **out
            ), pnp
        if pnp.rms_px > cfg.max_reproj_rms_px * K.width / 640.0:
            return LocalizationResult(False, f"reprojection error too high ({pnp.rms_px:.2f} px rms)", **out), pnp
        return LocalizationResult(True, "ok", pose=invert_pose(make_pose(pnp.R, pnp.t)), **out), pnp

    def _check(self, r: LocalizationResult, pnp: PnPResult, qfeats: Any, image: np.ndarray, K: Intrinsics,
               thr: float) -> LocalizationResult:
        """Run the independent checks on a PnP answer; the first failing one turns it into "not localized"."""
        cfg = self.cfg
        assert r.keyframe_id is not None and r.pose is not None
        _, geo = self._keyframe(r.keyframe_id)
        Xw, uv, kuv, _ = self._matches_3d(qfeats, r.keyframe_id)
        inl = pnp.inliers
        Xi, ui = Xw[inl], uv[inl]
        checks = [spread_check(ui, K.width, K.height, cfg.min_inlier_area)]
        normals_w = geo.normals(kuv[inl], cfg) @ geo.pose[:3, :3].T  # the keyframe's surfaces, in the world
        checks.append(facing_check(normals_w, Xi, r.pose[:3, 3], cfg.min_front_fraction, cfg.min_normals))
        checks += self._focal_checks(Xw, uv, K, thr, r.inliers)
        if cfg.second_view:
            checks.append(self._second_view(Xi, pnp, qfeats, K, thr, r.keyframe_id))
        checks.append(self._off_plane(Xi, pnp, K, thr, r.pose[:3, 3]))
        if cfg.mirror_check:
            checks.append(mirror_check(r.inliers, self._mirrored_inliers(image, K, thr, r.keyframe_id), cfg.mirror_max_ratio))
        r.checks = checks
        failed = [c for c in checks if not c.passed]
        second = next((c for c in checks if c.name == "second_view" and not c.skipped), None)
        r.confidence = verified_confidence(r.inliers, r.inlier_ratio, cfg.min_inliers, None if second is None else second.value)
        if failed:
            return dataclasses.replace(r, localized=False, reason=failed[0].reason, pose=None)
        if r.confidence < cfg.min_confidence:
            return dataclasses.replace(r, localized=False, pose=None,
                                       reason=f"confidence {r.confidence:.2f} below {cfg.min_confidence:g}")
        if second is None:
            r.warnings.append("no second keyframe sees the matched points: the pose was checked on one keyframe only")
        return r

    def _focal_checks(self, Xw: np.ndarray, uv: np.ndarray, K: Intrinsics, thr: float, n_given: int) -> list[Check]:
        cfg = self.cfg
        pc = self._quick_pnp_config(thr)
        steps = int(round(math.log(max(cfg.focal_search, 1.0)) / math.log(math.sqrt(2))))
        counts = {1.0: n_given}
        for k in [*range(-steps, 0), *range(1, steps + 1)]:
            s = math.sqrt(2) ** k
            counts[s] = inliers_at_focal(Xw, uv, K, s, pc)
        checks = [focal_check(counts, K.fx, cfg.focal_min_gain, cfg.focal_min_extra)]
        try:
            M = self.default_intrinsics(K.width, K.height)
        except DmVoError:
            return checks
        s_map = M.fx / K.fx
        if abs(s_map - 1) > 0.1:
            checks.append(ambiguous_focal_check(n_given, inliers_at_focal(Xw, uv, K, s_map, pc), cfg.focal_ambiguity))
        return checks

    def _second_view(self, Xi: np.ndarray, pnp: PnPResult, qfeats: Any, K: Intrinsics, thr: float, kf_id: int) -> Check:
        if self._poses is None:
            self._poses = self.reader.poses()
        poses = self._poses
        kfs = []
        for other in self.index.ids:
            if other != kf_id and other in poses:
                kfs.append((other, poses[other], self._intrinsics_of(other)))
        partners = covisible_keyframes(Xi, kfs, kf_id, self.cfg.second_view_min_inliers, -pnp.R.T @ pnp.t)
        if not partners:
            return Check("second_view", True, float("nan"), self.cfg.second_view_min_ratio, skipped=True)
        # map keyframes carry their own pose and depth errors (TUM ground truth: 4-8 px at 640 px in another view),
        # hence twice the RANSAC threshold; the best of the nearest partners counts
        checks = []
        for partner in partners[: max(1, self.cfg.second_view_tries)]:
            X2, uv2, _, _ = self._matches_3d(qfeats, partner)
            checks.append(agreement_check(X2, uv2, pnp.R, pnp.t, K, 2 * thr, self.cfg.second_view_min_inliers,
                                          self.cfg.second_view_min_ratio, partner))
            if checks[-1].passed:
                break
        return max(checks, key=lambda c: (c.passed, c.value))

    def _off_plane(self, Xi: np.ndarray, pnp: PnPResult, K: Intrinsics, thr: float, centre: np.ndarray) -> Check:
        """Off-plane agreement over every keyframe this query was matched with (more structure, more evidence)."""
        X = np.concatenate([pair[0] for pair in self._pairs.values()])
        uv = np.concatenate([pair[1] for pair in self._pairs.values()])
        agree = reprojection_errors(pnp.R, pnp.t, X, uv, K) < thr
        tol = self.cfg.plane_tol_rel * float(np.median(np.linalg.norm(Xi - centre, axis=1)))
        return off_plane_check(Xi, X, agree, tol, self.cfg.min_off_plane, self.cfg.off_plane_min_rel)

    def _mirrored_inliers(self, image: np.ndarray, K: Intrinsics, thr: float, kf_id: int) -> int:
        """Most PnP inliers of the horizontally mirrored query (camera with the mirrored principal point) against
        the answer's keyframe and the keyframe the mirrored image retrieves best."""
        flipped = np.ascontiguousarray(image[:, ::-1])
        Km = dataclasses.replace(K, cx=K.width - 1 - K.cx, dist=None if K.dist is None else
                                 (K.dist[0], K.dist[1], K.dist[2], -K.dist[3], *K.dist[4:]))
        ids = [kf_id] + [c.keyframe_id for c in self.index.query(global_descriptor(flipped), 1)]
        feats = self.matcher.extract(flipped)
        best = 0
        for other in dict.fromkeys(ids):
            kfeats, geo = self._keyframe(other)
            m = self.matcher.match_features(feats, kfeats)
            if len(m) < self.cfg.min_inliers or not geo.has_3d:
                continue
            Xc, valid = geo.lift(m.kpts1, self.cfg)
            if valid.sum() < self.cfg.min_inliers:
                continue
            Xw = Xc[valid] @ geo.pose[:3, :3].T + geo.pose[:3, 3]
            pnp = solve_pnp(Xw, m.kpts0[valid], Km, self._pnp_config(thr))  # as the answer was: a fair comparison
            best = max(best, pnp.num_inliers if pnp.ok else 0)
        return best

    def _intrinsics_of(self, kf_id: int) -> Intrinsics:
        if kf_id not in self._kf_intrinsics:
            self._kf_intrinsics[kf_id] = self.reader.keyframe(kf_id).intrinsics
        return self._kf_intrinsics[kf_id]

    def _quick_pnp_config(self, thr: float) -> PnPConfig:
        """For the alternative hypotheses (other focal, mirrored image): inlier counts, not a final pose."""
        return dataclasses.replace(self._pnp_config(thr), iterations=min(500, self.cfg.ransac_iters), ransac_max_points=200)

    def _pnp_config(self, thr: float) -> PnPConfig:
        c = self.cfg
        return PnPConfig(reproj_px=thr, iterations=c.ransac_iters, confidence=c.ransac_confidence, min_inliers=c.min_inliers)
