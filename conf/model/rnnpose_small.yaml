# A small RNNPose sized to train on 2 CPU cores: the same architecture with narrow layers,
# 128 x 128 crops, 2 cycles x 3 iterations and the solver on every second pixel.
defaults:
  - rnnpose
  - override field: recurrent_small
  - _self_

num_cycles: 2
num_iterations: 3
crop_size: 128
solver_stride: 2
