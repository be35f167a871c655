# Second wide-baseline round (issue #20, session 10): continue deepmatcher-cpu-v5 with the cosine actually annealed.
# v5 (configs/train_cpu_wide.yaml) was stopped at step 128 of a 260-step cosine, lr still 6.0e-5 (60 % of peak).
# This run starts from v5's file, peak lr 6e-5 (where v5 stopped), 8-step warm-up, cosine to 10 % over 260 steps,
# chosen from the measured step time (14 s/step fp32, 1 thread, 2-core AMD EPYC) so that the schedule completes
# in the 86 min budget (it did: 260 steps in 56 min). Data: v5's 12 scenes (seeds 300-311, --turn-rate 30) plus
# 12 new ones with more rotation (seeds 312-323, --turn-rate 45), in both RGB-D sources; mix and the rgbd_wide
# sampler as v5; data seed 10.
# fp32: on the AVX2-only EPYC (no amx_bf16 / avx512_bf16) bf16 autocast measured 12x slower per step (model card).
# threads: 1 (the machine's other core is shared).
# Result (session 10): measured, not shipped; v5 stays the default (docs/model_card.md, "Session 10").
# From a fresh clone (the scenes are git-ignored; ~5 s a scene on an idle core):
#   for s in $(seq 300 311); do dm-vo synth work_data/synth/wide/scene_$s --format scannet --frames 90 \
#       --size 320x240 --seed $s --textures photos --turn-rate 30 --quiet; done
#   for s in $(seq 312 323); do dm-vo synth work_data/synth/wide/scene_$s --format scannet --frames 90 \
#       --size 320x240 --seed $s --textures photos --turn-rate 45 --quiet; done
#   for s in 900 901 902 903; do dm-vo synth work_data/synth/val/scene_$s --format scannet --frames 60 \
#       --size 320x240 --seed $s --textures photos --quiet; done
#   python -m apps.cli train --config configs/train_cpu_wide2.yaml --out runs/cpu_wide2 --time-budget 86
#   (resume after a stop: the same command with --resume; the data order is a function of the step)
#   python -m matcher.train.export runs/cpu_wide2/last.pt --name deepmatcher-cpu-wide2-c1 --weights-dir /tmp/h10/export
model:
  preset: deepmatcher-cpu
  init: matcher/weights/deepmatcher-cpu-v5.pt
data:
  size: [320, 240]
  batch_size: 4
  seed: 10  # a new sample order and augmentations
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
  mix: {homography: 0.25, rgbd: 0.25, rgbd_wide: 0.5}
optim:
  lr: 6.0e-5
  weight_decay: 0.1
  clip: 0.5
  schedule: cosine
  warmup_steps: 8
  warmup_start: 0.1
  total_steps: 260
  min_lr_ratio: 0.1
train:
  device: cpu
  amp: none
  threads: 1
  ckpt_every_min: 5
  val_every: 40
  val_pairs: 4
  log_every: 5
  ema_decay: 0.98
