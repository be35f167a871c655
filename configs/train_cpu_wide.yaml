# Wide-baseline fine-tune of deepmatcher-cpu-v4 (issue #20, session 9). v4 wins consecutive real frames and loses
# wide baselines (ScanNet, TUM at 10-19 frames apart) to XFeat+LighterGlue. This phase adds the `rgbd_wide` source:
# the same photo-textured synthetic RGB-D scenes, sampled at frame gaps 10-60 and overlap down to 0.1, with the
# occlusion check on (a coarse/fine label only where the destination depth agrees within 5 %;
# matcher/train/rgbd_data.py wide_rgbd_config). Homography and the usual 0.4-0.8-overlap RGB-D pairs keep their
# share so the consecutive-frame skill is kept. Real multi-view teacher pairs (realmv) are left out: rebuilding
# them takes ~50 min on the shared 2 cores (apps/build_teacher_pairs.py); add `teacher_root: work_data/teacher` and
# a realmv weight to the mix when they exist.
# fp32: on the 2-core Xeon with AMX, bf16 autocast measured the same s/step as fp32 with this trainer (model card).
# From a fresh clone (the scenes are git-ignored; ~5 s a scene on an idle core):
#   for s in $(seq 300 311); do dm-vo synth work_data/synth/wide/scene_$s --format scannet --frames 90 \
#       --size 320x240 --seed $s --textures photos --turn-rate 30 --quiet; done
#   for s in 900 901 902 903; do dm-vo synth work_data/synth/val/scene_$s --format scannet --frames 60 \
#       --size 320x240 --seed $s --textures photos --quiet; done
#   python -m apps.cli train --config configs/train_cpu_wide.yaml --out runs/cpu_wide --max-steps 128
#   (deepmatcher-cpu-v5 is the EMA at step 128, where session 9 stopped this run: the cosine's 260 steps were not
#   reached; export: python -m matcher.train.export runs/cpu_wide/last.pt --name deepmatcher-cpu-v5)
#   (resume after a stop: the same command with --resume; the data order is a function of the step)
model:
  preset: deepmatcher-cpu
  init: matcher/weights/deepmatcher-cpu-v4.pt
data:
  size: [320, 240]
  batch_size: 4
  seed: 9  # a new sample order and augmentations
  photos_root: ../shared/data/photos
  val_fraction: 0.05
  rgbd_roots: [work_data/synth/wide/scene_300, work_data/synth/wide/scene_301, work_data/synth/wide/scene_302,
               work_data/synth/wide/scene_303, work_data/synth/wide/scene_304, work_data/synth/wide/scene_305,
               work_data/synth/wide/scene_306, work_data/synth/wide/scene_307, work_data/synth/wide/scene_308,
               work_data/synth/wide/scene_309, work_data/synth/wide/scene_310, work_data/synth/wide/scene_311]
  rgbd_val_roots: [work_data/synth/val]
  rgbd_wide_roots: [work_data/synth/wide/scene_300, work_data/synth/wide/scene_301, work_data/synth/wide/scene_302,
                    work_data/synth/wide/scene_303, work_data/synth/wide/scene_304, work_data/synth/wide/scene_305,
                    work_data/synth/wide/scene_306, work_data/synth/wide/scene_307, work_data/synth/wide/scene_308,
                    work_data/synth/wide/scene_309, work_data/synth/wide/scene_310, work_data/synth/wide/scene_311]
  rgbd_wide_val_roots: [work_data/synth/val]
  rgbd_wide: {overlap_range: [0.1, 0.8], gap_range: [10, 60], depth_check: 0.05}
  mix: {homography: 0.25, rgbd: 0.25, rgbd_wide: 0.5}
optim:
  lr: 1.0e-4
  weight_decay: 0.1
  clip: 0.5
  schedule: cosine
  warmup_steps: 10
  warmup_start: 0.1
  total_steps: 260
  min_lr_ratio: 0.1
train:
  device: cpu
  amp: none
  threads: 2
  ckpt_every_min: 5
  val_every: 40
  val_pairs: 4
  log_every: 5
  ema_decay: 0.98
