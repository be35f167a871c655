# deepmatcher-cpu: a small DeepMatcher for training and running on a 2-core CPU (our design, not in the paper).
# 3,358,839 parameters; 14.44 G MACs per pair at 320x240 for forward_coarse (K = 0), +7.43 M MACs per coarse match.
# Narrow 1/2-resolution stages (32) keep the backbone cheap; the 1/8 level keeps C = 128 and L = 4 units.
name: deepmatcher-cpu
stem_dim: 32
backbone_widths: [32, 64, 128]
coarse_dim: 128
fine_dim: 64
num_units: 4
fine_units: 1
ffn_ratio: 4
layer_scale_init: null   # CaiT rule: 8 coarse layers -> 0.1
v_source: query
temperature: 0.1
match_threshold: 0.2
fine_head_dim: 128
confidence_threshold: 0.5
resolution: [320, 240]
