# last.ckpt for resuming, the held-out evaluation that keeps best.ckpt by ADD(-S) 0.1d, LR monitor.
model_checkpoint:                  # last.ckpt: the newest state; the same command in the run directory resumes it
  _target_: rnnpose.lightning_modules.checkpointing.LastCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  filename: last
  every_n_train_steps: null        # N: every N steps (instead of the time interval)
  every_n_minutes: 10              # at most this much training lost to a crash
  save_on_signals: true            # SIGTERM (pre-emption) and Ctrl-C: save at the end of the step, then stop
evaluation:
  _target_: rnnpose.lightning_modules.callbacks.EvaluationCallback
  split: val                       # a fixed held-out set of the DataModule
  every_n_train_steps: 1000        # and when training ends
  monitor: ${optimized_metric}     # best.ckpt: the highest; a tie goes to the later checkpoint
  mode: max
  dirpath: ${paths.output_dir}/checkpoints
  max_samples: null
  baselines: ${final_baselines}    # evaluated once on the same set: the lines of curves.png
  num_figures: 4
lr_monitor:
  _target_: lightning.pytorch.callbacks.LearningRateMonitor
  logging_interval: step
