# A small RNNPose sized to train on 2 CPU cores: the same architecture with narrow layers,
# 128 x 128 crops, 2 cycles x 3 iterations and the solver on every second pixel.
defaults:
  - rnnpose
  - _self_

hidden_dim: 64
context_dim: 64
corr_levels: 4
corr_radius: 3
num_cycles: 2
num_iterations: 3
crop_size: 128
solver_stride: 2
image_encoder:
  channels: [32, 48, 64]
  output_dim: 128
update_block:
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
