# The recurrent field estimator of rnnpose_small: the paper's architecture with narrow layers.
defaults:
  - recurrent
  - _self_

corr_levels: 4
corr_radius: 3
image_encoder:
  channels: [32, 48, 64]
  output_dim: 128
update_block:
  hidden_dim: 64
  context_dim: 64
  motion_dim: 80
  corr_hidden: [96]
  flow_hidden: [64, 32]
  head_dim: 128
context_encoder:
  widths: [32, 64, 128]
descriptor_3d:
  widths: [32, 64, 128]
descriptor_2d:
  widths: [16, 16, 32, 32]
  decoder_width: 16
  head_width: 32
