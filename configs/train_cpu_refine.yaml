# Seventh CPU phase (issue #7): train the fine stage for the refinement inference runs at 640x480.
# Why: on the validation sources, running v4's FMM a second time on an image-1 window re-centred at its first
# estimate, and in both directions with the two correspondences averaged, lowers the median fine error by 16-27 %
# without any training (session 7, docs/matcher.md "Refinement passes"). Here the fine stage learns those passes:
# pass 2 regresses the remaining offset from the re-centred window, the reverse direction gets its own loss.
# The backbone, FTM and coarse stack stay fixed (coarse matches as v4's), so a step skips the backbone's backward.
# Session 7 ran it for 250 steps: validation fine error a little lower than v4 with the same passes, pose AUC not
# better (real-set sum 160.0 against v4's 160.8 with the passes), not shipped (docs/model_card.md, "Seventh CPU phase").
#   python -m apps.cli train --config configs/train_cpu_refine.yaml --out runs/cpu_refine --time-budget 85
model:
  preset: deepmatcher-cpu
  init: matcher/weights/deepmatcher-cpu-v4.pt
  overrides: {fine_passes: 2, symmetric_fine: true}
  freeze: [backbone, ftm, coarse_stack]
data:
  size: [640, 480]
  batch_size: 2
  seed: 7
  photos_root: ../shared/data/photos
  val_fraction: 0.05
  rgbd_roots: [work_data/synth/train]
  rgbd_val_roots: [work_data/synth/val]
  teacher_root: work_data/teacher
  teacher_val_sets: [mv_bundler_et_kermit/kermit, stereo_middlebury_v3q]
  # exact ground truth first: realmv's warp interpolates teacher matches (~1 px), too coarse to teach sub-pixel offsets
  mix: {homography: 0.5, rgbd: 0.4, realmv: 0.1}
optim:
  lr: 2.0e-4
  weight_decay: 0.1
  clip: 0.5
  schedule: cosine
  warmup_steps: 20
  warmup_start: 0.1
  total_steps: 250
  min_lr_ratio: 0.02
train:
  device: cpu
  amp: none  # AVX2-only host, no native bf16 (see train_cpu_ema.yaml)
  threads: 2
  ckpt_every_min: 5
  val_every: 125
  val_pairs: 16
  log_every: 10
  ema_decay: 0.99
