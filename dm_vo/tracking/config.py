"""``FrontendConfig``: the keyframe policy and tracking-loss settings shared by every part of ``dm_vo.tracking``."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from dm_vo.config_merge import FRACTION, NON_NEGATIVE, POSITIVE, at_least, between, one_of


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
    # a frame no cached keyframe tracks: make the frame before it (tracked, not a keyframe) a keyframe and track
    # against that, before relocalization and loss (after fast motion the keyframe may be out of reach or blurred)
    rescue_from_previous: bool = True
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
    # frames between two keyframes take the share of the later keyframe's correction their time gives them
    # (dm_vo.tracking.corrections): monocular (their drift is what the correction removes), all, or off
    spread_corrections: str = "monocular"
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
    # monocular runs: a revisited keyframe is reused only when the frame's position through it agrees with its
    # position through the current keyframe within this fraction of the keyframe policy's translation bound
    # (kf_translation_ratio x median depth); the SE(3) loop factor of a reuse cannot absorb a scale drift between
    # the two parts of the map (docs/vo.md "Keyframe reuse in monocular runs"); 0: no reuse in monocular runs
    mono_reuse_agreement: float = 0.25
    rolling_shutter_ms: float | None = None  # camera readout, first row to last (None: the source's camera; 0: off)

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
        "mono_reuse_agreement": NON_NEGATIVE,
        "rolling_shutter_ms": NON_NEGATIVE, "spread_corrections": one_of("monocular", "all", "off"),
    }

    def validate(self) -> str | None:
        """The cross-field problem of these settings, or None (run by merge_config)."""
        if self.depth_min >= self.depth_max:
            return f"depth_min {self.depth_min:g} must be below depth_max {self.depth_max:g}"
        return None

