# @package _global_
# A learning-rate / loss-weight search with Optuna (TPE), maximising the mean ADD(-S) 0.1d of the
# final evaluation (the value rnnpose.train returns, `optimized_metric`):
#   python -m rnnpose.train -m +hparams_search=lr_loss +experiment=quickstart
defaults:
  - override /hydra/sweeper: optuna

hydra:
  mode: MULTIRUN
  sweeper:
    _target_: hydra_plugins.hydra_optuna_sweeper.optuna_sweeper.OptunaSweeper
    direction: maximize
    study_name: rnnpose_lr_loss
    storage: null
    n_trials: 20
    n_jobs: 1
    sampler:
      _target_: optuna.samplers.TPESampler
      seed: ${seed}
      n_startup_trials: 5
    params:
      module.optimizer.lr: tag(log, interval(1e-5, 3e-3))
      loss.w_corr: interval(0.1, 1.0)
      loss.w_desc: interval(0.25, 2.0)
      loss.w_ma: choice(0.5, 1.0, 2.0)
