# Warm-up variant of train_cpu.yaml for when no RGB-D scenes exist yet: homography pairs only.
model:
  preset: deepmatcher-cpu
data:
  size: [320, 240]
  batch_size: 4
  photos_root: ../shared/data/photos
  mix: {homography: 1.0}
optim:
  lr: 6.0e-4
  warmup_steps: 100
  total_steps: 20000
train:
  device: cpu
  amp: none    # measured on this 2-core machine (no AVX-512): bf16 autocast is ~5x SLOWER than fp32 (slow_conv2d path)
  threads: 2
  ckpt_every_min: 5
  val_every: 200
  val_pairs: 16
