# DDP on GPUs: one process per GPU (Lightning starts them; with hydra/launcher=slurm, srun does).
# Several nodes: trainer.num_nodes=N trainer.devices=GPUS_PER_NODE (see sweeps/README.md).
defaults:
  - default

accelerator: gpu
devices: auto
strategy: ddp
sync_batchnorm: true
use_distributed_sampler: true
