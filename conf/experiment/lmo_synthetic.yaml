# @package _global_
# python -m rnnpose.train +experiment=lmo_synthetic
# The small network trained on synthetic renders of the 8 Occlusion-LINEMOD models (the LM-O
# sample's models/, BOP millimetres), for the real frames: after training,
#   python -m rnnpose.evaluate refiner=learned ckpt_path=<run>/checkpoints/best.ckpt data=lmo_sample
# scores it on the 20 real frames with the published coarse initial poses. Two hours on 2 CPU
# cores (trainer.max_time); the held-out synthetic set is evaluated every 12 minutes.
defaults:
  - override /model: rnnpose_small
  - override /data: synthetic_bop
  - override /trainer: cpu
  - override /perturb@data.eval_noise: deepim_train
  - override /schedule: budget           # the public code's optimiser and one-cycle (before: optimizer=adam
  - override /optimizer: rnnpose_code    # schedule=cosine module.optimizer.lr=5e-4)

task_name: lmo_synthetic

data:
  objects:
    models_dir: ${paths.data_dir}/lmo_sample/models
    eval_models_dir: ${paths.data_dir}/lmo_sample/models_eval
  train_size: 2000
  val_size: 64
  test_size: 128
  batch_size: 4
  num_workers: 1
  patch_size: 128                  # LM-O objects span 50-120 px of the 640 x 480 frames

model:
  crop_size: 96

trainer:
  max_epochs: 1000
  max_steps: 100000
  max_time: "00:02:00:00"
  log_every_n_steps: 20
  num_sanity_val_steps: 0

callbacks:
  evaluation:
    every_n_train_steps: null
    every_n_minutes: 12
