# DeepMatcher-L (Xie et al.), L = 10: 15,689,043 parameters. See docs/matcher.md.
name: deepmatcher-l
stem_dim: 96
backbone_widths: [96, 128, 192]
coarse_dim: 192
fine_dim: 96
num_units: 10
fine_units: 2
ffn_ratio: 4
layer_scale_init: null   # CaiT rule: 20 coarse layers -> 1e-5
v_source: query
temperature: 0.1
match_threshold: 0.2
fine_head_dim: 192
confidence_threshold: 0.5
resolution: [640, 480]
