# DDP: one process per device, on GPUs where there are some (NCCL), else on the CPU (gloo);
# Lightning starts the processes (with hydra/launcher=slurm or srun, SLURM does). Several nodes:
# trainer.num_nodes=N trainer.devices=DEVICES_PER_NODE (see docs/training.md).
defaults:
  - default

accelerator: auto
devices: auto
strategy: ddp
sync_batchnorm: true
use_distributed_sampler: true
