# The SLURM code path on this machine: hydra-submitit-launcher's local executor (pip install
# "rnnpose[slurm]"). Each job is pickled, run in its own process with its own logs
# (<sweep dir>/.submitit/<job id>/) and its result collected, as on a cluster:
#   python -m rnnpose.train +experiment=ablation_study hydra/launcher=local hydra.sweep.dir=DIR
# The executor starts every job of a sweeper batch at once: +experiment=ablation_study launches one
# job per batch (hydra.sweeper.max_batch_size); any other multirun needs hydra.sweeper.max_batch_size=1
# to run its jobs in turn. The job settings of slurm.yaml where the local executor uses them: the
# time limit, nodes and GPUs (as the trainer asks: none for CPU training). It ignores cpus_per_task and mem_gb (no limits on this machine) and
# starts tasks_per_node copies of the job: one, whose Lightning starts the DDP ranks itself.
defaults:
  - submitit_local

timeout_min: 1440                  # as slurm.yaml; a job past it is stopped
nodes: ${trainer.num_nodes}        # the local executor takes 1 and names the setting otherwise
gpus_per_node: ${local_gpus:${trainer.devices},${trainer.accelerator}}  # CUDA_VISIBLE_DEVICES of the job: none for CPU training
tasks_per_node: 1
