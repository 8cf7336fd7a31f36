# @package _global_
# python -m rnnpose.train +experiment=quickstart
# The small network on synthetic renders of the built-in objects, sized for 2 CPU cores: training
# stops after trainer.max_time (12 min) or trainer.max_steps, then the test set (140 samples under
# the paper's robustness noise) is evaluated and its table printed; about 13 minutes in all.
defaults:
  - override /model: rnnpose_small
  - override /data: synthetic_quickstart
  - override /trainer: cpu

task_name: quickstart

model:
  crop_size: 96

module:
  optimizer:
    lr: 5.0e-4                     # a short run needs a larger step than the paper's 1e-4

trainer:
  max_epochs: 20                   # 400 samples / batch 4 = 100 steps per epoch, like max_steps
  max_steps: 2000
  max_time: "00:00:12:00"
  log_every_n_steps: 10
  num_sanity_val_steps: 0

callbacks:
  evaluation:
    every_n_train_steps: 100
