# @package module
# Adam at the paper's learning rate (Sec. 4.1).
optimizer:
  _target_: torch.optim.Adam
  _partial_: true
  lr: 1.0e-4
