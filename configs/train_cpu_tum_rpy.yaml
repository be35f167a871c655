# Real RGB-D at wide baselines (issue #20, session 20): every continuation of v5 on the rendered scenes alone
# (sessions 10, 15-19) lowered ScanNet15; the issue asks for supervision with true geometry on real images. This run
# fine-tunes v5 with a real Kinect sequence as the wide source: TUM RGB-D fr1/rpy (CC BY 4.0; 723 frames, every 3rd
# kept -> 239 at 10 Hz, undistorted with the fr1 calibration, depth in mm, mocap poses slerped to the colour times;
# converted into the ScanNet layout in work_data/real/tum_fr1_rpy, not in git. From the TUM download (or the copy
# in github.com/jmstark/gpu_odometry@aec7c853, data/, the one used):
#   dm-vo convert rgbd_dataset_freiburg1_rpy work_data/real/tum_fr1_rpy --every 3
# (the session-20 run read a conversion made by a one-off script before `dm-vo convert` existed: the same poses to
# 1e-9 where the frames coincide, but it dropped the 7 frames without depth before taking every third: 239 frames
# against the command's 241). Depth reprojection checked: median relative residual 0.012 on 5 pairs 10-30 frames
# apart. Labels from depth and pose as LoFTR's on ScanNet, the occlusion check at 5 %, gaps 10-60 (1-6 s: fast
# roll/pitch/yaw, motion blur). The rendered scenes stay in the mix, sampled at wide baselines as well, so the run
# does not forget them: homography 0.2 / rendered wide 0.4 / real 0.4.
# Caveat: fr1/rpy films the same desk as fr1/xyz, the VO's development sequence; a matcher trained on it has seen
# that room, so its fr1/xyz VO numbers are same-room numbers. The matcher's evaluation sets (ScanNet pairs, TUM fr2
# desk, fr3 office) are other rooms.
# Rule (docs/model_card.md "Session 20"), judged once on the EMA at the last step.
#   python -m apps.cli train --config configs/train_cpu_tum_rpy.yaml --out runs/cpu_rpy --time-budget 45
model:
  preset: deepmatcher-cpu
  init: matcher/weights/deepmatcher-cpu-v5.pt
data:
  size: [320, 240]
  batch_size: 4
  seed: 20
  photos_root: ../shared/data/photos
  val_fraction: 0.05
  rgbd_roots: [work_data/synth/wide/scene_300, work_data/synth/wide/scene_301, work_data/synth/wide/scene_302,
               work_data/synth/wide/scene_303, work_data/synth/wide/scene_304, work_data/synth/wide/scene_305,
               work_data/synth/wide/scene_306, work_data/synth/wide/scene_307, work_data/synth/wide/scene_308,
               work_data/synth/wide/scene_309, work_data/synth/wide/scene_310, work_data/synth/wide/scene_311,
               work_data/synth/wide/scene_312, work_data/synth/wide/scene_313, work_data/synth/wide/scene_314,
               work_data/synth/wide/scene_315, work_data/synth/wide/scene_316, work_data/synth/wide/scene_317,
               work_data/synth/wide/scene_318, work_data/synth/wide/scene_319, work_data/synth/wide/scene_320,
               work_data/synth/wide/scene_321, work_data/synth/wide/scene_322, work_data/synth/wide/scene_323,
               work_data/synth/wide/scene_324, work_data/synth/wide/scene_325, work_data/synth/wide/scene_326,
               work_data/synth/wide/scene_327, work_data/synth/wide/scene_328, work_data/synth/wide/scene_329,
               work_data/synth/wide/scene_330, work_data/synth/wide/scene_331, work_data/synth/wide/scene_332,
               work_data/synth/wide/scene_333, work_data/synth/wide/scene_334, work_data/synth/wide/scene_335,
               work_data/synth/wide/scene_336, work_data/synth/wide/scene_337, work_data/synth/wide/scene_338,
               work_data/synth/wide/scene_339, work_data/synth/wide/scene_340, work_data/synth/wide/scene_341,
               work_data/synth/wide/scene_342, work_data/synth/wide/scene_343, work_data/synth/wide/scene_344,
               work_data/synth/wide/scene_345, work_data/synth/wide/scene_346, work_data/synth/wide/scene_347]
  rgbd_val_roots: [work_data/synth/val]
  rgbd_wide_roots: [work_data/real/tum_fr1_rpy]
  rgbd_wide_val_roots: [work_data/synth/val]
  rgbd: {overlap_range: [0.1, 0.8], gap_range: [10, 60], depth_check: 0.05}
  rgbd_wide: {overlap_range: [0.1, 0.8], gap_range: [10, 60], depth_check: 0.05}
  mix: {homography: 0.2, rgbd: 0.4, rgbd_wide: 0.4}
optim:
  lr: 5.0e-5
  weight_decay: 0.1
  clip: 0.5
  schedule: cosine
  warmup_steps: 20
  warmup_start: 0.1
  total_steps: 1000
  min_lr_ratio: 0.1
train:
  device: cpu
  amp: auto
  threads: 1
  ckpt_every_min: 5
  val_every: 100
  val_pairs: 4
  log_every: 10
  ema_decay: 0.98
