# The paper's ScanNet recipe, paper-sized DeepMatcher (L=6) at 640x480: AdamW lr 6e-4 halved every 3 epochs,
# weight decay 0.1, clip 0.5. Needs a ScanNet export (SensReader layout) and LoFTR's pair index (point
# scannet_index / scannet_root at them). One epoch is taken as 30k steps of global batch 64 (LoFTR: 64 pairs/step).
# Multi-GPU: torchrun --nproc_per_node 8 -m apps.cli train --config configs/train_paper.yaml
model:
  preset: deepmatcher
data:
  size: [640, 480]
  batch_size: 8            # per GPU
  photos_root: null
  scannet_index: /data/scannet/index/train_pairs.txt
  scannet_root: /data/scannet/scannet_all
  mix: {scannet: 1.0}
  rgbd: {overlap_range: [0.4, 0.8]}
optim:
  lr: 6.0e-4
  schedule: step
  warmup_steps: 0
  step_every: 90000        # 3 epochs
  gamma: 0.5
  total_steps: 900000
train:
  device: cuda
  amp: bf16
  ckpt_every_min: 10
  val_every: 2000
  val_pairs: 64
