# last.ckpt for resuming, the held-out evaluation that keeps best.ckpt by ADD(-S) 0.1d, LR monitor.
model_checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  filename: epoch_{epoch:03d}
  auto_insert_metric_name: false
  save_last: true
  save_top_k: 0                    # only last.ckpt; best.ckpt comes from the evaluation callback
  every_n_epochs: 1
evaluation:
  _target_: rnnpose.lightning_modules.callbacks.EvaluationCallback
  split: val                       # a fixed held-out set of the DataModule
  every_n_train_steps: 1000        # and when training ends
  monitor: add_s_0.1d              # best.ckpt: the highest; a tie goes to the later checkpoint
  mode: max
  dirpath: ${paths.output_dir}/checkpoints
  max_samples: null
  baselines: [identity, classical] # evaluated once on the same set: the lines of curves.png
  num_figures: 4
lr_monitor:
  _target_: lightning.pytorch.callbacks.LearningRateMonitor
  logging_interval: step
