# SLURM through hydra-submitit-launcher (pip install "rnnpose[slurm]"); each job is one training
# on trainer.num_nodes nodes with trainer.devices tasks (GPUs) per node:
#   python -m rnnpose.train -m hydra/launcher=slurm trainer=ddp trainer.devices=4 trainer.num_nodes=2 \
#       hydra.launcher.partition=gpu
# A job that reaches its time limit is requeued (max_num_timeout times) and resumes from
# <run dir>/checkpoints/last.ckpt (auto_resume).
defaults:
  - submitit_slurm

nodes: ${trainer.num_nodes}
tasks_per_node: ${trainer.devices}
gpus_per_node: ${trainer.devices}
cpus_per_task: 8
mem_gb: 64
timeout_min: 1440
max_num_timeout: 5
signal_delay_s: 120
partition: null
array_parallelism: 16
