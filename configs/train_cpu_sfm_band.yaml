# Fifth wide-baseline round (issue #20, session 27): configs/train_cpu_sfm_coarse.yaml with one change, the SfM
# pairs' epipolar band (data.sfm.epipolar_ignore_px: 8). Their labels are sparse (37 % of tokens labelled after
# interpolating the SfM tracks, 23 % of a 320x240 crop), and the focal loss counts every entry of an unlabelled token
# as a negative, its true match included; with the band, an entry of two unlabelled tokens within 8 px (network
# input, 320x240) of the first one's epipolar line under the pair's true F is left out of the negatives
# (matcher.train.losses.epipolar_unknowns). Result (session 27): measured against the same run without the band,
# not shipped; v5 stays the default (docs/model_card.md, "Session 27"). Same start, seed, mix and schedule as
# sessions 11-12; bf16 autocast where it is faster (amp: auto; the 2-core EPYC with avx512_bf16 measured 3.2x,
# docs/model_card.md "Session 19").
# From a fresh clone: the synthetic scenes as in configs/train_cpu_wide2.yaml, the SfM pairs with
#   OMP_NUM_THREADS=1 python -m apps.build_teacher_pairs --sfm --threads 1 --out work_data/teacher_sfm
#   python -m apps.cli train --config configs/train_cpu_sfm_band.yaml --out runs/cpu_sfm_band --time-budget 85
#   (resume after a stop: the same command with --resume)
#   python -m matcher.train.export runs/cpu_sfm_band/last.pt --name deepmatcher-cpu-sfm-c3 --weights-dir /tmp/s27/export
model:
  preset: deepmatcher-cpu
  init: matcher/weights/deepmatcher-cpu-v5.pt
data:
  size: [320, 240]
  batch_size: 4
  seed: 11  # a new sample order and augmentations
  photos_root: ../shared/data/photos
  val_fraction: 0.05
  rgbd_roots: [work_data/synth/wide/scene_300, work_data/synth/wide/scene_301, work_data/synth/wide/scene_302,
               work_data/synth/wide/scene_303, work_data/synth/wide/scene_304, work_data/synth/wide/scene_305,
               work_data/synth/wide/scene_306, work_data/synth/wide/scene_307, work_data/synth/wide/scene_308,
               work_data/synth/wide/scene_309, work_data/synth/wide/scene_310, work_data/synth/wide/scene_311,
               work_data/synth/wide/scene_312, work_data/synth/wide/scene_313, work_data/synth/wide/scene_314,
               work_data/synth/wide/scene_315, work_data/synth/wide/scene_316, work_data/synth/wide/scene_317,
               work_data/synth/wide/scene_318, work_data/synth/wide/scene_319, work_data/synth/wide/scene_320,
               work_data/synth/wide/scene_321, work_data/synth/wide/scene_322, work_data/synth/wide/scene_323]
  rgbd_val_roots: [work_data/synth/val]
  rgbd_wide_roots: [work_data/synth/wide/scene_300, work_data/synth/wide/scene_301, work_data/synth/wide/scene_302,
                    work_data/synth/wide/scene_303, work_data/synth/wide/scene_304, work_data/synth/wide/scene_305,
                    work_data/synth/wide/scene_306, work_data/synth/wide/scene_307, work_data/synth/wide/scene_308,
                    work_data/synth/wide/scene_309, work_data/synth/wide/scene_310, work_data/synth/wide/scene_311,
                    work_data/synth/wide/scene_312, work_data/synth/wide/scene_313, work_data/synth/wide/scene_314,
                    work_data/synth/wide/scene_315, work_data/synth/wide/scene_316, work_data/synth/wide/scene_317,
                    work_data/synth/wide/scene_318, work_data/synth/wide/scene_319, work_data/synth/wide/scene_320,
                    work_data/synth/wide/scene_321, work_data/synth/wide/scene_322, work_data/synth/wide/scene_323]
  rgbd_wide_val_roots: [work_data/synth/val]
  rgbd_wide: {overlap_range: [0.1, 0.8], gap_range: [10, 60], depth_check: 0.05}
  sfm_root: work_data/teacher_sfm  # 292 SfM pairs; kermit's 41 held out (data.sfm_val_sets default)
  sfm: {max_edge: 48.0, epipolar_px: 2.0, epipolar_ignore_px: 8.0}
  mix: {homography: 0.2, rgbd: 0.2, rgbd_wide: 0.3, realsfm: 0.3}
optim:
  lr: 6.0e-5
  weight_decay: 0.1
  clip: 0.5
  schedule: cosine
  warmup_steps: 8
  warmup_start: 0.1
  total_steps: 520
  min_lr_ratio: 0.1
train:
  device: cpu
  amp: auto
  threads: 1
  ckpt_every_min: 5
  val_every: 40
  val_pairs: 4
  log_every: 5
  ema_decay: 0.98
  coarse_only_sources: [realsfm]
