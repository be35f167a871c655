# dm-vo run: visual odometry configuration. Every key is optional; missing keys keep the defaults of
# dm_vo.vo_runner.VOConfig (this file lists them all). Use with: dm-vo run SOURCE --config my_vo.yaml
#
# matcher: auto (DeepMatcher where it runs fast, on a GPU or a CPU with bf16 matrix units, and the shipped
#   weights are listed as validated for VO in dm_vo.matchers.auto.VO_VALIDATED_WEIGHTS, else sift; the run's
#   first line says which and why; docs/vo.md "Automatic matcher choice"), sift, deepmatcher, orb or xfeat; matcher_options go to
#   the matcher chosen (VO defaults for sift: contrast_threshold 0.01, see dm_vo.vo_runner.VO_MATCHER_DEFAULTS;
#   deepmatcher: resolution, input_scale (1: a finer token grid measured worse on TUM fr1, docs/vo.md), fine_passes,
#   symmetric_anchor, subpixel: true | {window_px: 15, ...} for the photometric
#   refinement of its matches, off by default: measured no better in VO, docs/vo.md; covisible: true matches the
#   crops of a pair's confident matches again, off by default, measured on pairs only: docs/matcher.md).
# frontend: keyframe policy (kf_*), tracking loss (min_track_inliers, max_lost_frames, blank_std, blur_ratio),
#   depth use, monocular initialisation and triangulation, relocalization (reloc_*): a frame no recent
#   keyframe tracks is relocalized against ALL earlier keyframes (global-descriptor retrieval of the
#   reloc_candidates best, then matching + PnP, verified by reloc_min_inliers and reloc_min_inlier_ratio of the
#   matches); on success tracking resumes in the same segment with a real factor. Only after max_lost_frames
#   failures does a new segment start; its keyframes keep retrieving old keyframes to reconnect. Old keyframes
#   are read back from map.db, reloc_cache_keyframes of them stay loaded (LRU). reloc_verify_after_gap: the
#   first frame after skipped/lost ones must pass the same verification to be tracked. reuse_keyframes: a frame
#   that would become a keyframe first tries the reuse_candidates old keyframes nearest its pose; one that tracks
#   it (same verification, inside the keyframe policy) becomes the current keyframe again, joined to the last by
#   a loop factor, so a revisited path adds no keyframes (needs relocalize); in monocular runs only when the
#   frame's position through the old keyframe agrees with its position through the current one within
#   mono_reuse_agreement of the keyframe policy's translation bound (0: no reuse in monocular runs).
#   spread_corrections (monocular | all | off): the frames between two keyframes take the share of the later
#   keyframe's final correction (local BA, pose graph) their time gives them, so the trajectory does not step at
#   keyframes (docs/vo.md).
# two_view: essential matrix (method prosac|magsac|ransac on confidence-sorted matches, threshold in pixels,
#   confidence-weighted refinement, rotation/planar degeneracy thresholds).
# pnp: PnP RANSAC + LM against the keyframe's depth or triangulated points.
# graph: GTSAM pose graph (robust kernels huber|cauchy|none, iSAM2 extra updates, final batch, sigma floors,
#   loop chi2 consistency check of the final batch).
# rerun: recording.rrd content (trajectory and keyframes logged as segment entities of strip_segment_points,
#   so each frame re-logs at most one segment; image_every N: the recording's RSS grows ~2-4 MB per 1000 logged
#   images, so raise it for very long runs; docs/vo.md "Performance"). map: map.db content. loop_closure: optional loop detector (dm_vo.reloc).
matcher: auto
matcher_options: {}
frontend:
  recent_keyframes: 2
  kf_min_inliers: 100
  kf_inlier_ratio: 0.5
  kf_parallax_deg: 4.0
  kf_rotation_deg: 12.0
  kf_translation_ratio: 0.12
  min_track_inliers: 20
  max_lost_frames: 3
  rescue_from_previous: true  # untracked frame: the tracked frame before it becomes a keyframe and is tried first
  blank_std: 3.0
  blur_ratio: 0.1
  use_depth: true
  depth_min: 0.05
  depth_max: 50.0
  # Per-frame depth validity: below this fraction of pixels finite and in [depth_min, depth_max] a frame's depth
  # is not usable (NaN/inf, all zero, wrong unit). Until the first keyframe such frames start a monocular run
  # (RGB-D from the first frame with usable depth); in an RGB-D run they are tracked against depth keyframes and
  # become keyframes with triangulated metric points; they cannot start a segment (reported as lost).
  min_depth_fraction: 0.1
  mono_init_parallax_deg: 2.0
  mono_init_max_frames: 60
  mono_init_baseline: 1.0
  mono_min_tri_angle_deg: 0.7
  mono_ratio_parallax_deg: 180.0
  assoc_radius_px: 1.5
  spread_corrections: monocular
  min_structure_points: 20
  refine_tracking: false
  scale_seed_points: 300
  direct_pnp: true  # RGB-D tracking frames: pose from PnP RANSAC alone (E only for keyframe edges)
  direct_pnp_reproj_px: 1.0
  relocalize: true
  reloc_candidates: 3
  reloc_min_inliers: 40
  reloc_min_inlier_ratio: 0.25
  reloc_min_score: 0.0
  reloc_cache_keyframes: 4
  reloc_verify_after_gap: true
  reuse_keyframes: true
  reuse_candidates: 3
  mono_reuse_agreement: 0.25
  # Rolling-shutter readout of the camera, first row to last, in ms: each keypoint is moved to the frame's timestamp
  # with the camera's velocity (from the neighbouring tracked poses) before PnP. null: the source's camera (TUM fr1:
  # 27, measured; other sources 0); 0: global shutter. `dm-vo run --rolling-shutter MS` sets it. docs/vo.md.
  rolling_shutter_ms: null
two_view:
  method: prosac
  threshold_px: 1.0
  confidence: 0.9999
  max_iters: 5000
  min_matches: 12
  min_inliers: 12
  refine: true
  refine_iters: 6
  refine_max_points: 400
  huber_px: 1.0
  rotation_parallax_deg: 0.1
  gric_sigma_px: 0.7
  min_spread_px: 8.0
pnp:
  reproj_px: 2.0
  iterations: 300
  confidence: 0.999
  min_inliers: 12
  refine: true
  ransac_max_points: 400
graph:
  robust: huber
  robust_k: 1.345
  loop_robust: cauchy
  loop_robust_k: 1.0
  isam_extra_updates: 2
  relinearize_threshold: 0.01
  relinearize_skip: 1
  final_batch: true
  batch_max_iters: 100
  prior_sigma: 1.0e-06
  min_sigma_rot: 0.0002
  min_sigma_trans: 0.0002
  max_sigma_rot: 0.2
  max_sigma_trans: 1.0
  weak_link_sigma_rot: 1.0
  weak_link_sigma_trans: 10.0
  loop_max_chi2: 22.46
  loop_check_rounds: 3
rerun:
  enabled: true
  image_every: 1
  image_max_width: 640
  jpeg_quality: 75
  strip_every: 10
  max_strip_points: 5000
  strip_segment_points: 200
  batch_seconds: 5.0
map:
  descriptors: true
  jpeg_quality: 90
loop_closure:
  enabled: false
  options: {}
# local_ba: sliding-window bundle adjustment after every new keyframe (dm_vo.local_ba, docs/vo.md "Local bundle
#   adjustment"). The inlier matches of the keyframe edges become multi-view tracks (cell_px grid, merge_px: keypoints
#   of one image this close are one observation); the newest `window` keyframes (`mono_window` in monocular runs; 0, the
#   default: window) are optimised, the older ones that see their landmarks held fixed. Projection factors (sigma_px)
#   and, with depth, range factors (depth_sigma x z^2 at depth z) under a robust kernel (cauchy|huber, kernel_k); gates
#   from init_gate_px down to outlier_px (each solve at most max_iters Levenberg-Marquardt iterations, stopping at
#   rel_error_tol); at most max_landmarks (longest tracks first), topped up so that every window keyframe keeps
#   keyframe_landmarks of its own. Monocular with a single fixed pose: its distance to the next keyframe is held
#   (scale_sigma, relative). Results enter the pose graph as edges between consecutive keyframes, sigmas from the shared
#   landmarks x edge_sigma_scale (mono_edge_sigma_scale in monocular runs). min_observations: a window keyframe seen by
#   fewer is left out of the solve.
#   enabled: on in every run; monocular / rgbd: on in monocular / RGB-D runs (the mode the first frame fixes)
#   even when enabled is false, with a matcher whose keypoints persist across pairs (sift, orb, xfeat; DeepMatcher
#   with its default symmetric_anchor, which keeps a keyframe's keypoints on its token centres in every pair, not
#   with matcher_options {symmetric_anchor: false}; docs/vo.md "DeepMatcher tracks"). Both default to true: off
#   entirely is {enabled: false, monocular: false, rgbd: false}. gate_shrink: the gate is divided
#   by this after each solve (2.5: 15 -> 6 -> 3 px, three solves). rescale_frames: monocular, a keyframe whose
#   sparse structure takes the refined landmarks rescales the frames already tracked against it by the same depth
#   ratio. structure_init: monocular, the landmarks the window triangulates start from the sparse structure of a
#   keyframe that observes them (the depth the frontend tracks with) where that agrees with the observations as well.
#   blur_sigma_power: in RGB-D runs a blurred keyframe's projection sigma is sigma_px x (median / own sharpness) **
#   this, at most blur_sigma_max (sharpness: variance of the Laplacian; median over the last 30 keyframes; 0 = off;
#   monocular runs keep sigma_px, where it measured worse).
#   track_local_map: tracking frames take their pose from the latest window's landmarks seen by their keyframe
#   (dm_vo.tracking.local_map: PnP RANSAC at track_reproj_px, then a motion-only refinement in GTSAM, track_sigma_px,
#   Cauchy track_kernel_k, track_max_iters); matches without a landmark keep the keyframe's own structure
#   (track_with_structure); with fewer than track_min_landmarks landmarks the keyframe-structure pose is kept.
#   track_icp (RGB-D, with icp): the tracking frame's depth ICP against its keyframe (gated like a keyframe pair's)
#   is fused into that refinement as a pose prior when the two poses agree under both covariances (squared
#   Mahalanobis distance <= track_icp_chi2); a prior that disagrees leaves the landmarks' pose alone. The ICP
#   starts from the landmarks' pose: track_icp_levels pyramid levels, track_icp_iterations Gauss-Newton iterations,
#   at most track_icp_max_points of the frame's depth points per level (one ICP per frame).
#   icp (RGB-D): a point-to-plane ICP between the depth images of each matched keyframe pair (dm_vo.geometry.icp)
#   becomes a BetweenFactorPose3 on the directions the surfaces constrain (its information counts at most
#   icp_effective_points points; directions icp_max_condition times weaker are left out), Cauchy icp_kernel_k
#   (widened with the gate); an ICP that corrects the start by more than icp_max_correction_m / _deg or associates
#   less than icp_min_inlier_fraction is not used. A pair whose ICP the solution agrees with (whitened error <=
#   icp_consistent_chi2) gets its information added to its pose-graph edge and the edge's sigmas times
#   icp_edge_sigma_scale. A noisy depth camera's ICP rarely agrees (TUM fr1: 1 of 425) and changes nothing there.
#   rolling_shutter: with a rolling-shutter camera (frontend.rolling_shutter_ms, TUM fr1) every observation of a
#   keyframe whose velocity is known is moved to the keyframe's timestamp before the solve (at its measured depth,
#   else at its landmark's start depth), so the window sees one camera pose per keyframe: rgbd (keyframes with
#   depth), all (monocular runs too) or none (default: on TUM fr1 it helped SIFT and hurt DeepMatcher, docs/vo.md).
local_ba:
  enabled: false
  monocular: true
  rgbd: true
  window: 8
  mono_window: 0
  cell_px: 2.0
  merge_px: 1.5
  min_views: 2
  max_landmarks: 800
  keyframe_landmarks: 100
  kernel: cauchy
  kernel_k: 1.0
  sigma_px: 1.0
  blur_sigma_power: 1.0
  blur_sigma_max: 4.0
  depth_sigma: 0.003
  icp: true
  icp_effective_points: 500.0
  icp_max_condition: 100.0
  icp_kernel_k: 3.0
  icp_max_correction_m: 0.03
  icp_max_correction_deg: 2.0
  icp_min_inlier_fraction: 0.5
  icp_consistent_chi2: 16.8
  icp_edge_sigma_scale: 0.2
  rolling_shutter: none
  min_tri_angle_deg: 1.0
  structure_init: true
  init_gate_px: 15.0
  outlier_px: 3.0
  gate_shrink: 2.5
  max_iters: 10
  rel_error_tol: 0.001
  min_observations: 30
  fixed_sigma: 1.0e-06
  scale_sigma: 0.001
  weak_prior_sigma_rot: 0.1
  weak_prior_sigma_trans: 0.5
  edge_sigma_scale: 0.5
  mono_edge_sigma_scale: 0.2
  rescale_frames: true
  track_local_map: true
  track_with_structure: true
  track_min_landmarks: 30
  track_assoc_px: 1.5
  track_reproj_px: 1.0
  track_sigma_px: 1.0
  track_kernel_k: 1.0
  track_max_iters: 10
  track_icp: true
  track_icp_chi2: 16.8
  track_icp_max_points: 5000
  track_icp_levels: 1
  track_icp_iterations: 4
# smoothing: at the end of a run every tracked frame's pose becomes a robust (Huber huber_k) measurement of a
#   GTSAM NavState (position_sigma, rotation_sigma_deg) and consecutive frames are joined by
#   ConstantVelocityFactor under a white-noise-acceleration model (accel_sigma; the attitude's random walk
#   rotation_rate_sigma_deg is loose, so rotations stay as measured), with a Huber kernel motion_kernel_k on the
#   motion factors so a real jolt is kept (0: Gaussian). Lengths are in scene depths (the keyframes' median
#   depth), so monocular maps of any scale are smoothed alike. Chains break at a new segment and at gaps above
#   max_gap_s; shorter than min_chain frames are left alone. trajectory.tum holds the smoothed frames, keyframes.tum
#   and map.db the pose graph's keyframes; summary.json ate.rmse_unsmoothed is the same run before it
#   (dm_vo.tracking.smoothing, docs/vo.md "Motion prior").
smoothing:
  enabled: true
  position_sigma: 0.003
  rotation_sigma_deg: 0.2
  accel_sigma: 0.2
  rotation_rate_sigma_deg: 60.0
  huber_k: 1.345
  motion_kernel_k: 0.5
  max_gap_s: 0.5
  min_chain: 3
  max_iters: 20
max_frames: 0
# Frames whose long side exceeds max_image_side pixels are downscaled (intrinsics and depth with them) with a
# warning, bounding memory and time per frame; 0 = never. Frames above 100 MPix are refused with an error.
max_image_side: 2048
