# Fifth CPU phase (issue #7): continue deepmatcher-cpu-v4 (the EMA at the end of runs/cpu_ema) with a second,
# lower cosine (1.5e-4 -> 3e-6) and the same EMA. Session 4 saw the real-frame gains arrive as the lr fell, and the
# mid-run EMA (step 400, lr still high) score below SIFT on TUM; a lower restart keeps the run in that regime.
# New data seed, so the sample order and augmentations differ from every earlier phase.
# Session 5 ran it for 666 steps (122 min): better than v4 on the synthetic pairs, not on the real sets, so it
# was not shipped (docs/model_card.md, "Fifth CPU phase").
#   python -m apps.cli train --config configs/train_cpu_ema2.yaml --out runs/cpu_ema2 --time-budget 122
# On a fresh machine start from the shipped v4 file instead of runs/cpu_ema:
#   ... --set model.init=matcher/weights/deepmatcher-cpu-v4.pt
model:
  preset: deepmatcher-cpu
  init: runs/cpu_ema/last.pt  # the v4 weights (its EMA)
data:
  size: [320, 240]
  batch_size: 4
  seed: 5
  photos_root: ../shared/data/photos
  val_fraction: 0.05
  rgbd_roots: [work_data/synth/train]
  rgbd_val_roots: [work_data/synth/val]
  teacher_root: work_data/teacher
  teacher_val_sets: [mv_bundler_et_kermit/kermit, stereo_middlebury_v3q]
  mix: {homography: 0.2, rgbd: 0.3, realmv: 0.5}
optim:
  lr: 1.5e-4
  weight_decay: 0.1
  clip: 0.5
  schedule: cosine
  warmup_steps: 20
  warmup_start: 0.1
  total_steps: 700
  min_lr_ratio: 0.02
train:
  device: cpu
  amp: none  # AVX2-only host, no native bf16 (see train_cpu_ema.yaml)
  threads: 2
  ckpt_every_min: 5
  val_every: 100
  val_pairs: 16
  log_every: 10
  ema_decay: 0.995
