# Step 2 of 4 of the v4 recipe (docs/model_card.md, "Reproducing v4 from scratch"): v2, from step 1's weights,
# 366 steps:  python -m apps.cli train --config configs/train_cpu_real.yaml --out runs/cpu_real --max-steps 366
# configs/train_cpu.yaml plus real multi-view pairs with teacher pseudo-ground-truth (source realmv, issue #7).
# Build the pairs first: python -m apps.build_teacher_pairs --photos ../shared/data/photos --out work_data/teacher
# Whole sets are held out for validation (data.teacher_val_sets), so the realmv val metric is on unseen scenes.
model:
  preset: deepmatcher-cpu
  init: runs/cpu/last.pt  # step 1's weights (v1's run at step 541)
data:
  size: [320, 240]
  batch_size: 4
  seed: 0
  photos_root: ../shared/data/photos
  val_fraction: 0.05
  rgbd_roots: [work_data/synth/train]
  rgbd_val_roots: [work_data/synth/val]
  teacher_root: work_data/teacher
  teacher_val_sets: [mv_bundler_et_kermit/kermit, stereo_middlebury_v3q]
  mix: {homography: 0.15, rgbd: 0.35, realmv: 0.5}
optim:
  lr: 6.0e-4
  weight_decay: 0.1
  clip: 0.5
  schedule: cosine
  warmup_steps: 30
  warmup_start: 0.1
  total_steps: 20000
  min_lr_ratio: 0.05
train:
  device: cpu
  amp: none  # fp32 as trained (the v1-v4 host was AVX2-only); on the session-9 AMX host bf16 autocast measured no faster per step (docs/model_card.md)
  threads: 2
  ckpt_every_min: 5
  val_every: 100
  val_pairs: 16
  log_every: 10
