# Two real RGB-D scenes at wide baselines (issue #20, session 21). Session 20's fine-tune of v5 with one real Kinect
# sequence (TUM fr1/rpy) was the first continuation whose ScanNet15 did not fall (24.3 against 24.0) but lost 1.8 on
# TUM-wide; this run adds a second real room and gives the real pairs half the mix:
# - work_data/real/tum_fr1_rpy: TUM RGB-D fr1/rpy, 239 frames (see configs/train_cpu_tum_rpy.yaml for its source;
#   `dm-vo convert rgbd_dataset_freiburg1_rpy work_data/real/tum_fr1_rpy --every 3`), CC BY 4.0.
# - work_data/real/7scenes_redkitchen_tsdf: Microsoft 7-Scenes "redkitchen", one 1000-frame sequence (real Kinect v1,
#   the dataset's KinectFusion poses), every 3rd frame -> 334, depth registered to colour by the 585/525 rescale of
#   dm_vo.sources.sevenscenes. From github.com/andyzeng/tsdf-fusion-python@3f22a940 `data/` (the 7-Scenes frames it
#   ships): `dm-vo convert data work_data/real/7scenes_redkitchen_tsdf --every 3`. 7-Scenes is MSR non-commercial
#   research use only (as are most of ../shared/data/photos, which every shipped weight was trained on).
# Checked (median relative depth residual of pairs 10-30 frames apart / photometric error warped vs a random pose):
# fr1/rpy 0.012, 4.5 vs 17.3; redkitchen 0.007, 2.1 vs 26.5 consecutive, 13.5 vs 18.7 at 10-30 frames. Neither
# room is in an evaluation set (ScanNet pairs, TUM fr2 desk, fr3 office; 7-Scenes stairs is the relocalization
# benchmark's, another scene). fr1/rpy films the fr1/xyz desk: fr1/xyz VO numbers of a shipped result are same-room.
# Mix homography 0.2 / rendered wide 0.3 / real wide 0.5; from v5, peak lr 5e-5, cosine over 1,200 steps, EMA 0.98.
# Rule (docs/model_card.md "Session 21"), written before the run, judged once on the EMA at the last step.
#   python -m apps.cli train --config configs/train_cpu_real2.yaml --out runs/cpu_real2 --time-budget 55
model:
  preset: deepmatcher-cpu
  init: matcher/weights/deepmatcher-cpu-v5.pt
data:
  size: [320, 240]
  batch_size: 4
  seed: 21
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
  rgbd_wide_roots: [work_data/real/tum_fr1_rpy, work_data/real/7scenes_redkitchen_tsdf]
  rgbd_wide_val_roots: [work_data/synth/val]
  rgbd: {overlap_range: [0.1, 0.8], gap_range: [10, 60], depth_check: 0.05}
  rgbd_wide: {overlap_range: [0.1, 0.8], gap_range: [10, 60], depth_check: 0.05}
  mix: {homography: 0.2, rgbd: 0.3, rgbd_wide: 0.5}
optim:
  lr: 5.0e-5
  weight_decay: 0.1
  clip: 0.5
  schedule: cosine
  warmup_steps: 20
  warmup_start: 0.1
  total_steps: 1200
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
