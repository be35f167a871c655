"""2D-3D localization of a query image against a map's keyframes.

Retrieval (``retrieval.KeyframeIndex`` over the map's descriptors), then each retrieved keyframe is matched to the
query, its matched pixels lifted to 3-D (``keyframe_geometry``: its depth image or its sparse triangulated points)
and the query pose solved by PnP RANSAC + LM (``verify.pnp_gate``); the best answers then go through the
independent checks of ``verify``.
"""

from __future__ import annotations

import dataclasses
import math
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from dm_vo.config_merge import FRACTION, NON_NEGATIVE, POSITIVE, Range, at_least, between, merge_config
from dm_vo.errors import DmVoError
from dm_vo.geometry.pnp import PnPConfig, PnPResult, reprojection_errors, solve_pnp
from dm_vo.geometry.transforms import invert_pose, make_pose, rot_to_quat
from dm_vo.matchers.base import Matcher
from dm_vo.reloc.descriptor import global_descriptor, is_blank
from dm_vo.reloc.keyframe_geometry import KeyframeGeometry, LiftConfig
from dm_vo.reloc.retrieval import Candidate, KeyframeIndex, verify_in_order
from dm_vo.reloc.verify import (Check, PnPGate, agreement_check, ambiguous_focal_check, covisible_keyframes,
                                facing_check, focal_check, inliers_at_focal, mirror_check, off_plane_check, pnp_gate,
                                spread_check)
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
    # lifting matched keyframe pixels to 3-D (dm_vo/reloc/keyframe_geometry.py)
    point_radius_px: float = LiftConfig.point_radius_px  # monocular maps: depth of stored points this close
    depth_min: float = LiftConfig.depth_min
    depth_max: float = LiftConfig.depth_max
    depth_edge_rel: float = LiftConfig.depth_edge_rel  # reject depth whose 3x3 neighbourhood spreads more (edges)
    min_texture_std: float = 3.0  # grey-level std below which the query is called blank
    early_accept_inliers: int = 200  # stop verifying further candidates once one has this many inliers
    feature_cache: int = 64  # keyframe features kept in memory
    # Independent checks of a PnP answer (dm_vo/reloc/verify.py; docs/relocalization.md says why each exists)
    verify: bool = True  # False: the bare PnP decision (for before/after comparisons only)
    verify_candidates: int = 2  # PnP answers (most inliers first) put through the checks before giving up
    normal_radius_px: float = LiftConfig.normal_radius_px  # surface normals from neighbours this far (640 px)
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

    def pnp_gate(self) -> PnPGate:
        return PnPGate(self.min_inliers, self.min_inlier_ratio, self.ransac_px, self.ransac_iters,
                       self.max_reproj_rms_px, self.ransac_confidence)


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


class Localizer:
    """Localize query images against a map (``MapReader``): retrieve top-k keyframes, match, lift, PnP."""

    def __init__(self, reader, matcher: Matcher, config: LocalizerConfig | None = None):
        self.reader = reader
        self.matcher = matcher
        self.cfg = config or LocalizerConfig()
        self.gate = self.cfg.pnp_gate()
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
        problem = K.problem()
        if problem:
            raise DmVoError(f"query intrinsics: {problem}; pass --intrinsics fx,fy,cx,cy in pixels for this image")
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
        thr = self.gate.threshold_px(w)
        self._pairs = {}  # this query's 2D-3D matches per keyframe
        results = [r for _, r in verify_in_order(
            candidates, lambda c: self._verify(qfeats, c.keyframe_id, K),
            stop=lambda r: r[0].localized and r[0].inliers >= cfg.early_accept_inliers)]
        best = max((r for r, _ in results), key=lambda r: (r.localized, r.inliers))  # the first of equals
        answers = [(r, pnp) for r, pnp in results if r.localized]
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
                Xw, valid = geo.lift_world(m.kpts1, self.cfg)
                kuv = np.asarray(m.kpts1, np.float64)[valid]
                self._pairs[kf_id] = (Xw, np.asarray(m.kpts0, np.float64)[valid], kuv, len(m))
        return self._pairs[kf_id]

    def _verify(self, qfeats: Any, kf_id: int, K: Intrinsics) -> tuple[LocalizationResult, PnPResult]:
        """The PnP gate on the query's matches with keyframe ``kf_id``: an answer (before the checks) or why not."""
        _, geo = self._keyframe(kf_id)
        Xw, uv, _, n = self._matches_3d(qfeats, kf_id)
        if not geo.has_3d:
            reason = f"keyframe {kf_id} has neither depth nor triangulated points"
            return LocalizationResult(False, reason, keyframe_id=kf_id, matches=n), PnPResult(False)
        v = pnp_gate(Xw, uv, n, K, self.gate, kf_id)
        if not v.pnp.ok:
            return LocalizationResult(False, v.reason, keyframe_id=kf_id, matches=n), v.pnp
        n_inl = v.pnp.num_inliers
        conf = confidence_score(n_inl, v.inlier_ratio, self.cfg.min_inliers)
        r = LocalizationResult(v.ok, v.reason or "ok", inliers=n_inl, inlier_ratio=v.inlier_ratio,
                               reproj_error_px=v.pnp.rms_px, confidence=conf, keyframe_id=kf_id, matches=n)
        if v.ok:  # a pose that failed the gate is not an answer: no pose
            r.pose = invert_pose(make_pose(v.pnp.R, v.pnp.t))
        return r, v.pnp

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
        checks += self._focal_checks(Xw, uv, K, r.inliers)
        if cfg.second_view:
            checks.append(self._second_view(Xi, pnp, qfeats, K, thr, r.keyframe_id))
        checks.append(self._off_plane(Xi, pnp, K, thr, r.pose[:3, 3]))
        if cfg.mirror_check:
            checks.append(mirror_check(r.inliers, self._mirrored_inliers(image, K, r.keyframe_id), cfg.mirror_max_ratio))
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

    def _focal_checks(self, Xw: np.ndarray, uv: np.ndarray, K: Intrinsics, n_given: int) -> list[Check]:
        cfg = self.cfg
        pc = self._quick_pnp_config(K.width)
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

    def _mirrored_inliers(self, image: np.ndarray, K: Intrinsics, kf_id: int) -> int:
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
            Xw, valid = geo.lift_world(m.kpts1, self.cfg)
            if valid.sum() < self.cfg.min_inliers:
                continue
            pnp = solve_pnp(Xw, m.kpts0[valid], Km, self.gate.pnp_config(K.width))  # as the answer was: fair
            best = max(best, pnp.num_inliers if pnp.ok else 0)
        return best

    def _intrinsics_of(self, kf_id: int) -> Intrinsics:
        if kf_id not in self._kf_intrinsics:
            self._kf_intrinsics[kf_id] = self.reader.keyframe(kf_id).intrinsics
        return self._kf_intrinsics[kf_id]

    def _quick_pnp_config(self, width: int) -> PnPConfig:
        """For the alternative hypotheses (other focal): inlier counts, not a final pose."""
        return dataclasses.replace(self.gate.pnp_config(width), iterations=min(500, self.cfg.ransac_iters),
                                   ransac_max_points=200)
