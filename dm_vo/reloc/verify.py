"""2D-3D verification: the PnP gate every retrieved keyframe passes, then independent checks of a PnP answer
before it is called "localized".

``pnp_gate`` is the shared decision of relocalization and loop closure (RANSAC + LM on the matched keyframe pixels
lifted to 3-D: enough inliers, inlier ratio, reprojection RMS). PnP RANSAC only says that some pose reprojects enough matched 3-D points; a mirrored image of a wall (explained by
a camera behind the wall), wrong intrinsics (absorbed into a pose metres away), or repetitive structure all give
such a pose. Each check below tests a property a true answer has and those answers lack. They are pure geometry
(arrays in, ``Check`` out) so that each can be tested on its own; ``Localizer`` decides which evidence to collect.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from dm_vo.geometry.pnp import PnPConfig, PnPResult, reprojection_errors, solve_pnp
from dm_vo.types import Intrinsics


@dataclass(frozen=True)
class PnPGate:
    """Thresholds of the bare PnP decision; pixel values are at 640 px width (scaled with the 2-D image's width)."""

    min_inliers: int
    min_inlier_ratio: float
    ransac_px: float
    ransac_iters: int
    max_reproj_rms_px: float
    ransac_confidence: float = 0.9999

    def threshold_px(self, width: int) -> float:
        return self.ransac_px * width / 640.0

    def pnp_config(self, width: int) -> PnPConfig:
        return PnPConfig(reproj_px=self.threshold_px(width), iterations=self.ransac_iters,
                         confidence=self.ransac_confidence, min_inliers=self.min_inliers)


@dataclass
class PnPVerdict:
    """Outcome of ``pnp_gate``: ``reason`` says why not (empty when ``ok``); ``pnp`` is unset when PnP never ran."""

    ok: bool
    reason: str
    pnp: PnPResult
    matches: int  # matches of the pair
    with_3d: int  # of them, lifted to 3-D

    @property
    def inlier_ratio(self) -> float:
        return self.pnp.num_inliers / max(1, self.with_3d)


def pnp_gate(points: np.ndarray, uv: np.ndarray, matches: int, K: Intrinsics, gate: PnPGate,
             keyframe_id: int) -> PnPVerdict:
    """PnP RANSAC + LM of 3-D ``points`` [N,3] (a keyframe's matched pixels, lifted) against their pixels ``uv``
    [N,2] in the image of camera ``K``, out of ``matches`` matches with keyframe ``keyframe_id``; passes with at
    least ``gate.min_inliers`` inliers, inlier ratio >= ``gate.min_inlier_ratio`` and RMS <= the gate's."""
    n, nv = int(matches), len(points)
    none = PnPResult(False)
    if n < gate.min_inliers:
        return PnPVerdict(False, f"too few matches ({n} < {gate.min_inliers}) with the best keyframes", none, n, nv)
    if nv < gate.min_inliers:
        return PnPVerdict(False, f"too few matches with 3-D ({nv} of {n}, need {gate.min_inliers}) on keyframe "
                          f"{keyframe_id}", none, n, nv)
    pnp = solve_pnp(points, uv, K, gate.pnp_config(K.width))
    if not pnp.ok:
        return PnPVerdict(False, f"PnP RANSAC found no consistent pose on keyframe {keyframe_id} ({nv} 2D-3D matches: "
                          f"{pnp.reason})", pnp, n, nv)
    verdict = PnPVerdict(True, "", pnp, n, nv)
    if verdict.inlier_ratio < gate.min_inlier_ratio:
        verdict.ok, verdict.reason = False, (f"inlier ratio too low ({verdict.inlier_ratio:.2f} < "
                                             f"{gate.min_inlier_ratio}) on keyframe {keyframe_id}")
    elif pnp.rms_px > gate.max_reproj_rms_px * K.width / 640.0:
        verdict.ok, verdict.reason = False, f"reprojection error too high ({pnp.rms_px:.2f} px rms)"
    return verdict


@dataclass
class Check:
    """Outcome of one test: ``value`` compared with ``threshold``; ``reason`` says what failed (empty when passed)."""

    name: str
    passed: bool
    value: float
    threshold: float
    reason: str = ""
    skipped: bool = False  # not enough evidence to run the test (it then neither passes nor fails the answer)

    def to_json(self) -> dict:
        return {"name": self.name, "passed": self.passed, "skipped": self.skipped,
                "value": None if not np.isfinite(self.value) else round(float(self.value), 4),
                "threshold": round(float(self.threshold), 4)}


def facing_check(normals_w: np.ndarray, points_w: np.ndarray, centre_w: np.ndarray, min_fraction: float,
                 min_normals: int) -> Check:
    """Cheirality against the map's surfaces: the query camera must see each matched surface from its front.

    ``normals_w`` [N,3] are unit surface normals oriented towards the keyframe that observed the points (NaN where
    unknown). A camera behind the surface, e.g. the pose PnP finds for a mirrored image of a planar wall, fails.
    """
    ok = np.isfinite(normals_w).all(axis=1)
    n = int(ok.sum())
    if n < min_normals:
        return Check("surface_side", True, float("nan"), min_fraction, skipped=True)
    to_cam = centre_w[None, :] - points_w[ok]
    cos = np.einsum("ij,ij->i", normals_w[ok], to_cam) / np.maximum(np.linalg.norm(to_cam, axis=1), 1e-12)
    frac = float(np.mean(cos > 0.0))
    reason = "" if frac >= min_fraction else (
        f"the pose sees the matched surfaces from behind ({frac:.0%} of {n} inliers in front, need "
        f"{min_fraction:.0%}): a mirrored or otherwise impossible view")
    return Check("surface_side", frac >= min_fraction, frac, min_fraction, reason)


def spread_check(uv: np.ndarray, width: int, height: int, min_area: float) -> Check:
    """The inliers must span a fair part of the query image (convex hull area / image area): a pose supported by one
    small cluster is poorly constrained and typical of repetitive texture or an accidental match."""
    if len(uv) < 3:
        return Check("inlier_spread", False, 0.0, min_area, "fewer than 3 inliers")
    hull = cv2.convexHull(np.asarray(uv, np.float32).reshape(-1, 1, 2))
    area = float(cv2.contourArea(hull)) / float(width * height)
    reason = "" if area >= min_area else (
        f"the inliers cover only {area:.1%} of the query image (need {min_area:.0%}); the pose is poorly constrained")
    return Check("inlier_spread", area >= min_area, area, min_area, reason)


def inliers_at_focal(points_w: np.ndarray, uv: np.ndarray, K: Intrinsics, scale: float, cfg: PnPConfig) -> int:
    """PnP inliers when the query's focal lengths are multiplied by ``scale`` (principal point kept)."""
    Ks = Intrinsics(K.fx * scale, K.fy * scale, K.cx, K.cy, K.width, K.height, K.dist)
    r = solve_pnp(points_w, uv, Ks, cfg)
    return r.num_inliers if r.ok else 0


def focal_check(counts: dict[float, int], fx: float, min_gain: float, min_extra: int) -> Check:
    """The given focal must explain the 2-D/3-D matches about as well as any other: ``counts`` maps focal scale
    factors (1.0 = as given) to PnP inlier counts. With depth in the scene a wrong focal cannot fit all matches,
    so a clearly better scale (>= ``min_gain`` times the inliers and ``min_extra`` more) means wrong intrinsics."""
    n1 = counts.get(1.0, 0)
    best_s = max(counts, key=lambda s: (counts[s], -abs(np.log(s))))
    nb = counts[best_s]
    gain = nb / max(1, n1)
    bad = best_s != 1.0 and nb >= min_gain * n1 and nb - n1 >= min_extra
    reason = "" if not bad else (
        f"the matches fit a focal length of {fx * best_s:.0f} px better than the given {fx:.0f} px ({nb} vs {n1} "
        "inliers); check --intrinsics")
    return Check("focal", not bad, gain, min_gain, reason)


def ambiguous_focal_check(n_given: int, n_map: int, max_ratio: float) -> Check:
    """Query intrinsics that differ from the map camera's must be confirmed by the matches: when the map camera's
    focal explains them as well (a planar view absorbs a wrong focal into the pose), the pose cannot be trusted."""
    ratio = n_map / max(1, n_given)
    ok = ratio < max_ratio
    reason = "" if ok else (
        f"the query intrinsics differ from the map camera's and the matches fit the map camera as well ({n_map} vs "
        f"{n_given} inliers): the pose depends on which is right; check --intrinsics")
    return Check("focal_confirmed", ok, ratio, max_ratio, reason)


def agreement_check(points_w: np.ndarray, uv: np.ndarray, R: np.ndarray, t: np.ndarray, K: Intrinsics, thr_px: float,
                    min_inliers: int, min_ratio: float, keyframe_id: int) -> Check:
    """Second, independent view: matches of the query with ANOTHER keyframe, lifted with that keyframe's 3-D, must
    reproject under the solved pose (world-to-camera ``R``, ``t``; not re-estimated) within ``thr_px``."""
    n = len(points_w)
    if n == 0:
        return Check("second_view", False, 0.0, min_ratio, f"no match with 3-D on keyframe {keyframe_id}")
    err = reprojection_errors(R, t, points_w, uv, K)
    agree = int(np.count_nonzero(err < thr_px))
    ratio = agree / n
    ok = agree >= min_inliers and ratio >= min_ratio
    reason = "" if ok else (
        f"a second keyframe ({keyframe_id}) does not confirm the pose ({agree} of {n} of its matches agree, need "
        f"{min_inliers} and {min_ratio:.0%})")
    return Check("second_view", ok, ratio, min_ratio, reason)


def covisible_keyframes(points_w: np.ndarray, keyframes: list[tuple[int, np.ndarray, Intrinsics]], exclude: int,
                        min_points: int, centre_w: np.ndarray | None = None) -> list[int]:
    """Keyframes (id, camera-to-world pose, intrinsics) other than ``exclude`` that see at least ``min_points`` of
    ``points_w`` in their image: the partners for the second-view check, nearest to ``centre_w`` first (a small
    baseline keeps the partner's own depth and pose errors small in the query), else most points seen first."""
    found = []
    for kf_id, T_wc, K in keyframes:
        if kf_id == exclude:
            continue
        Xc = (points_w - T_wc[:3, 3]) @ T_wc[:3, :3]
        z = Xc[:, 2]
        front = z > 1e-6
        u = K.fx * Xc[front, 0] / z[front] + K.cx
        v = K.fy * Xc[front, 1] / z[front] + K.cy
        n = int(np.count_nonzero((u >= 0) & (u < K.width) & (v >= 0) & (v < K.height)))
        if n >= min_points:
            dist = float(np.linalg.norm(T_wc[:3, 3] - centre_w)) if centre_w is not None else 0.0
            found.append((dist, -n, kf_id))
    return [kf_id for _, _, kf_id in sorted(found)]


def dominant_plane(points: np.ndarray, tol: float, iterations: int = 200, seed: int = 0) -> tuple[np.ndarray, float]:
    """RANSAC plane ``(n, d)`` with ``n . X = d`` through most of ``points`` [N,3] within ``tol``; returns the plane as
    a 4-vector and the fraction of points on it (0 when the points are fewer than 3 or collinear)."""
    rng = np.random.default_rng(seed)
    best, best_frac = np.array([0.0, 0.0, 1.0, 0.0]), 0.0
    if len(points) < 3:
        return best, 0.0
    for _ in range(iterations):
        a, b, c = points[rng.choice(len(points), 3, replace=False)]
        n = np.cross(b - a, c - a)
        norm = np.linalg.norm(n)
        if norm < 1e-12:
            continue
        n /= norm
        frac = float(np.mean(np.abs(points @ n - n @ a) < tol))
        if frac > best_frac:
            best, best_frac = np.array([*n, n @ a]), frac
    return best, best_frac


def off_plane_check(inlier_points: np.ndarray, points: np.ndarray, agree: np.ndarray, tol: float, min_off: int,
                    min_rel: float) -> Check:
    """Structure off the inliers' dominant plane must agree with the pose as well as the plane does.

    A view of one plane fixes a pose, but so does its mirror image (reflecting the image is a valid view of a
    plane: ``diag(-1,1,1) [r1 r2 t]`` keeps ``r1``, ``r2`` orthonormal), and a wrong focal or repeated texture on a
    plane does too. Matched points (``points``, with ``agree`` = reprojects under the pose) farther than 3 ``tol``
    from the plane decide: their agreement rate must be at least ``min_rel`` times that of the on-plane points.
    With fewer than ``min_off`` of them the check is skipped (the view is of one plane)."""
    plane, _ = dominant_plane(inlier_points, tol)
    off = np.abs(points @ plane[:3] - plane[3]) > 3 * tol
    n_off = int(off.sum())
    on_rate = float(agree[~off].mean()) if (~off).any() else 0.0
    if n_off < min_off:  # a single plane: nothing to contradict (the handedness and focal checks cover it)
        return Check("off_plane", True, float(n_off), float(min_off), skipped=True)
    rel = float(agree[off].mean()) / max(on_rate, 1e-9)
    reason = "" if rel >= min_rel else (
        f"matches off the dominant plane contradict the pose ({agree[off].mean():.0%} of {n_off} agree vs "
        f"{on_rate:.0%} on the plane): a mirrored or otherwise impossible view")
    return Check("off_plane", rel >= min_rel, rel, min_rel, reason)


def mirror_check(n_given: int, n_mirrored: int, max_ratio: float) -> Check:
    """Handedness: PnP and symmetric structure (a plane, a box-shaped room) cannot tell an image from its mirror
    image, so the mirrored query is localized too; the query as given must explain clearly more matches."""
    ratio = n_mirrored / max(1, n_given)
    ok = ratio < max_ratio
    reason = "" if ok else (
        f"the mirrored query fits the map about as well or better ({n_mirrored} vs {n_given} inliers): a mirrored image, "
        "or a view no check can tell from one")
    return Check("handedness", ok, ratio, max_ratio, reason)
