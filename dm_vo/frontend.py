"""Keyframe tracking: the VO loop from frames to a keyframe pose graph (no file I/O).

Every frame is matched against the current keyframe, whose features are extracted once and cached; the
relative pose comes from the confidence-weighted essential matrix, then PnP against the keyframe's 3-D
structure fixes the translation: dense depth when the source has it (metric), sparse triangulated points
otherwise (monocular: map scale, propagated from keyframe pair to keyframe pair). New keyframes are linked
to the previous keyframe and to a few recent ones in a GTSAM pose graph; loop closures from an optional
``loop_detector`` enter the same graph.

Tracking loss is handled without stopping: blank or blurred frames are skipped, and a frame that no recent
keyframe can track is *relocalized* (``relocalize``): its global descriptor (``dm_vo.reloc.descriptor``)
retrieves the ``reloc_candidates`` most similar earlier keyframes of the whole run, each is matched and
verified like a tracking frame (PnP against its depth or triangulated points, essential matrix + depth-ratio
scale without structure), and the best one with ``reloc_min_inliers`` inliers becomes the reference of a new
keyframe with an ordinary between factor: tracking resumes in the same pose frame and segment. Only after
``max_lost_frames`` frames that neither track nor relocalize does a new segment start (weakly linked to the last
keyframe, so the graph stays connected); its keyframes keep trying to reconnect by the same retrieval to ANY
keyframe of another segment, and a verified match closes the gap with a real factor.

Revisits (``reuse_keyframes``): a frame about to become a keyframe first tries the old keyframes nearest its pose;
one that tracks it well becomes the current keyframe again, joined to the one just left by a loop factor, so a
path walked twice adds no keyframes and memory stays flat.

Memory: per keyframe the frontend keeps only its 360-D descriptor, pose (in the graph) and a few scalars.
Old keyframes' images, depth and points come back from a ``KeyframeStore`` when relocalization needs them
(``run_sequence`` reads them from the map.db it is writing; the default ``MemoryKeyframeStore`` keeps them
compressed in RAM, for tests and scripts) and their features are re-extracted, with an LRU of
``reloc_cache_keyframes`` loaded keyframes.

Depth validity (``dm_vo.frame_checks.check_depth``): NaN / inf / out-of-range depth becomes 0; a frame with less than
``min_depth_fraction`` valid depth is processed without depth. Until the first keyframe the mode follows the frames
(monocular while none has usable depth, RGB-D from the first that has); in an RGB-D run a frame without usable
depth is tracked against depth keyframes and, when it must become a keyframe, gets triangulated points at the
reference's metric scale. It never starts a segment: a frame nothing can track is ``lost``, never a pose invented.
"""

from __future__ import annotations

import time
from collections import OrderedDict
from dataclasses import dataclass, field, replace
from typing import Any, Callable, ClassVar, Protocol

import cv2
import numpy as np
from scipy.spatial import cKDTree

from dm_vo.config_merge import FRACTION, NON_NEGATIVE, POSITIVE, at_least, between
from dm_vo.frame_checks import check_depth
from dm_vo.frame_records import FrameRecords, to_pose
from dm_vo.geometry.pnp import PnPConfig, solve_pnp
from dm_vo.geometry.scale import SparseDepth, backproject, depth_at, scale_from_known_depth
from dm_vo.geometry.triangulate import triangulate
from dm_vo.geometry.two_view import (
    TwoViewConfig,
    TwoViewResult,
    compensated_parallax_deg,
    estimate_relative_pose,
    normalize_points,
)
from dm_vo.graph import GraphConfig, PoseGraph, sigmas_from_inliers
from dm_vo.local_ba import LocalBA, LocalBAConfig
from dm_vo.mapdb import decode_depth_png, encode_depth_png
from dm_vo.matchers.base import Matcher, Matches
from dm_vo.reloc.descriptor import global_descriptor
from dm_vo.reloc.retrieval import KeyframeIndex
from dm_vo.transforms import invert_pose, make_pose, rotation_angle_deg
from dm_vo.types import Frame, Intrinsics, LoopConstraint


@dataclass
class FrontendConfig:
    """Keyframe policy and tracking-loss settings (``dm_vo/configs/vo.yaml`` section ``frontend``)."""

    recent_keyframes: int = 2  # older keyframes a new keyframe is also linked to (and tracking falls back to)
    kf_min_inliers: int = 100  # tracked inliers below this: the frame becomes a keyframe
    kf_inlier_ratio: float = 0.5  # ... or below this fraction of the keyframe's first tracking
    kf_parallax_deg: float = 4.0  # ... or median rotation-compensated parallax above this
    kf_rotation_deg: float = 12.0  # ... or rotation from the keyframe above this
    kf_translation_ratio: float = 0.12  # ... or translation above this fraction of the median scene depth
    min_track_inliers: int = 20  # fewer: the frame is not tracked
    max_lost_frames: int = 3  # consecutive untracked frames before a new segment starts
    blank_std: float = 3.0  # grey-level standard deviation below this: blank frame, skipped
    blur_ratio: float = 0.1  # Laplacian variance below this fraction of the running median: blurred, skipped
    use_depth: bool = True  # use the source's depth when it has some (metric scale)
    depth_min: float = 0.05
    depth_max: float = 50.0
    min_depth_fraction: float = 0.1  # less of a frame's depth finite and in [depth_min, depth_max]: not usable
    mono_init_parallax_deg: float = 2.0  # monocular initialisation needs this much parallax
    mono_init_max_frames: int = 60  # restart initialisation from the current frame after this many tries
    mono_init_baseline: float = 1.0  # map units of the first keyframe baseline
    mono_min_tri_angle_deg: float = 0.7
    mono_ratio_parallax_deg: float = 180.0  # above: E direction + depth-ratio scale instead of PnP (180: PnP first)
    assoc_radius_px: float = 1.5  # sparse depth lookup radius (detector-free matchers move keypoints)
    min_structure_points: int = 20  # a monocular keyframe needs this many 3-D points
    refine_tracking: bool = False  # weighted E refinement on every tracked frame too (not only keyframe edges)
    scale_seed_points: int = 300  # at most this many matches triangulated for the PnP seed's depth ratio
    direct_pnp: bool = True  # RGB-D tracking frames: PnP RANSAC on the matches with depth, no essential matrix
    direct_pnp_reproj_px: float = 1.0  # its inlier threshold (the E path it replaces gated matches at 1 px first)
    relocalize: bool = True  # lost frames: retrieve + verify against every earlier keyframe before a new segment
    reloc_candidates: int = 3  # keyframes verified per relocalization / reconnection attempt (best descriptors)
    reloc_min_inliers: int = 40  # a relocalization or reconnection needs this many verified inliers
    reloc_min_inlier_ratio: float = 0.25  # ... and this fraction of the candidate's matches
    reloc_min_score: float = 0.0  # descriptor cosine similarity below which a keyframe is not even tried
    reloc_cache_keyframes: int = 4  # LRU of old keyframes loaded (re-extracted) for relocalization
    reloc_verify_after_gap: bool = True  # first frame after skipped/lost ones: tracking needs the reloc_min_* too
    reuse_keyframes: bool = True  # revisited place: track an old keyframe there (+ loop factor) instead of a new one
    reuse_candidates: int = 3  # nearest old keyframes (by pose) tried before a new keyframe is made

    RANGES: ClassVar[dict] = {  # checked by dm_vo.config_merge.merge_config
        "recent_keyframes": at_least(1), "kf_min_inliers": NON_NEGATIVE, "kf_inlier_ratio": FRACTION,
        "kf_parallax_deg": POSITIVE, "kf_rotation_deg": POSITIVE, "kf_translation_ratio": POSITIVE,
        "min_track_inliers": at_least(1), "max_lost_frames": NON_NEGATIVE, "blank_std": NON_NEGATIVE,
        "blur_ratio": FRACTION, "depth_min": NON_NEGATIVE, "depth_max": POSITIVE, "min_depth_fraction": FRACTION,
        "mono_init_parallax_deg": POSITIVE,
        "mono_init_max_frames": at_least(1), "mono_init_baseline": POSITIVE, "mono_min_tri_angle_deg": NON_NEGATIVE,
        "mono_ratio_parallax_deg": between(0, 180), "assoc_radius_px": NON_NEGATIVE,
        "min_structure_points": NON_NEGATIVE, "scale_seed_points": at_least(1), "direct_pnp_reproj_px": POSITIVE,
        "reloc_candidates": at_least(1), "reloc_min_inliers": at_least(1), "reloc_min_inlier_ratio": FRACTION,
        "reloc_min_score": between(-1, 1), "reloc_cache_keyframes": NON_NEGATIVE, "reuse_candidates": at_least(1),
    }

    def validate(self) -> str | None:
        """The cross-field problem of these settings, or None (run by merge_config)."""
        if self.depth_min >= self.depth_max:
            return f"depth_min {self.depth_min:g} must be below depth_max {self.depth_max:g}"
        return None


@dataclass
class _Keyframe:
    id: int
    frame_index: int
    timestamp: float
    frame: Frame
    feats: Any
    segment: int
    depth: np.ndarray | None = None  # dense metric depth
    sparse: SparseDepth | None = None  # sparse map-scale depth (monocular)
    first_inliers: int = 0
    median_depth: float = 1.0
    descriptor: np.ndarray | None = None  # global descriptor (retrieval)


@dataclass
class _KfInfo:
    """What the frontend remembers of EVERY keyframe (the pose is in the graph): enough to reload it."""

    segment: int
    frame_index: int
    intrinsics: Intrinsics
    median_depth: float
    first_inliers: int = 0


@dataclass
class StoredKeyframe:
    """A keyframe as a ``KeyframeStore`` gives it back: image, dense depth (RGB-D) or sparse points (monocular)."""

    image: np.ndarray
    depth: np.ndarray | None = None
    points_uv: np.ndarray | None = None
    points_depth: np.ndarray | None = None


class KeyframeStore(Protocol):
    """Where relocalization finds old keyframes again. ``put`` is called for every new keyframe; ``get`` may
    return None (then the keyframe is not a relocalization candidate)."""

    def put(self, kf_id: int, kf: StoredKeyframe) -> None: ...

    def get(self, kf_id: int) -> StoredKeyframe | None: ...


class MemoryKeyframeStore:
    """Keyframes kept in RAM, compressed (JPEG image, millimetre PNG depth, as in map.db): the default for a
    standalone ``Frontend``. ``run_sequence`` replaces it with one that reads the map.db being written."""

    def __init__(self, jpeg_quality: int = 95):
        self.jpeg_quality = jpeg_quality
        self._data: dict[int, tuple[bytes, bytes | None, np.ndarray | None, np.ndarray | None]] = {}

    def __len__(self) -> int:
        return len(self._data)

    def put(self, kf_id: int, kf: StoredKeyframe) -> None:
        ok, jpg = cv2.imencode(".jpg", kf.image, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
        if not ok:
            return
        depth = None if kf.depth is None else encode_depth_png(kf.depth)
        self._data[int(kf_id)] = (jpg.tobytes(), depth, kf.points_uv, kf.points_depth)

    def get(self, kf_id: int) -> StoredKeyframe | None:
        entry = self._data.get(int(kf_id))
        if entry is None:
            return None
        jpg, depth, uv, z = entry
        image = cv2.imdecode(np.frombuffer(jpg, np.uint8), cv2.IMREAD_UNCHANGED)
        return StoredKeyframe(image, None if depth is None else decode_depth_png(depth), uv, z)


@dataclass
class _Relative:
    """Relative pose of a frame w.r.t. a keyframe: T_kc = pose of the frame in the keyframe's camera frame."""

    T_kc: np.ndarray
    num_inliers: int
    rms_px: float
    two_view: TwoViewResult
    matches: Matches
    inliers: np.ndarray  # over matches
    method: str  # pnp | ratio | rotation


@dataclass
class KeyframeEvent:
    """A new keyframe: id, its frame, the pose estimate now, and sparse points (monocular) for the map."""

    kf_id: int
    frame: Frame
    pose: np.ndarray
    points_uv: np.ndarray | None = None
    points_depth: np.ndarray | None = None
    descriptor: np.ndarray | None = None  # global descriptor (computed when relocalization is on)


@dataclass
class FrameResult:
    index: int
    timestamp: float
    status: str  # keyframe | tracked | pending (monocular initialisation) | lost | skipped
    pose: np.ndarray | None = None  # camera-to-world estimate at this time
    kf_id: int | None = None
    matches: Matches | None = None  # against the keyframe it was tracked to
    inliers: np.ndarray | None = None
    reason: str = ""  # why not tracked; "relocalized against keyframe N (M inliers)" after a relocalization
    keyframes: list[KeyframeEvent] = field(default_factory=list)
    timings: dict[str, float] = field(default_factory=dict)


@dataclass
class VOTrajectory:
    """Final result: poses of every tracked frame and keyframe after the last optimisation."""

    frame_indices: list[int]
    timestamps: np.ndarray
    poses: np.ndarray  # [N,4,4]
    kf_ids: list[int]
    kf_timestamps: np.ndarray
    kf_poses: np.ndarray
    gt_poses: list[np.ndarray | None]


class LoopDetector(Protocol):
    def propose(self, kf_id: int, frame: Frame, feats: Any) -> list[LoopConstraint]: ...


class Frontend:
    """The VO loop: ``process(frame)`` for each frame, ``finish()`` for the optimised trajectory."""

    def __init__(
        self,
        matcher: Matcher,
        config: FrontendConfig | None = None,
        two_view: TwoViewConfig | None = None,
        pnp: PnPConfig | None = None,
        graph: GraphConfig | None = None,
        loop_detector: LoopDetector | None = None,
        keyframe_store: KeyframeStore | None = None,
        local_ba: LocalBAConfig | None = None,
    ):
        self.matcher = matcher
        self.cfg = config or FrontendConfig()
        self.tv_cfg = two_view or TwoViewConfig()
        self.pnp_cfg = pnp or PnPConfig()
        # Direct PnP replaces the essential matrix's 1 px gate on tracking frames: its own inlier bar is as tight.
        self._direct_pnp_cfg = replace(self.pnp_cfg, reproj_px=self.cfg.direct_pnp_reproj_px)
        self.graph = PoseGraph(graph)
        # Local bundle adjustment over the newest keyframes (dm_vo.local_ba): fed by every keyframe edge's matches.
        self.local_ba = None
        if local_ba is not None and local_ba.enabled:
            self.local_ba = LocalBA(local_ba, (self.cfg.depth_min, self.cfg.depth_max))
        self.loop_detector = loop_detector
        self._kfs: dict[int, _Keyframe] = {}  # feature cache: current + recent keyframes (+ last of the old segment)
        self._kf_order: list[int] = []
        self._kf_times: dict[int, float] = {}
        self._next_kf = 0
        self._current: _Keyframe | None = None
        self._segment = 0
        self._next_segment = 1
        self._last_intrinsics = None
        self._gap = False  # the previous frame was skipped or lost: the camera may have moved anywhere
        self._prev_segment_kf: _Keyframe | None = None
        self._records = FrameRecords()  # per tracked frame: index, time, keyframe, T_kc, ground truth
        self._lost = 0
        self._last_pose = np.eye(4)
        self._kf_baselines: list[float] = []
        self._blur_hist: list[float] = []
        self._init: dict | None = None  # monocular initialisation state
        self.mono: bool | None = None
        # Relocalization: descriptor index and info of every keyframe, loaded old keyframes (LRU), and which
        # segments real factors have joined (union-find over segment ids).
        self.keyframe_store: KeyframeStore = keyframe_store if keyframe_store is not None else MemoryKeyframeStore()
        self._index = KeyframeIndex()
        self._index_segments: list[int] = []
        self._kf_info: dict[int, _KfInfo] = {}
        self._loaded: OrderedDict[int, _Keyframe] = OrderedDict()
        self._seg_parent: dict[int, int] = {}
        self.stats = {"frames": 0, "tracked": 0, "skipped": 0, "lost_frames": 0, "tracking_losses": 0,
                      "segments": 0, "reconnections": 0, "loop_closures": 0, "rotation_only": 0,
                      "relocalizations": 0, "keyframe_reuses": 0, "invalid_depth_frames": 0,
                      "keyframes_without_depth": 0, "local_ba_runs": 0}
        self.warnings: list[str] = []  # one line per kind of input problem met (unusable depth), first frame named
        self._depth_problems: set[str] = set()  # kinds of unusable depth already warned about
        self.first_depth_problem = ""
        self._mode_fixed = False  # mono / RGB-D is decided by the first keyframe
        self._edges: set[tuple[int, int]] = set()  # keyframe pairs joined by an odometry or reuse factor (unordered)
        self._loop_pairs: set[tuple[int, int]] = set()  # keyframe pairs joined by a loop-detector factor
        self.timings = {"matcher": 0.0, "geometry": 0.0, "graph": 0.0}
        if self.local_ba is not None:
            self.timings["local_ba"] = 0.0

    # ----- per-frame entry point -------------------------------------------------------------------
    def process(self, frame: Frame) -> FrameResult:
        self.stats["frames"] += 1
        t0 = {k: v for k, v in self.timings.items()}
        res = self._process(self._usable_depth(frame))
        if not self._mode_fixed and self._next_kf > 0:
            self._mode_fixed = True
            if self.mono and self.stats["invalid_depth_frames"]:
                self.warnings.append(f"frame {frame.index}: no frame before tracking started had usable depth, so "
                                     "the run is monocular (no metric scale)")
        self._gap = res.status not in ("tracked", "keyframe")
        res.timings = {k: self.timings[k] - t0[k] for k in self.timings}
        return res

    def _process(self, frame: Frame) -> FrameResult:
        bad = self._image_problem(frame.image)
        if bad:
            self.stats["skipped"] += 1
            return FrameResult(frame.index, frame.timestamp, "skipped", reason=bad)
        if self._next_kf == 0:
            # Until the first keyframe the mode follows the frame: RGB-D from the first frame with usable depth
            # (a monocular initialisation waiting for parallax is dropped), monocular while there is none.
            mono = not (self.cfg.use_depth and frame.depth is not None)
            if self.mono and not mono:
                self._init = None
                self.warnings.append(f"frame {frame.index}: the first frame with usable depth; RGB-D tracking starts "
                                     "here, the frames before it are not tracked")
            self.mono = mono
        self._last_intrinsics = frame.intrinsics
        feats = self._extract(frame.image)
        if self._current is None:
            # Re-initialising after a loss (or still waiting for depth): the old map may be in view again.
            found = self._relocalize(frame, feats, set())
            if found is not None:
                return self._resume(frame, feats, *found)
            if self.mono:
                return self._mono_initialise(frame, feats)
            return self._start_segment(frame, feats)
        track_refine = None if self.cfg.refine_tracking else False
        # After skipped or lost frames the camera may be anywhere, and a few aliased matches (repetitive texture)
        # can give a confidently wrong pose: tracking must then pass the relocalization verification.
        strict = self._gap and self.cfg.relocalize and self.cfg.reloc_verify_after_gap
        rel = self._relative(self._current, frame, feats, track_refine)
        rel = rel if not strict or self._verified(rel) else None
        kf = self._current
        tried = {kf.id}
        if rel is None:
            # Fall back to the recent keyframes before declaring the frame lost.
            for kid in reversed(self._kf_order[:-1]):
                cand = self._kfs.get(kid)
                if cand is None or not self._connected(cand.segment, self._segment):
                    continue
                tried.add(cand.id)
                rel = self._relative(cand, frame, feats, track_refine)
                rel = rel if not strict or self._verified(rel) else None
                if rel is not None:
                    kf = cand
                    break
        if rel is None:
            found = self._relocalize(frame, feats, tried)
            if found is not None:
                return self._resume(frame, feats, *found)
            return self._lose(frame, feats, "too few inliers against the keyframe")
        self._lost = 0
        pose = self.graph.pose(kf.id) @ rel.T_kc
        self._last_pose = pose
        if kf.first_inliers == 0:
            kf.first_inliers = max(rel.two_view.num_inliers, rel.num_inliers)
            if kf.id in self._kf_info:
                self._kf_info[kf.id].first_inliers = kf.first_inliers
        if rel.method == "rotation":
            self.stats["rotation_only"] += 1
        reason = ""
        needs_keyframe = self._needs_keyframe(kf, rel, frame)
        reused = self._reuse(frame, feats, kf, rel, pose) if needs_keyframe else None
        if reused is not None:
            kf, rel = reused  # tracked against the revisited keyframe instead of making a new one
            pose = self.graph.pose(kf.id) @ rel.T_kc
            self._last_pose = pose
            reason = f"revisited keyframe {kf.id}"
        elif needs_keyframe:
            if track_refine is False:
                # The keyframe edge gets the refined two-view pose (geometry only: the matches are reused).
                t = time.perf_counter()
                refined = self._relative_from_matches(kf, frame, rel.matches)
                self.timings["geometry"] += time.perf_counter() - t
                rel = refined if refined is not None else rel
            event = self._add_keyframe(frame, feats, kf, rel)
            if event is not None:
                self.stats["tracked"] += 1
                return FrameResult(frame.index, frame.timestamp, "keyframe", event.pose, event.kf_id, rel.matches,
                                   rel.inliers, keyframes=[event])
        self._records.append(frame.index, frame.timestamp, kf.id, rel.T_kc, frame.gt_pose)
        self.stats["tracked"] += 1
        return FrameResult(frame.index, frame.timestamp, "tracked", pose, kf.id, rel.matches, rel.inliers,
                           reason=reason)

    # ----- image and depth checks --------------------------------------------------------------------
    def _usable_depth(self, frame: Frame) -> Frame:
        """The frame with NaN / inf / out-of-range depth set to 0, or without depth (``meta["depth_problem"]``
        says why) when too little of it is valid: such a frame is tracked without depth (see ``_needs_keyframe``)."""
        if frame.depth is None or not self.cfg.use_depth:
            return frame
        c = self.cfg
        chk = check_depth(frame.depth, c.depth_min, c.depth_max, c.min_depth_fraction)
        if chk.depth is frame.depth:
            return frame
        if chk.depth is not None:
            return replace(frame, depth=chk.depth)
        self.stats["invalid_depth_frames"] += 1
        if chk.kind not in self._depth_problems:
            self._depth_problems.add(chk.kind)
            self.first_depth_problem = self.first_depth_problem or f"frame {frame.index}: {chk.problem}"
            self.warnings.append(f"frame {frame.index} ({frame.name or 'no name'}): {chk.problem}; frames with "
                                 "unusable depth are tracked without depth where possible")
        return replace(frame, depth=None, meta={**frame.meta, "depth_problem": chk.problem})

    def _image_problem(self, image: np.ndarray) -> str:
        gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        small = cv2.resize(gray, (160, max(1, round(160 * gray.shape[0] / gray.shape[1]))), interpolation=cv2.INTER_AREA)
        if float(small.std()) < self.cfg.blank_std:
            return "blank frame"
        sharp = float(cv2.Laplacian(gray, cv2.CV_32F).var())
        hist = self._blur_hist
        if len(hist) >= 5 and sharp < self.cfg.blur_ratio * float(np.median(hist)):
            return "blurred frame"
        hist.append(sharp)
        if len(hist) > 30:
            hist.pop(0)
        return ""

    def _extract(self, image: np.ndarray) -> Any:
        t = time.perf_counter()
        feats = self.matcher.extract(image)
        self.timings["matcher"] += time.perf_counter() - t
        return feats

    # ----- relative pose against a keyframe ----------------------------------------------------------
    def _structure_depth(self, kf: _Keyframe, kpts0: np.ndarray) -> np.ndarray:
        if kf.depth is not None:
            z = depth_at(kf.depth, kpts0, (kf.frame.intrinsics.width, kf.frame.intrinsics.height))
            z[(z < self.cfg.depth_min) | (z > self.cfg.depth_max)] = 0.0
            return z
        if kf.sparse is not None:
            return kf.sparse.lookup(kpts0, self.cfg.assoc_radius_px)
        return np.zeros(len(kpts0))

    def _relative(self, kf: _Keyframe, frame: Frame, feats: Any, refine: bool | None = None) -> _Relative | None:
        t = time.perf_counter()
        m = self.matcher.match_features(kf.feats, feats)
        self.timings["matcher"] += time.perf_counter() - t
        t = time.perf_counter()
        try:
            return self._relative_from_matches(kf, frame, m, refine)
        finally:
            self.timings["geometry"] += time.perf_counter() - t

    def _relative_from_matches(self, kf: _Keyframe, frame: Frame, m: Matches, refine: bool | None = None) -> _Relative | None:
        """``refine``: override of the two-view refinement (None: the two_view config's)."""
        intr0, intr1 = kf.frame.intrinsics, frame.intrinsics
        # Plain tracking frames of a depth run (refine False) get their pose from PnP: no planar model selection.
        fast = refine is False and not self.mono
        if fast and self.cfg.direct_pnp and kf.depth is not None:
            # Metric PnP alone fixes the pose; the essential matrix (and its scale seed) is only needed for the
            # edges that become keyframe factors, which are re-estimated on the full path. Falls through to it
            # when the keyframe's depth does not cover enough of the matches.
            rel = self._pnp_only(kf, frame, m, None)
            if rel is not None:
                return rel
        tv = estimate_relative_pose(m.kpts0, m.kpts1, m.confidence, intr0, intr1, self.tv_cfg, refine=refine,
                                    select_model=not fast)
        if not tv.ok or tv.num_inliers < self.cfg.min_track_inliers:
            return self._pnp_only(kf, frame, m, tv)
        k0, k1 = m.kpts0[tv.inliers], m.kpts1[tv.inliers]
        z = self._structure_depth(kf, k0)
        known = z > 0
        x0 = normalize_points(k0, intr0)
        # Scale guess for the PnP seed: known depth vs unit-baseline triangulation.
        s = 0.0
        if tv.model != "rotation":
            # A depth ratio is a median: an evenly spaced subset of the known-depth matches gives the same scale.
            sel = np.flatnonzero(known)
            if len(sel) > self.cfg.scale_seed_points > 0:
                sel = sel[np.linspace(0, len(sel) - 1, self.cfg.scale_seed_points).astype(int)]
            X, ok = triangulate(tv.R, tv.t, x0[sel], normalize_points(k1[sel], intr1), min_angle_deg=0.2)
            s, _, _ = scale_from_known_depth(z[sel][ok], X[ok, 2], min_points=6)
            s = 0.0 if not np.isfinite(s) else s
        if self.mono and s > 0 and tv.model != "rotation" and tv.parallax_deg >= self.cfg.mono_ratio_parallax_deg:
            # Enough parallax: the essential matrix (all inliers) gives R and the direction, the keyframe's
            # triangulated points give the scale (propagated from the previous keyframe pair).
            return _Relative(invert_pose(make_pose(tv.R, tv.t * s)), tv.num_inliers, tv.rms_px, tv, m, tv.inliers, "ratio")
        if known.sum() >= self.pnp_cfg.min_inliers:
            X3 = backproject(x0[known], z[known])
            pnp = solve_pnp(X3, k1[known], intr1, self.pnp_cfg, tv.R, tv.t * s)
            if pnp.ok and pnp.num_inliers >= self.cfg.min_track_inliers:
                inl = np.zeros(len(m), bool)
                idx = np.flatnonzero(tv.inliers)[known]
                inl[idx[pnp.inliers]] = True
                if fast:
                    # Without model selection E's rotation can be the wrong planar twin: the keyframe policy's
                    # parallax comes from the metric PnP rotation instead.
                    tv.parallax_deg = float(np.median(compensated_parallax_deg(
                        pnp.R, normalize_points(m.kpts0[inl], intr0), normalize_points(m.kpts1[inl], intr1))))
                T_kc = invert_pose(make_pose(pnp.R, pnp.t))
                return _Relative(T_kc, pnp.num_inliers, pnp.rms_px, tv, m, inl, "pnp")
        if tv.model == "rotation" and self.mono:
            return _Relative(invert_pose(make_pose(tv.R, np.zeros(3))), tv.num_inliers, tv.rms_px, tv, m, tv.inliers, "rotation")
        if s > 0:
            return _Relative(invert_pose(make_pose(tv.R, tv.t * s)), tv.num_inliers, tv.rms_px, tv, m, tv.inliers, "ratio")
        return None

    def _pnp_only(self, kf: _Keyframe, frame: Frame, m: Matches, tv: TwoViewResult | None) -> _Relative | None:
        """PnP RANSAC on every match with known depth: when there is no usable essential matrix (tiny or
        degenerate motion), or directly (``tv`` None) for RGB-D tracking frames, whose two-view summary (inliers,
        rotation-compensated parallax for the keyframe policy) is then derived from the metric pose."""
        if len(m) < self.cfg.min_track_inliers:
            return None
        z = self._structure_depth(kf, m.kpts0)
        known = z > 0
        if known.sum() < max(self.pnp_cfg.min_inliers, self.cfg.min_track_inliers):
            return None
        x0 = normalize_points(m.kpts0[known], kf.frame.intrinsics)
        X3 = backproject(x0, z[known])
        pnp = solve_pnp(X3, m.kpts1[known], frame.intrinsics, self.pnp_cfg if tv is not None else self._direct_pnp_cfg)
        if not pnp.ok or pnp.num_inliers < self.cfg.min_track_inliers:
            return None
        inl = np.zeros(len(m), bool)
        inl[np.flatnonzero(known)[pnp.inliers]] = True
        if tv is None:
            par = compensated_parallax_deg(pnp.R, x0[pnp.inliers],
                                           normalize_points(m.kpts1[known][pnp.inliers], frame.intrinsics))
            tn = float(np.linalg.norm(pnp.t))
            tv = TwoViewResult(True, pnp.R, pnp.t / tn if tn > 0 else np.zeros(3), inl, "pnp",
                               float(np.median(par)), pnp.rms_px, reason="metric PnP (no essential matrix)")
        return _Relative(invert_pose(make_pose(pnp.R, pnp.t)), pnp.num_inliers, pnp.rms_px, tv, m, inl, "pnp")

    # ----- keyframes ---------------------------------------------------------------------------------
    def _needs_keyframe(self, kf: _Keyframe, rel: _Relative, frame: Frame) -> bool:
        if kf is not self._current:
            return True  # tracked only by an older keyframe: the current one has lost overlap
        if not self.mono and frame.depth is None:
            # A depth run prefers keyframes with depth: a frame without usable depth becomes one (with triangulated,
            # metric points: the monocular fallback) only when the keyframe's overlap is about to be lost.
            overlap = max(rel.two_view.num_inliers, rel.num_inliers)
            return overlap < self.cfg.kf_min_inliers or overlap < self.cfg.kf_inlier_ratio * max(kf.first_inliers, 1)
        return self._left_keyframe(kf, rel)

    def _left_keyframe(self, kf: _Keyframe, rel: _Relative) -> bool:
        """The keyframe policy: the frame has moved far enough from ``kf`` (or lost enough overlap)."""
        c = self.cfg
        rot = rotation_angle_deg(rel.T_kc[:3, :3])
        trans = float(np.linalg.norm(rel.T_kc[:3, 3]))
        # Overlap is judged on the matches' geometric inliers (not only those with known 3-D), so a
        # monocular keyframe with sparse structure does not trigger a cascade of keyframes.
        overlap = max(rel.two_view.num_inliers, rel.num_inliers)
        return (
            overlap < c.kf_min_inliers
            or overlap < c.kf_inlier_ratio * max(kf.first_inliers, 1)
            or rel.two_view.parallax_deg > c.kf_parallax_deg
            or rot > c.kf_rotation_deg
            or trans > c.kf_translation_ratio * kf.median_depth
        )

    def _new_kf(self, frame: Frame, feats: Any) -> _Keyframe:
        kf = _Keyframe(self._next_kf, frame.index, frame.timestamp, frame, feats, self._segment)
        self._next_kf += 1
        if not self.mono and frame.depth is not None:
            kf.depth = frame.depth
            valid = frame.depth[(frame.depth > self.cfg.depth_min) & (frame.depth < self.cfg.depth_max)]
            kf.median_depth = float(np.median(valid)) if valid.size else 1.0
        return kf

    def _cache(self, kf: _Keyframe) -> None:
        self._loaded.pop(kf.id, None)
        self._kfs[kf.id] = kf
        self._kf_order = [k for k in self._kf_order if k != kf.id] + [kf.id]
        self._kf_times[kf.id] = kf.timestamp
        self._current = kf
        keep = set(self._kf_order[-(self.cfg.recent_keyframes + 1):])
        if self._prev_segment_kf is not None:
            keep.add(self._prev_segment_kf.id)
        for kid in list(self._kfs):
            if kid not in keep:
                del self._kfs[kid]
        self._kf_order = [k for k in self._kf_order if k in keep]

    def _edge(self, i: int, j: int, rel: _Relative, median_depth: float) -> None:
        s_rot, s_t = sigmas_from_inliers(rel.num_inliers, rel.rms_px, self._focal(), median_depth, self.graph.config)
        self.graph.add_between(i, j, rel.T_kc, s_rot, s_t)
        self._edges.add(_pair(i, j))
        if self.local_ba is not None:
            # The edge's geometric inliers: PnP's, plus the essential matrix's (monocular PnP only sees matches
            # that already have triangulated depth, the new points would never enter a track).
            use = rel.inliers.copy()
            if rel.two_view.ok and len(rel.two_view.inliers) == len(use):
                use |= rel.two_view.inliers
            self.local_ba.add_pair(i, j, rel.matches.kpts0[use], rel.matches.kpts1[use])

    def _reuse(self, frame: Frame, feats: Any, kf: _Keyframe, rel: _Relative,
               pose: np.ndarray) -> tuple[_Keyframe, _Relative] | None:
        """The frame has left ``kf``: if it is back where an older keyframe of the same map was made, that keyframe
        becomes the current one instead of a new keyframe (the map, graph and memory then stop growing on a
        revisited path) and a loop factor joins it to ``kf``. Candidates are the ``reuse_candidates`` old keyframes
        nearest the frame's pose that the keyframe policy would not leave; each is matched and must pass the
        relocalization verification."""
        c = self.cfg
        if not (c.reuse_keyframes and c.relocalize and c.reuse_candidates > 0):
            return None
        cands: list[tuple[float, int]] = []
        for kid, info in self._kf_info.items():
            if kid in self._kfs or kid == kf.id or not self._connected(info.segment, self._segment):
                continue
            T = invert_pose(self.graph.pose(kid)) @ pose  # the frame in the old keyframe's camera frame
            d = float(np.linalg.norm(T[:3, 3])) / max(c.kf_translation_ratio * info.median_depth, 1e-9)
            if d < 1.0 and rotation_angle_deg(T[:3, :3]) < c.kf_rotation_deg:
                cands.append((d, kid))
        best: tuple[_Keyframe, _Relative] | None = None
        for _, kid in sorted(cands)[: c.reuse_candidates]:
            old = self._load(kid)
            if old is None:
                continue
            r = self._relative(old, frame, feats, False)
            if not self._verified(r) or self._left_keyframe(old, r):
                continue
            if best is None or r.num_inliers > best[1].num_inliers:
                best = (old, r)
        if best is None:
            return None
        old, r = best
        if _pair(kf.id, old.id) not in self._edges:
            # pose_old = pose_kf @ T_kc(kf) @ T_kc(old)^-1; the two measurements' noises add.
            s1 = sigmas_from_inliers(rel.num_inliers, rel.rms_px, self._focal(), kf.median_depth, self.graph.config)
            s2 = sigmas_from_inliers(r.num_inliers, r.rms_px, self._focal(), old.median_depth, self.graph.config)
            t = time.perf_counter()
            self.graph.add_loop(LoopConstraint(kf.id, old.id, rel.T_kc @ invert_pose(r.T_kc),
                                               float(np.hypot(s1[0], s2[0])), float(np.hypot(s1[1], s2[1]))))
            self._edges.add(_pair(kf.id, old.id))
            self.graph.update()
            self.timings["graph"] += time.perf_counter() - t
        self.stats["keyframe_reuses"] += 1
        self._cache(old)
        return old, r

    def _focal(self) -> float:
        intr = self._current.frame.intrinsics if self._current is not None else self._last_intrinsics
        return 0.5 * (intr.fx + intr.fy) if intr is not None else 500.0

    def _add_keyframe(self, frame: Frame, feats: Any, ref: _Keyframe, rel: _Relative) -> KeyframeEvent | None:
        new = self._new_kf(frame, feats)
        uv = zc = None
        if new.depth is None:  # monocular, or a depth run's frame without usable depth (metric: rel is)
            uv, zc = self._mono_structure(ref, frame, rel)
            if len(zc) < self.cfg.min_structure_points:
                self._next_kf -= 1
                return None  # not enough structure yet: keep tracking against the old keyframe
            new.sparse = SparseDepth(uv, zc)
            new.median_depth = float(np.median(zc))
            if not self.mono:
                self.stats["keyframes_without_depth"] += 1
        pose = self.graph.pose(ref.id) @ rel.T_kc
        t = time.perf_counter()
        self.graph.add_pose(new.id, pose)
        self._edge(ref.id, new.id, rel, ref.median_depth)
        self.timings["graph"] += time.perf_counter() - t
        self._kf_baselines.append(float(np.linalg.norm(rel.T_kc[:3, 3])))
        self._register(new)
        self._link_recent(new, ref)
        self._cache(new)
        self._records.append(frame.index, frame.timestamp, new.id, np.eye(4), frame.gt_pose)
        self._loops(new)
        t = time.perf_counter()
        self.graph.update()
        self.timings["graph"] += time.perf_counter() - t
        if self.local_ba is not None:
            self._refine_window()
            if uv is not None and new.sparse is not None:
                uv, zc = new.sparse.uv, new.sparse.z  # the map gets the refined points
        pose = self.graph.pose(new.id)
        self._last_pose = pose
        return KeyframeEvent(new.id, frame, pose, uv, zc, new.descriptor)

    def _refine_window(self) -> None:
        """Local BA over the newest keyframes; its relative poses of consecutive keyframes become (replace) BA edges
        of the pose graph, so the window's poses, and the tracking frames attached to them, move with it."""
        ba = self.local_ba
        t = time.perf_counter()
        res = ba.optimize({k: self.graph.pose(k) for k in ba.keyframes() if k in self.graph})
        if res is not None:
            scale = ba.cfg.edge_sigma_scale
            edges = []
            for i, j, T, shared, md in res.edges:
                s_rot, s_t = sigmas_from_inliers(shared, res.rms_after_px, self._focal(), md, self.graph.config)
                edges.append((i, j, T, scale * s_rot, scale * s_t))
            self.graph.set_local_ba_edges(edges)
            self.stats["local_ba_runs"] += 1
            # Keyframes with sparse (triangulated) structure track and triangulate with the refined landmarks
            # from now on: otherwise their two-view points would carry the pre-BA scale into the next keyframes.
            for kf in self._kfs.values():
                if kf.depth is None and kf.sparse is not None and kf.id in res.poses:
                    uv, z = res.points_in(kf.id)
                    if len(z) >= self.cfg.min_structure_points:
                        kf.sparse = _merge_sparse(kf.sparse, uv, z, self.cfg.assoc_radius_px)
                        kf.median_depth = float(np.median(kf.sparse.z))
        self.timings["local_ba"] += time.perf_counter() - t

    def _link_recent(self, new: _Keyframe, ref: _Keyframe) -> None:
        """Extra edges to recent keyframes, and reconnection attempts to other segments: the previous segment's
        last keyframe, then (``relocalize``) retrieval over every keyframe of a segment not yet joined."""
        cands = [self._kfs[k] for k in self._kf_order[-self.cfg.recent_keyframes - 1:] if k != ref.id and k in self._kfs]
        cands = [c for c in cands if self._connected(c.segment, new.segment)]
        prev = self._prev_segment_kf
        if prev is not None and self._connected(prev.segment, new.segment):
            self._prev_segment_kf = prev = None  # joined already (relocalization or retrieval)
        if prev is not None and ref.segment == new.segment:
            cands.append(prev)
        tried = {ref.id}
        # Right after a gap (a relocalized keyframe) the recent keyframes may not see this place at all, and an
        # edge to another segment joins two maps: such edges need the relocalization verification.
        strict = self._gap and self.cfg.relocalize
        for kf in cands:
            tried.add(kf.id)
            rel = self._relative(kf, new.frame, new.feats)
            if rel is None or ((strict or kf is prev) and self.cfg.relocalize and not self._verified(rel)):
                continue
            t = time.perf_counter()
            self._edge(kf.id, new.id, rel, kf.median_depth)
            self.timings["graph"] += time.perf_counter() - t
            if kf is self._prev_segment_kf:
                self.stats["reconnections"] += 1
                self._union(kf.segment, new.segment)
                self._prev_segment_kf = None
        if self.cfg.relocalize:
            self._reconnect(new, tried)

    # ----- relocalization: retrieval over every keyframe, verification, resuming ----------------------
    def _register(self, kf: _Keyframe) -> None:
        """Remember a new graph keyframe for relocalization: descriptor, segment, and its data in the store."""
        self._find(kf.segment)
        if self.local_ba is not None:
            self.local_ba.add_keyframe(kf.id, kf.frame.intrinsics, kf.depth)
        if not self.cfg.relocalize:
            return
        kf.descriptor = global_descriptor(kf.frame.image)
        self._index.add(kf.id, kf.descriptor)
        self._index_segments.append(kf.segment)
        self._kf_info[kf.id] = _KfInfo(kf.segment, kf.frame_index, kf.frame.intrinsics, kf.median_depth)
        uv = z = None
        if kf.sparse is not None:
            uv, z = kf.sparse.uv, kf.sparse.z
        self.keyframe_store.put(kf.id, StoredKeyframe(kf.frame.image, kf.depth, uv, z))

    def _find(self, seg: int) -> int:
        parent = self._seg_parent
        root = parent.setdefault(seg, seg)
        while parent[root] != root:
            root = parent[root]
        while parent[seg] != root:
            parent[seg], seg = root, parent[seg]
        return root

    def _union(self, a: int, b: int) -> None:
        ra, rb = self._find(a), self._find(b)
        if ra != rb:
            self._seg_parent[max(ra, rb)] = min(ra, rb)

    def _connected(self, a: int, b: int) -> bool:
        """Whether real (non-weak) factors join segments ``a`` and ``b``."""
        return self._find(a) == self._find(b)

    def _load(self, kf_id: int) -> _Keyframe | None:
        """An old keyframe with features: from the tracking cache, the LRU, or the store (re-extracted)."""
        kf = self._kfs.get(kf_id)
        if kf is not None:
            return kf
        kf = self._loaded.get(kf_id)
        if kf is not None:
            self._loaded.move_to_end(kf_id)
            return kf
        info = self._kf_info.get(kf_id)
        stored = self.keyframe_store.get(kf_id) if info is not None else None
        if stored is None or stored.image is None:
            return None
        intr = info.intrinsics
        if stored.image.shape[1] != intr.width or stored.image.shape[0] != intr.height:
            return None
        ts = self._kf_times.get(kf_id, 0.0)
        frame = Frame(info.frame_index, ts, stored.image, intr, depth=stored.depth)
        kf = _Keyframe(kf_id, info.frame_index, ts, frame, self._extract(stored.image), info.segment,
                       first_inliers=info.first_inliers, median_depth=info.median_depth)
        if not self.mono and stored.depth is not None:
            kf.depth = stored.depth
        if stored.points_uv is not None and stored.points_depth is not None and len(stored.points_depth):
            kf.sparse = SparseDepth(stored.points_uv, stored.points_depth)
        if self.cfg.reloc_cache_keyframes > 0:
            self._loaded[kf_id] = kf
            while len(self._loaded) > self.cfg.reloc_cache_keyframes:
                self._loaded.popitem(last=False)
        return kf

    def _verified(self, rel: _Relative | None) -> bool:
        c = self.cfg
        return (rel is not None and rel.num_inliers >= c.reloc_min_inliers
                and rel.num_inliers >= c.reloc_min_inlier_ratio * max(len(rel.matches), 1))

    def _search(self, frame: Frame, feats: Any, desc: np.ndarray, exclude: set[int],
                other_than_root: int | None = None) -> tuple[_Keyframe, _Relative] | None:
        """Retrieve the ``reloc_candidates`` keyframes most similar to ``desc`` (optionally only those outside the
        segment component ``other_than_root``), verify each against ``frame``; the best verified one, if any."""
        c = self.cfg
        if len(self._index) == 0 or c.reloc_candidates <= 0:
            return None
        scores = self._index.scores(desc)
        ids = np.asarray(self._index.ids)
        ok = scores >= c.reloc_min_score
        if exclude:
            ok &= ~np.isin(ids, np.fromiter(exclude, np.int64, len(exclude)))
        if other_than_root is not None:
            root_of = {s: self._find(s) for s in set(self._index_segments)}
            roots = np.array([root_of[s] for s in self._index_segments])
            ok &= roots != other_than_root
        order = [i for i in np.argsort(-scores, kind="stable") if ok[i]][: c.reloc_candidates]
        best: tuple[_Keyframe, _Relative] | None = None
        for i in order:
            kf = self._load(int(ids[i]))
            if kf is None:
                continue
            rel = self._relative(kf, frame, feats)
            if self._verified(rel) and (best is None or rel.num_inliers > best[1].num_inliers):
                best = (kf, rel)
        return best

    def _relocalize(self, frame: Frame, feats: Any, tried: set[int]) -> tuple[_Keyframe, _Relative] | None:
        """A frame no recent keyframe tracks: retrieval + verification against every earlier keyframe."""
        if not self.cfg.relocalize or len(self._index) == 0:
            return None
        return self._search(frame, feats, global_descriptor(frame.image), tried)

    def _resume(self, frame: Frame, feats: Any, kf: _Keyframe, rel: _Relative) -> FrameResult:
        """Tracking resumes after a relocalization against ``kf``: the frame becomes a keyframe with a between
        factor to ``kf``, in ``kf``'s segment (or, when it cannot be a keyframe, is tracked against ``kf``)."""
        self.stats["relocalizations"] += 1
        self._lost = 0
        self._init = None
        self._segment = kf.segment
        reason = f"relocalized against keyframe {kf.id} ({rel.num_inliers} inliers)"
        event = self._add_keyframe(frame, feats, kf, rel) if (self.mono or frame.depth is not None) else None
        self.stats["tracked"] += 1
        if event is not None:
            return FrameResult(frame.index, frame.timestamp, "keyframe", event.pose, event.kf_id, rel.matches,
                               rel.inliers, reason=reason, keyframes=[event])
        self._cache(kf)  # the old keyframe is the tracking reference again
        pose = self.graph.pose(kf.id) @ rel.T_kc
        self._last_pose = pose
        self._records.append(frame.index, frame.timestamp, kf.id, rel.T_kc, frame.gt_pose)
        return FrameResult(frame.index, frame.timestamp, "tracked", pose, kf.id, rel.matches, rel.inliers, reason=reason)

    def _reconnect(self, new: _Keyframe, tried: set[int]) -> None:
        """While other segments are not joined to ``new``'s: retrieval + verification of their keyframes; a
        verified one gets a real between factor to ``new`` and the two segments are joined."""
        root = self._find(new.segment)
        if new.descriptor is None or all(self._find(s) == root for s in list(self._seg_parent)):
            return
        found = self._search(new.frame, new.feats, new.descriptor, tried, other_than_root=root)
        if found is None:
            return
        kf, rel = found
        t = time.perf_counter()
        self._edge(kf.id, new.id, rel, kf.median_depth)
        self.timings["graph"] += time.perf_counter() - t
        self._union(kf.segment, new.segment)
        self.stats["reconnections"] += 1

    def _loops(self, kf: _Keyframe) -> None:
        if self.loop_detector is None:
            return
        for lc in self.loop_detector.propose(kf.id, kf.frame, kf.feats) or []:
            # A pair already joined (odometry edge, reuse or an earlier loop) would count its evidence twice. The
            # detector's pairs are not in _edges: a later keyframe reuse of the same pair still adds its factor,
            # which is much tighter (two tracked relative poses; 0.4 mm against 9 mm on the seed-11 loop, where
            # letting the detector's factor stand in for it raised the ATE from 13.9 to 20.0 mm).
            key = _pair(lc.kf_i, lc.kf_j)
            if lc.kf_i in self.graph and lc.kf_j in self.graph and key not in self._edges and key not in self._loop_pairs:
                self.graph.add_loop(lc)
                self._loop_pairs.add(key)
                self.stats["loop_closures"] += 1

    def _mono_structure(self, ref: _Keyframe, frame: Frame, rel: _Relative) -> tuple[np.ndarray, np.ndarray]:
        """Sparse depth for a new monocular keyframe: triangulated against ``ref`` (scale from ``rel``),
        plus ``ref``'s known points carried over where the rays are too parallel to triangulate."""
        m, tv = rel.matches, rel.two_view
        sel = tv.inliers
        k0, k1 = m.kpts0[sel], m.kpts1[sel]
        x0 = normalize_points(k0, ref.frame.intrinsics)
        x1 = normalize_points(k1, frame.intrinsics)
        T_ck = invert_pose(rel.T_kc)
        R, t = T_ck[:3, :3], T_ck[:3, 3]
        thr = 2.0 * self.tv_cfg.threshold_px / self._focal()
        X, ok = triangulate(R, t, x0, x1, self.cfg.mono_min_tri_angle_deg, max_reproj=thr)
        z_known = self._structure_depth(ref, k0)
        carry = ~ok & (z_known > 0)
        X[carry] = backproject(x0[carry], z_known[carry])
        use = ok | carry
        Xc = X[use] @ R.T + t
        front = Xc[:, 2] > 0
        return k1[use][front].astype(np.float64), Xc[front, 2]

    # ----- segments, initialisation, loss -------------------------------------------------------------
    def _start_segment(self, frame: Frame, feats: Any, pose: np.ndarray | None = None) -> FrameResult:
        """First keyframe of a segment (depth runs): anchored at the last known pose."""
        if frame.depth is None:
            self.stats["lost_frames"] += 1
            why = frame.meta.get("depth_problem", "the frame has no depth")
            return FrameResult(frame.index, frame.timestamp, "lost",
                               reason=f"no usable depth to start a segment ({why})")
        kf = self._new_kf(frame, feats)
        self._begin(kf, self._last_pose if pose is None else pose)
        self._records.append(frame.index, frame.timestamp, kf.id, np.eye(4), frame.gt_pose)
        self.stats["tracked"] += 1
        event = KeyframeEvent(kf.id, frame, self.graph.pose(kf.id), descriptor=kf.descriptor)
        return FrameResult(frame.index, frame.timestamp, "keyframe", event.pose, kf.id, keyframes=[event])

    def _begin(self, kf: _Keyframe, pose: np.ndarray) -> None:
        t = time.perf_counter()
        prev = self._kf_order[-1] if self._kf_order else None
        self.graph.add_pose(kf.id, pose)
        if prev is not None:
            self.graph.add_weak_link(prev, kf.id, invert_pose(self.graph.pose(prev)) @ pose)
        self.graph.update()
        self.timings["graph"] += time.perf_counter() - t
        self.stats["segments"] += 1
        self._register(kf)
        self._cache(kf)
        self._loops(kf)

    def _lose(self, frame: Frame, feats: Any, reason: str) -> FrameResult:
        self._lost += 1
        self.stats["lost_frames"] += 1
        if self._lost <= self.cfg.max_lost_frames:
            return FrameResult(frame.index, frame.timestamp, "lost", reason=reason)
        # Re-initialise: a new segment starting here, remembering the old one's last keyframe to reconnect.
        self.stats["tracking_losses"] += 1
        self._lost = 0
        self._prev_segment_kf = self._current
        self._segment = self._next_segment
        self._next_segment += 1
        self._current = None
        if self.mono:
            return self._mono_initialise(frame, feats)
        res = self._start_segment(frame, feats)
        res.reason = f"{reason}; new segment" if res.status == "keyframe" else f"{reason}; {res.reason}"
        return res

    def _mono_initialise(self, frame: Frame, feats: Any) -> FrameResult:
        """Two-view initialisation: wait for enough parallax, triangulate, then resolve the buffered frames."""
        st = self._init
        if st is None or st["tries"] >= self.cfg.mono_init_max_frames:
            ref = _Keyframe(-1, frame.index, frame.timestamp, frame, feats, self._segment)
            self._init = {"ref": ref, "tries": 0, "pending": []}
            return FrameResult(frame.index, frame.timestamp, "pending", reason="monocular initialisation")
        st["tries"] += 1
        ref = st["ref"]
        t = time.perf_counter()
        m = self.matcher.match_features(ref.feats, feats)
        self.timings["matcher"] += time.perf_counter() - t
        t = time.perf_counter()
        tv = estimate_relative_pose(m.kpts0, m.kpts1, m.confidence, ref.frame.intrinsics, frame.intrinsics, self.tv_cfg)
        ready = tv.ok and tv.model != "rotation" and tv.parallax_deg >= self.cfg.mono_init_parallax_deg
        if not tv.ok or tv.num_inliers < self.cfg.min_track_inliers:
            self.timings["geometry"] += time.perf_counter() - t
            if st["tries"] > self.cfg.max_lost_frames and not st["pending"]:
                st["tries"] = self.cfg.mono_init_max_frames  # restart from the next frame
            return FrameResult(frame.index, frame.timestamp, "pending", reason="monocular initialisation: no motion")
        if not ready:
            st["pending"].append((frame, m.subset(tv.inliers)))
            self.timings["geometry"] += time.perf_counter() - t
            return FrameResult(frame.index, frame.timestamp, "pending", reason="monocular initialisation: parallax")
        base = float(np.median(self._kf_baselines[-5:])) if self._kf_baselines else self.cfg.mono_init_baseline
        k0, k1 = m.kpts0[tv.inliers], m.kpts1[tv.inliers]
        x0 = normalize_points(k0, ref.frame.intrinsics)
        x1 = normalize_points(k1, frame.intrinsics)
        X, ok = triangulate(tv.R, tv.t * base, x0, x1, self.cfg.mono_min_tri_angle_deg, 2.0 * self.tv_cfg.threshold_px / ref.frame.intrinsics.fx)
        self.timings["geometry"] += time.perf_counter() - t
        if ok.sum() < self.cfg.min_structure_points:
            st["pending"].append((frame, m.subset(tv.inliers)))
            return FrameResult(frame.index, frame.timestamp, "pending", reason="monocular initialisation: structure")
        kf0 = self._new_kf(ref.frame, ref.feats)
        kf0.sparse = SparseDepth(k0[ok], X[ok, 2])
        kf0.median_depth = float(np.median(X[ok, 2]))
        self._begin(kf0, self._last_pose)
        self._records.append(ref.frame.index, ref.frame.timestamp, kf0.id, np.eye(4), ref.frame.gt_pose)
        events = [KeyframeEvent(kf0.id, ref.frame, self.graph.pose(kf0.id), k0[ok].astype(np.float64), X[ok, 2],
                                kf0.descriptor)]
        # Buffered frames: PnP against the new structure.
        for pf, pm in st["pending"]:
            rel = self._relative_from_matches(kf0, pf, pm)
            if rel is not None:
                self._records.append(pf.index, pf.timestamp, kf0.id, rel.T_kc, pf.gt_pose)
                self.stats["tracked"] += 1
        self.stats["tracked"] += 1
        self._init = None
        T_kc = invert_pose(make_pose(tv.R, tv.t * base))
        rel = _Relative(T_kc, tv.num_inliers, tv.rms_px, tv, m, tv.inliers, "essential")
        kf0.first_inliers = tv.num_inliers
        event = self._add_keyframe(frame, feats, kf0, rel)
        self.stats["tracked"] += 1
        if event is None:  # cannot happen with enough triangulated points, but stay consistent
            self._records.append(frame.index, frame.timestamp, kf0.id, T_kc, frame.gt_pose)
            return FrameResult(frame.index, frame.timestamp, "tracked", self.graph.pose(kf0.id) @ T_kc, kf0.id, m,
                               tv.inliers, keyframes=events)
        events.append(event)
        return FrameResult(frame.index, frame.timestamp, "keyframe", event.pose, event.kf_id, m, tv.inliers,
                           keyframes=events)

    # ----- end of sequence ------------------------------------------------------------------------------
    def finish(self) -> VOTrajectory:
        """Final batch optimisation; every tracked frame's pose = its keyframe's optimised pose @ T_kc."""
        t = time.perf_counter()
        kf_poses = self.graph.optimize()
        self.timings["graph"] += time.perf_counter() - t
        recs = self._records.rows()
        recs = recs[np.argsort(recs["index"], kind="stable")]
        kf_T = np.array([kf_poses[int(k)] for k in recs["kf_id"]]).reshape(-1, 4, 4)
        poses = kf_T @ to_pose(recs["T_kc"])
        gts = to_pose(recs["gt"])
        kids = sorted(kf_poses)
        return VOTrajectory(
            frame_indices=recs["index"].tolist(),
            timestamps=recs["timestamp"].astype(np.float64),
            poses=poses,
            kf_ids=kids,
            kf_timestamps=np.array([self._kf_times[k] for k in kids], np.float64),
            kf_poses=np.array([kf_poses[k] for k in kids]).reshape(-1, 4, 4),
            gt_poses=[g if h else None for g, h in zip(gts, recs["has_gt"])],
        )


def _merge_sparse(old: SparseDepth, uv: np.ndarray, z: np.ndarray, radius: float) -> SparseDepth:
    """Refined points (``uv``, ``z``) replace a keyframe's sparse depth where they exist; its other points are kept,
    rescaled by the median refined / old depth ratio of the points both have (one scale in the keyframe)."""
    old_z = old.lookup(uv, radius)
    both = old_z > 0
    ratio = float(np.median(z[both] / old_z[both])) if both.sum() >= 5 else 1.0
    far = np.ones(len(old), bool)
    if len(old) and len(uv):
        d, _ = cKDTree(uv).query(old.uv, k=1, distance_upper_bound=radius)
        far = ~np.isfinite(d)
    return SparseDepth(np.vstack((uv, old.uv[far])), np.concatenate((z, ratio * old.z[far])))


def _pair(i: int, j: int) -> tuple[int, int]:
    """The key of an unordered keyframe pair in ``Frontend._edges`` and ``Frontend._loop_pairs``."""
    return (i, j) if i < j else (j, i)


def drive(frontend: Frontend, frames, on_result: Callable[[FrameResult], None] | None = None) -> VOTrajectory:
    """Run a frontend over an iterable of frames (convenience for tests and scripts)."""
    for f in frames:
        r = frontend.process(f)
        if on_result is not None:
            on_result(r)
    return frontend.finish()
