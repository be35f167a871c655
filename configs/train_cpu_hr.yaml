# A fine-tune at the evaluation's resolution (issue #20, session 19): every DeepMatcher so far trained at 320x240
# and runs at 640x480 in the evaluation and the VO, with four times the coarse tokens; the same weights give a
# training loss 2.7x higher at 640x480 than at 320x240 on one scene rendered at both sizes (docs/model_card.md,
# "Session 19"). The long run's 48 scenes and mix, rendered again at 640x480; peak lr 5e-5 (v5's continuations
# used 6e-5), a 20-step warm-up, cosine over total_steps (set from the measured step time before the run), EMA 0.98.
# bf16 autocast where measured faster (amp: auto); a 640x480 step is ~9x a 320x240 one (19 s on one AVX512-BF16
# thread, 8.8 GB RSS at batch 4).
# From a fresh clone (the scenes are git-ignored; ~10 s a scene):
#   for s in $(seq 300 347); do  # the --turn-rate / --speed / --objects of configs/train_cpu_long.yaml's header
#       dm-vo synth work_data/synth/wide640/scene_$s --format scannet --frames 90 --size 640x480 --seed $s \
#           --textures photos ARGS --quiet; done   # 300-311 --turn-rate 30, 312-323 --turn-rate 45,
#                                                  # 324-335 --speed 0.6 --turn-rate 30,
#                                                  # 336-347 --speed 0.5 --turn-rate 60 --objects 16
#   for s in 900 901 902 903; do dm-vo synth work_data/synth/val640/scene_$s --format scannet --frames 60 \
#       --size 640x480 --seed $s --textures photos --quiet; done
#   python -m apps.cli train --config configs/train_cpu_hr.yaml --out runs/cpu_hr --time-budget 80
#   python -m matcher.train.export runs/cpu_hr/last.pt --name deepmatcher-cpu-hr-c1 --weights-dir /tmp/export
model:
  preset: deepmatcher-cpu
  init: matcher/weights/deepmatcher-cpu-v5.pt
data:
  size: [640, 480]
  batch_size: 4
  seed: 19  # a new sample order and augmentations
  photos_root: ../shared/data/photos
  val_fraction: 0.05
  rgbd_roots: [work_data/synth/wide640/scene_300, work_data/synth/wide640/scene_301, work_data/synth/wide640/scene_302,
               work_data/synth/wide640/scene_303, work_data/synth/wide640/scene_304, work_data/synth/wide640/scene_305,
               work_data/synth/wide640/scene_306, work_data/synth/wide640/scene_307, work_data/synth/wide640/scene_308,
               work_data/synth/wide640/scene_309, work_data/synth/wide640/scene_310, work_data/synth/wide640/scene_311,
               work_data/synth/wide640/scene_312, work_data/synth/wide640/scene_313, work_data/synth/wide640/scene_314,
               work_data/synth/wide640/scene_315, work_data/synth/wide640/scene_316, work_data/synth/wide640/scene_317,
               work_data/synth/wide640/scene_318, work_data/synth/wide640/scene_319, work_data/synth/wide640/scene_320,
               work_data/synth/wide640/scene_321, work_data/synth/wide640/scene_322, work_data/synth/wide640/scene_323,
               work_data/synth/wide640/scene_324, work_data/synth/wide640/scene_325, work_data/synth/wide640/scene_326,
               work_data/synth/wide640/scene_327, work_data/synth/wide640/scene_328, work_data/synth/wide640/scene_329,
               work_data/synth/wide640/scene_330, work_data/synth/wide640/scene_331, work_data/synth/wide640/scene_332,
               work_data/synth/wide640/scene_333, work_data/synth/wide640/scene_334, work_data/synth/wide640/scene_335,
               work_data/synth/wide640/scene_336, work_data/synth/wide640/scene_337, work_data/synth/wide640/scene_338,
               work_data/synth/wide640/scene_339, work_data/synth/wide640/scene_340, work_data/synth/wide640/scene_341,
               work_data/synth/wide640/scene_342, work_data/synth/wide640/scene_343, work_data/synth/wide640/scene_344,
               work_data/synth/wide640/scene_345, work_data/synth/wide640/scene_346, work_data/synth/wide640/scene_347]
  rgbd_val_roots: [work_data/synth/val640]
  rgbd_wide_roots: [work_data/synth/wide640/scene_300, work_data/synth/wide640/scene_301, work_data/synth/wide640/scene_302,
                    work_data/synth/wide640/scene_303, work_data/synth/wide640/scene_304, work_data/synth/wide640/scene_305,
                    work_data/synth/wide640/scene_306, work_data/synth/wide640/scene_307, work_data/synth/wide640/scene_308,
                    work_data/synth/wide640/scene_309, work_data/synth/wide640/scene_310, work_data/synth/wide640/scene_311,
                    work_data/synth/wide640/scene_312, work_data/synth/wide640/scene_313, work_data/synth/wide640/scene_314,
                    work_data/synth/wide640/scene_315, work_data/synth/wide640/scene_316, work_data/synth/wide640/scene_317,
                    work_data/synth/wide640/scene_318, work_data/synth/wide640/scene_319, work_data/synth/wide640/scene_320,
                    work_data/synth/wide640/scene_321, work_data/synth/wide640/scene_322, work_data/synth/wide640/scene_323,
                    work_data/synth/wide640/scene_324, work_data/synth/wide640/scene_325, work_data/synth/wide640/scene_326,
                    work_data/synth/wide640/scene_327, work_data/synth/wide640/scene_328, work_data/synth/wide640/scene_329,
                    work_data/synth/wide640/scene_330, work_data/synth/wide640/scene_331, work_data/synth/wide640/scene_332,
                    work_data/synth/wide640/scene_333, work_data/synth/wide640/scene_334, work_data/synth/wide640/scene_335,
                    work_data/synth/wide640/scene_336, work_data/synth/wide640/scene_337, work_data/synth/wide640/scene_338,
                    work_data/synth/wide640/scene_339, work_data/synth/wide640/scene_340, work_data/synth/wide640/scene_341,
                    work_data/synth/wide640/scene_342, work_data/synth/wide640/scene_343, work_data/synth/wide640/scene_344,
                    work_data/synth/wide640/scene_345, work_data/synth/wide640/scene_346, work_data/synth/wide640/scene_347]
  rgbd_wide_val_roots: [work_data/synth/val640]
  rgbd_wide: {overlap_range: [0.1, 0.8], gap_range: [10, 60], depth_check: 0.05}
  mix: {homography: 0.2, rgbd: 0.2, rgbd_wide: 0.6}
optim:
  lr: 5.0e-5
  weight_decay: 0.1
  clip: 0.5
  schedule: cosine
  warmup_steps: 20
  warmup_start: 0.1
  total_steps: 360  # 2 threads, bf16: 11.4 s a step measured (session 19) -> ~70 min of steps
  min_lr_ratio: 0.1
train:
  device: cpu
  amp: auto
  threads: 2
  ckpt_every_min: 5
  val_every: 50
  val_pairs: 4
  log_every: 10
  ema_decay: 0.98
