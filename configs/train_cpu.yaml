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
  amp: none  # this host is AVX2-only (no native bf16): bf16 autocast measured ~280 s/step vs fp32 far less; use bf16 only on bf16-capable CPUs/GPUs
  threads: 2
  ckpt_every_min: 5
  val_every: 200
  val_pairs: 16
  log_every: 10
