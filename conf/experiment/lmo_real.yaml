# @package _global_
# python -m rnnpose.train +experiment=lmo_real
# The recipe for real Occlusion-LINEMOD photographs: the small network on photograph-like synthetic
# renders of the 8 LM-O models (data=lmo_realistic: tabletop views and depths, packaged photographs,
# clutter of the other objects, random lights and materials, sensor-like augmentation), with
# initial poses like a real coarse estimator's (lmo_mixed: three quarters lmo_coarse, one quarter
# DeepIM's), budgeted by steps. The held-out set (128 samples) is drawn at the real coarse noise
# (lmo_coarse), so that the weights are chosen where real inputs are; nothing trains on, or is
# chosen on, the real frames. Then:
#   python -m rnnpose.evaluate refiner=learned ckpt_path=<run>/checkpoints/best.ckpt data=lmo_sample
# A long training that must survive the machine: the same command in the same run directory
# resumes; on a new machine, init_from=<exported weights> starts from them (scripts/export_weights.py).
defaults:
  - lmo_synthetic
  - /perturb@test_noises.deepim_train: deepim_train
  - override /data: lmo_realistic
  - override /perturb@data.train_noise: lmo_mixed
  - override /perturb@data.eval_noise: lmo_coarse
  - _self_

task_name: lmo_real

data:
  val_size: 128

trainer:
  max_steps: 6000
  max_time: null
  log_every_n_steps: 20

callbacks:
  evaluation:
    every_n_train_steps: 500
    every_n_minutes: null
  model_checkpoint:
    every_n_train_steps: 250
    every_n_minutes: null
