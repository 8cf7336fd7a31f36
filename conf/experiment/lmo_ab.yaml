# @package _global_
# python -m rnnpose.train +experiment=lmo_ab hydra.run.dir=logs/ab/<arm> <the arm's overrides>
# One arm of the LM-O learning A/B (docs/lmo_learning.md): the small network on plain renders of
# the 8 LM-O models (+experiment=lmo_synthetic), trained at the real coarse noise mixed with
# DeepIM's (lmo_mixed), held out at the real coarse noise (lmo_coarse, 128 samples), 1,000 steps
# with the held-out evaluation and a checkpoint every 250, no time limit (a busy machine changes
# the wall time, not the result). The arms: today's defaults, seed=1, loss.corr_shown_only=true,
# data.patch_size=256 model.crop_size=192 (the precision budget's crop), model.lm_steps=2, ...
#   python sweeps/lmo_ab_table.py logs/ab/*/        the held-out curves
defaults:
  - lmo_synthetic
  - override /perturb@data.train_noise: lmo_mixed
  - override /perturb@data.eval_noise: lmo_coarse
  - override /logger: csv
  - _self_

task_name: lmo_ab

data:
  val_size: 128

trainer:
  max_steps: 1000
  max_time: null

callbacks:
  evaluation:
    every_n_train_steps: 250
    every_n_minutes: null
  model_checkpoint:
    every_n_train_steps: 250
    every_n_minutes: null
