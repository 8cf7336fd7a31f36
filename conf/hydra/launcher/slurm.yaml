# SLURM through hydra-submitit-launcher (pip install "rnnpose[slurm]"): one job per run of the
# sweep, on trainer.num_nodes nodes with one task per device (trainer.devices, `auto`: this
# machine's GPUs, else 1). The request follows the trainer: GPUs only where trainer.accelerator
# is gpu (or auto on a cluster whose nodes have GPUs), data.num_workers + 1 CPUs and 4 GB a task.
#   python -m rnnpose.train -m hydra/launcher=slurm trainer=ddp trainer.devices=4 trainer.num_nodes=2 \
#       hydra.launcher.partition=gpu hydra.launcher.account=ACCOUNT hydra.launcher.qos=QOS
# On the time limit submitit's signal (USR2, signal_delay_s before it) saves last.ckpt at the end of
# the step, then submitit requeues the job (max_num_timeout times) and it resumes (auto_resume).
defaults:
  - submitit_slurm

_target_: hydra_plugins.rnnpose_launcher.SlurmLauncher  # submitit's, with every job awaited and failures reported
nodes: ${trainer.num_nodes}
tasks_per_node: ${devices_per_node:${trainer.devices},${trainer.accelerator}}
gpus_per_node: ${gpus_per_node:${trainer.devices},${trainer.accelerator}}
cpus_per_task: ${sum:${data.num_workers},1}        # the DataLoader's workers and the training process
mem_gb: ${product:4,${.tasks_per_node}}
timeout_min: 1440
max_num_timeout: 5
signal_delay_s: 120
partition: null
array_parallelism: 16
