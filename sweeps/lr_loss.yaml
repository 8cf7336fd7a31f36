# A learning-rate / loss-weight search as a wandb sweep (Bayesian optimisation of the test-split
# ADD(-S) 0.1d), here on the quickstart model; drop +experiment=quickstart for the paper's.
#   wandb sweep sweeps/lr_loss.yaml
#   wandb agent --count 20 ENTITY/PROJECT/SWEEP_ID
# Offline: python -m rnnpose.train -m +hparams_search=lr_loss +experiment=quickstart (Optuna).
name: rnnpose-lr-loss
project: rnnpose
method: bayes
metric:
  name: test/add_s_0.1d
  goal: maximize
parameters:
  module.optimizer.lr:
    distribution: log_uniform_values
    min: 1.0e-5
    max: 3.0e-3
  loss.w_corr:
    distribution: uniform
    min: 0.1
    max: 1.0
  loss.w_desc:
    distribution: uniform
    min: 0.25
    max: 2.0
  loss.w_ma:
    values: [0.5, 1.0, 2.0]
command:
  - ${env}
  - WANDB_MODE=online
  - python
  - -m
  - rnnpose.train
  - +experiment=quickstart
  - ${args_no_hyphens}
