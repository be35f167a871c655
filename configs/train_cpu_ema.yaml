# Step 4 of 4 of the v4 recipe (docs/model_card.md, "Reproducing v4 from scratch"): v4, 676 steps (the session's
# 118-minute budget ended it there; --max-steps makes the stop independent of the machine's speed):
#   python -m apps.cli train --config configs/train_cpu_ema.yaml --out runs/cpu_ema --max-steps 676
#   python -m matcher.train.export runs/cpu_ema/last.pt --name deepmatcher-cpu-v4
# Fourth CPU phase (issue #7): continue deepmatcher-cpu-v3 with an EMA of the weights (train.ema_decay), the
# weights that validation scores and export ships. Session 3 measured ±4 AUC points between consecutive checkpoints
# of one run on the real evaluation sets; an EMA with a ~140-step half-life averages that noise away. A second,
# gentler cosine from 3e-4, and a larger share of the real multi-view teacher pairs.
#   python -m apps.build_teacher_pairs --photos ../shared/data/photos --out work_data/teacher   # once
#   python -m apps.cli train --config configs/train_cpu_ema.yaml --out runs/cpu_ema
# On a fresh machine (no runs/cpu_anneal), start from the v3 file instead:
#   git show 0b54812:matcher/weights/deepmatcher-cpu-v3.pt > v3.pt   # if it is no longer in the tree
#   python -m apps.cli train --config configs/train_cpu_ema.yaml --out runs/cpu_ema --set model.init=v3.pt
model:
  preset: deepmatcher-cpu
  init: runs/cpu_anneal/last.pt  # the v3 weights
data:
  size: [320, 240]
  batch_size: 4
  seed: 4  # new sample order and augmentations after the v3 runs (seed 0)
  photos_root: ../shared/data/photos
  val_fraction: 0.05
  rgbd_roots: [work_data/synth/train]
  rgbd_val_roots: [work_data/synth/val]
  teacher_root: work_data/teacher
  teacher_val_sets: [mv_bundler_et_kermit/kermit, stereo_middlebury_v3q]
  mix: {homography: 0.2, rgbd: 0.3, realmv: 0.5}
optim:
  lr: 3.0e-4
  weight_decay: 0.1
  clip: 0.5
  schedule: cosine
  warmup_steps: 20
  warmup_start: 0.1
  total_steps: 800
  min_lr_ratio: 0.02
train:
  device: cpu
  amp: none  # fp32 as trained (the v1-v4 host was AVX2-only); on the session-9 AMX host bf16 autocast measured no faster per step (docs/model_card.md)
  threads: 2
  ckpt_every_min: 5
  val_every: 100
  val_pairs: 16
  log_every: 10
  ema_decay: 0.995
