# DeepMatcher (Xie et al.), L = 6: 10,945,859 parameters. See docs/matcher.md.
name: deepmatcher
stem_dim: 96
backbone_widths: [96, 128, 192]
coarse_dim: 192
fine_dim: 96
num_units: 6
fine_units: 2
ffn_ratio: 4
layer_scale_init: null   # CaiT rule: 12 coarse layers -> 0.1
v_source: query
temperature: 0.1
match_threshold: 0.2
fine_head_dim: 192
confidence_threshold: 0.5
resolution: [640, 480]
