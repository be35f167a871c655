# Real RGB-D at the test sets' baselines too (issue #20, session 21). Session 20's fine-tune of v5 with one real
# Kinect sequence (TUM fr1/rpy, pairs 10-60 frames apart at 10 Hz, 1-6 s) was the first continuation whose ScanNet15
# did not fall (24.3 against 24.0), but TUM fr2 desk at gaps 10-19 (0.3-0.6 s at 30 Hz) lost 1.8: every real pair
# it saw was wider than that set. This run takes the same real scene at gaps 2-40 (0.2-4 s), so real pairs cover
# the TUM sets' baselines as well as ScanNet's, and gives them half the mix:
# - work_data/real/tum_fr1_rpy: TUM RGB-D fr1/rpy, 239 frames (source and checks: configs/train_cpu_tum_rpy.yaml;
#   `dm-vo convert rgbd_dataset_freiburg1_rpy work_data/real/tum_fr1_rpy --every 3`), CC BY 4.0. fr1/rpy films the
#   fr1/xyz desk: fr1/xyz VO numbers of a shipped result are same-room numbers.
# (A 7-Scenes redkitchen sequence found this session was taken out before any number was measured: issue #17's
# held-out real RGB-D sequence is 200 frames / 6.8 m of a 7-Scenes scene, which that sequence subsampled matches.)
# Mix homography 0.2 / rendered wide 0.3 / fr1/rpy 0.5; from v5, peak lr 5e-5, cosine over 1,200 steps, EMA 0.98.
# Rule (docs/model_card.md "Session 21"), written before the run, judged once on the EMA at the last step.
#   python -m apps.cli train --config configs/train_cpu_rpy2.yaml --out runs/cpu_rpy2 --time-budget 70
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
  rgbd_wide_roots: [work_data/real/tum_fr1_rpy]
  rgbd_wide_val_roots: [work_data/synth/val]
  rgbd: {overlap_range: [0.1, 0.8], gap_range: [10, 60], depth_check: 0.05}
  rgbd_wide: {overlap_range: [0.1, 0.9], gap_range: [2, 40], depth_check: 0.05}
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
