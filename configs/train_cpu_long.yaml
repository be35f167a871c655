# A long wide-baseline run (issue #20, session 15), meant to span several sessions: the 500-step continuations of
# v5 (sessions 10-12) moved the held-out validation by less than its noise, and v5 itself was 128 steps at lr 1e-4.
# This run keeps v5's peak lr (1e-4), anneals over 3,000 steps and doubles the scenes: v5's 24 (seeds 300-323) plus
# 12 faster ones (seeds 324-335, --speed 0.6: more translation, so more scale change at gaps of 10-60 frames) and
# 12 with more turning and clutter (seeds 336-347, --speed 0.5 --turn-rate 60 --objects 16). Mix as v5's with the
# wide share raised: homography 0.2 / rgbd 0.2 / rgbd_wide 0.6. No SfM pairs (sessions 11-12: they cost ScanNet).
# EMA 0.99 (a longer run). Steps 0-1,758 ran in fp32 (Xeon / EPYC without bf16 units: bf16 4.9-12x slower);
# session 19's EPYC with AVX512-BF16 measured bf16 autocast 3.2x faster per step and ran 1,758-3,000 in bf16.
# amp: auto picks bf16 only where a bf16 matmul is measured faster (matcher.train.trainer.resolve_amp).
# The shipping rule (written before the run: docs/model_card.md "Session 15") is judged once, at step 3000.
# From a fresh clone (the scenes are git-ignored; ~5 s a scene on an idle core):
#   the scenes of configs/train_cpu_wide2.yaml (seeds 300-323 and the val scenes 900-903), then
#   for s in $(seq 324 335); do dm-vo synth work_data/synth/wide/scene_$s --format scannet --frames 90 \
#       --size 320x240 --seed $s --textures photos --speed 0.6 --turn-rate 30 --quiet; done
#   for s in $(seq 336 347); do dm-vo synth work_data/synth/wide/scene_$s --format scannet --frames 90 \
#       --size 320x240 --seed $s --textures photos --speed 0.5 --turn-rate 60 --objects 16 --quiet; done
#   python -m apps.cli train --config configs/train_cpu_long.yaml --out runs/cpu_long --time-budget 150
#   (each later session: the same command with --resume; the data order is a function of the step)
#   On another machine (no runs/cpu_long/last.pt): at the end of each session
#   python -m matcher.train.carry runs/cpu_long/last.pt carry/cpu_long.pt (committed), and the next session
#   python -m apps.cli train --config configs/train_cpu_long.yaml --out runs/cpu_long --carry carry/cpu_long.pt \
#       --time-budget 150 (session 16: the session-15 checkpoint was lost with its machine; restarted from step 0)
#   python -m matcher.train.export runs/cpu_long/last.pt --name deepmatcher-cpu-long-c1 --weights-dir /tmp/export
model:
  preset: deepmatcher-cpu
  init: matcher/weights/deepmatcher-cpu-v5.pt
data:
  size: [320, 240]
  batch_size: 4
  seed: 15  # a new sample order and augmentations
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
  rgbd_wide_roots: [work_data/synth/wide/scene_300, work_data/synth/wide/scene_301, work_data/synth/wide/scene_302,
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
  rgbd_wide_val_roots: [work_data/synth/val]
  rgbd_wide: {overlap_range: [0.1, 0.8], gap_range: [10, 60], depth_check: 0.05}
  mix: {homography: 0.2, rgbd: 0.2, rgbd_wide: 0.6}
optim:
  lr: 1.0e-4
  weight_decay: 0.1
  clip: 0.5
  schedule: cosine
  warmup_steps: 20
  warmup_start: 0.1
  total_steps: 3000
  min_lr_ratio: 0.1
train:
  device: cpu
  amp: auto
  threads: 1
  ckpt_every_min: 5
  val_every: 100
  val_pairs: 4
  log_every: 10
  ema_decay: 0.99
