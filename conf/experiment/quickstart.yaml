# @package _global_
# python -m rnnpose.train +experiment=quickstart
# The small network on synthetic renders of one built-in object, the duck (the learning study in
# docs/learning_study.md: of the variants tried, one object learns fastest per CPU-minute; all seven objects
# with data.objects.names=null), sized for 2 CPU cores: 400 training steps, budgeted by steps so
# that the result does not depend on the machine (a slower or busier one takes longer); a held-out
# set of 64 samples is evaluated every 80 steps (curves.png); then the test set (140 samples) is
# evaluated under the training noise the network learns (deepim_train) and under the paper's
# robustness noise, beside the identity and classical refiners.
defaults:
  - /perturb@test_noises.paper_robust: paper_robust
  - override /model: rnnpose_small
  - override /data: synthetic_quickstart
  - override /trainer: cpu
  - override /perturb@data.eval_noise: deepim_train

task_name: quickstart

model:
  crop_size: 96

module:
  optimizer:
    lr: 5.0e-4                     # a short run needs a larger step than the paper's 1e-4

trainer:
  max_epochs: 20                   # 400 samples / batch 4 = 100 steps per epoch
  max_steps: 400
  max_time: null
  log_every_n_steps: 10
  num_sanity_val_steps: 0

callbacks:
  evaluation:
    every_n_train_steps: 80        # 5 points on the learning curves
    every_n_minutes: null
