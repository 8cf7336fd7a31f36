# The ablation table (paper Tab. 4) as a wandb sweep: one training per ablation, each evaluated on
# the test split at the end (logged as test/<metric>). A sweep needs a wandb server:
#   wandb login
#   wandb sweep sweeps/ablation.yaml           # prints: wandb agent ENTITY/PROJECT/SWEEP_ID
#   wandb agent ENTITY/PROJECT/SWEEP_ID        # on each machine that should take runs
# Offline, the same table is a Hydra multirun (sweeps/README.md).
name: rnnpose-ablations
project: rnnpose
method: grid
metric:
  name: test/add_s_0.1d
  goal: maximize
parameters:
  ablation:
    values: [full, no_rect, 2d_context, no_3d_context, no_sim_score, no_lma, no_corr_loss]
command:
  - ${env}
  - WANDB_MODE=online
  - python
  - -m
  - rnnpose.train
  - ${args_no_hyphens}
