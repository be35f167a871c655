# Step 1 of 4 of the recipe that made the shipped deepmatcher-cpu-v4 (docs/model_card.md, "Reproducing v4 from
# scratch"): v1, from random weights. Run it to step 541 (v2 started there):
#   python -m apps.cli train --config configs/train_cpu.yaml --out runs/cpu --max-steps 541
# CPU preset (deepmatcher-cpu) on 2 cores: 320x240, batch 4, fp32 (see train.amp), coarse + fine losses from the start.
# Homography pairs of real photos plus synthetic RGB-D scenes (ScanNet layout) with real parallax.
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
  mix: {homography: 0.3, rgbd: 0.7}
optim:
  lr: 6.0e-4
  weight_decay: 0.1
  clip: 0.5
  schedule: cosine
  warmup_steps: 100
  warmup_start: 0.1
  total_steps: 20000
  min_lr_ratio: 0.05
train:
  device: cpu
  amp: none  # fp32 as trained (the v1-v4 host was AVX2-only); on the session-9 AMX host bf16 autocast measured no faster per step (docs/model_card.md)
  threads: 2
  ckpt_every_min: 5
  val_every: 200
  val_pairs: 16
  log_every: 10
