# Weights & Biases, offline unless WANDB_MODE says otherwise (online needs `wandb login`):
#   WANDB_MODE=online python -m rnnpose.train ...     sync later: wandb sync logs/.../wandb/offline-run-*
wandb:
  _target_: rnnpose.lightning_modules.loggers.ResumableWandbLogger
  project: rnnpose
  name: ${task_name}
  save_dir: ${paths.output_dir}
  offline: false                   # the mode below decides (WandbLogger's offline would override WANDB_MODE)
  mode: ${oc.env:WANDB_MODE,offline}
  log_model: false
  tags: ${tags}
  group: ${task_name}
