# Sixth CPU phase (issue #7): fine-tune deepmatcher-cpu-v4 at the evaluation resolution, 640x480.
# Why: every real-set number is measured at 640x480 (the ScanNet protocol's size), twice the 320x240 the earlier
# phases trained at, and resolution alone moves v4 a lot on real consecutive frames: TUM fr2/desk AUC@5/10/20
# 14.9 / 36.4 / 58.4 at 320x240 against 22.4 / 47.9 / 68.8 at 640x480 (session 6, apps/eval_matcher --size).
# Batch 2 at 640x480 costs about twice a 320x240 batch-4 step on the CPU (~22 s alone, up to 34 s shared), so the
# cosine horizon is the ~280 steps that fit the 110-minute budget; a lower peak lr and a shorter EMA than phase 5.
# Session 6 ran it for 271 steps: validation 0.8631 (v4) -> 0.8633, real-set AUC no better than v4, not shipped
# (docs/model_card.md, "Sixth CPU phase").
#   python -m apps.cli train --config configs/train_cpu_hr.yaml --out runs/cpu_hr --time-budget 110
model:
  preset: deepmatcher-cpu
  init: matcher/weights/deepmatcher-cpu-v4.pt
data:
  size: [640, 480]
  batch_size: 2
  seed: 6
  photos_root: ../shared/data/photos
  val_fraction: 0.05
  rgbd_roots: [work_data/synth/train]
  rgbd_val_roots: [work_data/synth/val]
  teacher_root: work_data/teacher
  teacher_val_sets: [mv_bundler_et_kermit/kermit, stereo_middlebury_v3q]
  mix: {homography: 0.3, rgbd: 0.2, realmv: 0.5}
optim:
  lr: 1.0e-4
  weight_decay: 0.1
  clip: 0.5
  schedule: cosine
  warmup_steps: 20
  warmup_start: 0.1
  total_steps: 280
  min_lr_ratio: 0.02
train:
  device: cpu
  amp: none  # AVX2-only host, no native bf16 (see train_cpu_ema.yaml)
  threads: 2
  ckpt_every_min: 5
  val_every: 100
  val_pairs: 16
  log_every: 10
  ema_decay: 0.99
