# @package module
# The public RNNPose code's optimiser: Adam with betas (0.9, 0.99) and decoupled weight decay 1e-4
# (AdamW), its one-cycle from 1e-5 to the peak 1e-4 over the first 1 % of the steps, then a cosine
# to 0: the warm-up's start factor of schedule=budget, which it needs.
optimizer:
  _target_: torch.optim.AdamW
  _partial_: true
  lr: 1.0e-4
  betas: [0.9, 0.99]
  weight_decay: 1.0e-4
scheduler:
  start: 0.1
