# Step 3 of 4 of the v4 recipe (docs/model_card.md, "Reproducing v4 from scratch"): v3, 700 steps:
#   python -m apps.cli train --config configs/train_cpu_anneal.yaml --out runs/cpu_anneal
# Annealing phase after configs/train_cpu_real.yaml (issue #7): start from its weights (model.init) and decay the
# learning rate to near zero over a short horizon; a touch more exact-geometry data (homography, rendered RGB-D)
# for sub-pixel fine offsets. Build the teacher pairs first:
#   python -m apps.build_teacher_pairs --photos ../shared/data/photos --out work_data/teacher
# Whole sets are held out for validation (data.teacher_val_sets), so the realmv val metric is on unseen scenes.
model:
  preset: deepmatcher-cpu
  init: runs/cpu_real/last.pt  # the v2 run's weights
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
  mix: {homography: 0.2, rgbd: 0.35, realmv: 0.45}
optim:
  lr: 4.0e-4
  weight_decay: 0.1
  clip: 0.5
  schedule: cosine
  warmup_steps: 20
  warmup_start: 0.1
  total_steps: 700
  min_lr_ratio: 0.02
train:
  device: cpu
  amp: none  # fp32 as trained (the v1-v4 host was AVX2-only); on the session-9 AMX host bf16 autocast measured no faster per step (docs/model_card.md)
  threads: 2
  ckpt_every_min: 5
  val_every: 100
  val_pairs: 16
  log_every: 10
