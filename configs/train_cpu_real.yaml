# configs/train_cpu.yaml plus real multi-view pairs with teacher pseudo-ground-truth (source realmv, issue #7).
# Build the pairs first: python -m apps.build_teacher_pairs --photos ../shared/data/photos --out work_data/teacher
# Whole sets are held out for validation (data.teacher_val_sets), so the realmv val metric is on unseen scenes.
model:
  preset: deepmatcher-cpu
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
  amp: none  # this host is AVX2-only (no native bf16): bf16 autocast measured ~280 s/step vs fp32 far less; use bf16 only on bf16-capable CPUs/GPUs
  threads: 2
  ckpt_every_min: 5
  val_every: 100
  val_pairs: 16
  log_every: 10
