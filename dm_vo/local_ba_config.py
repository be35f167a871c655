"""``LocalBAConfig``: the settings of the local bundle adjustment (``dm_vo.local_ba``) and of tracking frames against
its landmarks (``configs/vo.yaml`` section ``local_ba``)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from dm_vo.config_merge import NON_NEGATIVE, POSITIVE, above, at_least, one_of


@dataclass
class LocalBAConfig:
    """Sliding-window bundle adjustment (``configs/vo.yaml`` section ``local_ba``)."""

    enabled: bool = False
    # on in monocular runs even when not enabled, with a matcher whose keypoints persist (sift/orb/xfeat; measured
    # 2.1 % -> 0.3 % of the path; DeepMatcher with symmetric_anchor, the VO adapter's default, or symmetric_fine
    # false, whose keyframe keypoints are then its token centres; not with the plain symmetric midpoint; docs/vo.md)
    monocular: bool = True
    # on in RGB-D runs even when not enabled, with such a matcher (session 13, SIFT with the motion prior: TUM fr1
    # xyz 6.56 -> 6.30 mm, held-out fr1 xyz 300-539 5.72 -> 4.67, 540-797 5.41 -> 4.39, seed-11 loop 13.2 -> 7.6,
    # bundled sample 4.28 -> 2.87; synthetic seed 3 3.44 -> 3.65; docs/vo.md)
    rgbd: bool = True
    window: int = 8  # newest keyframes optimised (older ones that see their landmarks are held fixed) ...
    # ... in monocular runs this many instead (0: window). A wide monocular window keeps the early keyframes in the
    # solve and the scale they set: session 30, SIFT, 40 gave TUM fr1 xyz seven draws 13.8 -> 10.1 mm mean and
    # fr1/rpy every 3rd frame 44.7 -> 32.4 mm, but seven synthetic draws got worse (median 14.9 -> 19.1 mm, one lost
    # tracking: 408.7 mm) and the BA share of the loop on fr1 xyz rose 7 -> 12 % (docs/vo.md "A wide monocular
    # window"): off by default
    mono_window: int = 0
    cell_px: float = 2.0  # track grid cell (pixels)
    merge_px: float = 1.5  # keypoints of one image closer than this are one observation (detector-free jitter)
    min_views: int = 2
    max_landmarks: int = 800  # longest tracks first (bounds the cost) ...
    # ... and every window keyframe keeps at least this many of its own longest tracks (added beyond max_landmarks
    # where the longest ones leave it fewer): otherwise a new keyframe, whose tracks are still short, gets too few
    # observations in a wide window to be refined (0: longest first only)
    keyframe_landmarks: int = 100
    kernel: str = "cauchy"  # cauchy | huber (cauchy: redescending, a wrong match inside the gates pulls less)
    kernel_k: float = 1.0  # on the whitened residual (sigma units)
    sigma_px: float = 1.0  # projection noise
    # Blurred keyframes, RGB-D runs: their projection sigma is sigma_px x (median / own sharpness) ** blur_sigma_power,
    # at most blur_sigma_max (sharpness: variance of the Laplacian, median over the recent keyframes; 0 = off;
    # monocular runs keep sigma_px: there it raised the error, synthetic 0.20 % -> 0.40 % of the path)
    blur_sigma_power: float = 1.0  # session 15, SIFT RGB-D: synthetic seed 3 3.65 -> 3.48 mm, TUM fr1 xyz 6.30 -> 6.04
    blur_sigma_max: float = 4.0
    depth_sigma: float = 0.003  # RGB-D depth noise at 1 m (metres), scaled by z^2
    # RGB-D: a point-to-plane ICP between the depth images of every keyframe pair with matches
    # (dm_vo.geometry.icp), a BetweenFactorPose3 on the directions the surfaces constrain (depth does not blur)
    icp: bool = True
    icp_effective_points: float = 500.0  # the ICP information counts at most this many independent points
    icp_max_condition: float = 100.0  # directions constrained this much worse than the best are left to the BA
    icp_kernel_k: float = 3.0  # Cauchy kernel on the whitened 6-D ICP error
    icp_max_correction_m: float = 0.03  # an ICP result further than this from the start pose is not used ...
    icp_max_correction_deg: float = 2.0  # ... nor one rotated further than this
    icp_min_inlier_fraction: float = 0.5  # ... nor one with fewer source points associated
    # A pose-graph edge of a keyframe pair whose ICP agrees with the solve (whitened squared error at most this)
    # adds the ICP information to its sigmas: the edge is then as certain as the surfaces make it
    icp_consistent_chi2: float = 16.8  # chi-square, 6 degrees of freedom, 99 %
    icp_edge_sigma_scale: float = 0.2  # ... and its sigmas shrink by this (the BA's pose then outweighs the pair's)
    min_tri_angle_deg: float = 1.0  # monocular landmark initialisation
    # monocular: the landmarks start from the sparse structure of a keyframe that observes them (the depth the
    # frontend tracks with) where it agrees with the observations as well as a triangulation with the current
    # poses; tracks too parallel to triangulate still stay out (starting them too measured worse on fr1/rpy).
    # Session 26, SIFT monocular: synthetic seed 3 10.96 -> 5.68 mm, TUM fr1 xyz 0-239 24.5 -> 23.0 mm, bundled
    # sample 4.31 -> 4.07 mm, fr2 desk 3.04 -> 3.04 mm, fr1/rpy mean of six draws 42.9 -> 36.8 mm (docs/vo.md)
    structure_init: bool = True
    init_gate_px: float = 15.0  # observations reprojecting worse than this at the start are left out
    outlier_px: float = 3.0  # the last gate: observations reprojecting worse than this are left out of the final solve
    gate_shrink: float = 2.5  # the gate is divided by this after each solve, down to outlier_px (one solve per step)
    max_iters: int = 10  # Levenberg-Marquardt iterations per solve
    rel_error_tol: float = 1e-3  # ... which stops once the cost falls by less than this fraction
    min_observations: int = 30  # a window keyframe with fewer observations is held fixed
    fixed_sigma: float = 1e-6  # prior on the fixed poses
    scale_sigma: float = 1e-3  # monocular, one fixed pose: relative sigma of the distance held to the next keyframe
    weak_prior_sigma_rot: float = 0.1  # rad, prior on the optimised poses at their current estimate
    weak_prior_sigma_trans: float = 0.5  # map units
    edge_sigma_scale: float = 0.5  # pose-graph edges from the BA: sigmas_from_inliers(shared landmarks) x this
    mono_edge_sigma_scale: float = 0.2  # ... in monocular runs (their pairwise edges carry the two-view scale drift)
    # monocular: when a keyframe's sparse structure takes the refined landmarks, the frames already tracked against
    # it are rescaled by the same depth ratio (their translations were measured in the old structure's units)
    rescale_frames: bool = True
    # Rolling-shutter cameras (frontend.rolling_shutter_ms, TUM fr1): each observation of a keyframe with a known
    # velocity is moved to the keyframe's timestamp (at its depth, else its landmark's start depth) before the
    # solve, for keyframes with depth (rgbd), every keyframe (all) or none (none). Session 23, none -> rgbd: TUM
    # fr1/rpy RGB-D SIFT 15.2 -> 13.7 mm but DeepMatcher 10.8 -> 13.0, fr1 xyz SIFT 6.29 -> 6.36, DeepMatcher
    # 4.76 -> 4.72; none -> all, monocular fr1/rpy SIFT 29.6 -> 22.5 mm, DeepMatcher frames 0-119 16.6 -> 31.3 mm
    # and a lost frame. Mixed on real frames (synthetic 16.4 -> 11.6 mm): off by default
    rolling_shutter: str = "none"
    # Tracking frames against the window's landmarks (dm_vo.tracking.local_map), when the BA is enabled.
    track_local_map: bool = True
    track_with_structure: bool = True  # matches without a landmark keep the keyframe's own structure point
    track_min_landmarks: int = 30  # fewer matches with a landmark: the keyframe-structure pose is kept
    track_assoc_px: float = 1.5  # a matched keyframe keypoint takes the landmark observed within this distance
    track_reproj_px: float = 1.0  # PnP RANSAC inlier threshold and final gate
    track_sigma_px: float = 1.0  # motion-only refinement: projection noise
    track_kernel_k: float = 1.0  # ... Cauchy kernel width (sigma units)
    track_max_iters: int = 10  # ... Levenberg-Marquardt iterations (0: PnP's own LM pose)
    # RGB-D with icp: a tracking frame's depth ICP against its keyframe, fused with the landmarks' projections
    # where the two agree (dm_vo.tracking.local_map.PosePrior)
    track_icp: bool = True
    track_icp_chi2: float = 16.8  # ... agree: squared Mahalanobis distance under both covariances (6 dof, 99 %)
    track_icp_max_points: int = 5000  # the frame's depth points per ICP level (a regular subsample beyond)
    track_icp_levels: int = 1  # ... its pyramid levels and Gauss-Newton iterations (it starts from the landmarks'
    track_icp_iterations: int = 4  # pose, a few millimetres off, where a keyframe pair starts centimetres off)

    RANGES: ClassVar[dict] = {  # checked by dm_vo.config_merge.merge_config
        "window": at_least(2), "mono_window": NON_NEGATIVE, "cell_px": POSITIVE, "merge_px": NON_NEGATIVE,
        "min_views": at_least(2),
        "max_landmarks": at_least(1), "keyframe_landmarks": NON_NEGATIVE, "kernel": one_of("cauchy", "huber"),
        "kernel_k": POSITIVE, "sigma_px": POSITIVE,
        "blur_sigma_power": NON_NEGATIVE, "blur_sigma_max": at_least(1.0),
        "depth_sigma": POSITIVE, "icp_effective_points": POSITIVE, "icp_max_condition": above(1.0),
        "icp_kernel_k": POSITIVE, "icp_max_correction_m": POSITIVE, "icp_max_correction_deg": POSITIVE,
        "icp_min_inlier_fraction": NON_NEGATIVE, "icp_consistent_chi2": POSITIVE, "icp_edge_sigma_scale": POSITIVE,
        "rolling_shutter": one_of("rgbd", "all", "none"),
        "min_tri_angle_deg": NON_NEGATIVE, "init_gate_px": POSITIVE, "outlier_px": POSITIVE,
        "gate_shrink": above(1.0),
        "max_iters": at_least(1), "rel_error_tol": POSITIVE, "min_observations": at_least(3),
        "fixed_sigma": POSITIVE, "scale_sigma": POSITIVE,
        "weak_prior_sigma_rot": POSITIVE, "weak_prior_sigma_trans": POSITIVE, "edge_sigma_scale": POSITIVE,
        "mono_edge_sigma_scale": POSITIVE, "track_min_landmarks": at_least(4), "track_assoc_px": NON_NEGATIVE,
        "track_reproj_px": POSITIVE,
        "track_sigma_px": POSITIVE, "track_kernel_k": POSITIVE, "track_max_iters": NON_NEGATIVE,
        "track_icp_chi2": POSITIVE,
        "track_icp_max_points": at_least(100), "track_icp_levels": at_least(1),
        "track_icp_iterations": at_least(1),
    }

    def validate(self) -> str | None:
        """The cross-field problem of these settings, or None (run by merge_config)."""
        if self.mono_window == 1:
            return "mono_window 1: must be 0 (the window's size) or at least 2"
        return None
