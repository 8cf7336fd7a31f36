# One process on whatever accelerator is there (GPU if any, else CPU).
_target_: lightning.pytorch.Trainer
default_root_dir: ${paths.output_dir}
accelerator: auto
devices: 1
num_nodes: 1
strategy: auto
precision: 32-true
max_epochs: 100                    # the paper gives no schedule length; 100 x 10k samples
max_steps: -1
max_time: null                     # e.g. "00:12:00:00" (DD:HH:MM:SS) stops training after that time
gradient_clip_val: 10.0            # paper: gradient clipping at 10
gradient_clip_algorithm: norm
check_val_every_n_epoch: 1
limit_val_batches: null
log_every_n_steps: 50
num_sanity_val_steps: 1
deterministic: false
enable_progress_bar: true
enable_model_summary: true
plugins:                           # every checkpoint written whole: temporary file, fsync, rename
  - _target_: rnnpose.lightning_modules.checkpointing.AtomicCheckpointIO
