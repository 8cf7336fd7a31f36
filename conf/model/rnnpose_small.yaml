# A small RNNPose sized to train on 2 CPU cores: the same architecture with narrow layers,
# 128 x 128 crops, 2 cycles x 3 iterations and the solver on every second pixel, two LM steps an
# iteration: the 12 steps of a refinement that the paper's loop makes with one step in each of its
# 3 x 4 iterations (with one step here the oracle reaches 82.52 ADD(-S)@0.1d on the 20 real LM-O
# frames at the LM-O recipe's 96 px crops, with two 84.10).
defaults:
  - rnnpose
  - override field: recurrent_small
  - _self_

num_cycles: 2
num_iterations: 3
crop_size: 128
solver_stride: 2
lm_steps: 2
