#!/bin/bash
# One training on 2 nodes x 4 GPUs with plain sbatch + srun (no Hydra launcher): srun starts one
# task per GPU, Lightning's SLURMEnvironment reads the ranks from SLURM. On the time limit SLURM
# sends SIGUSR1 (--signal), Lightning saves hpc_ckpt_N.ckpt in the run directory and requeues the
# job; the requeued job (same SLURM_JOB_ID, so the same run directory) resumes from it.
#   sbatch sweeps/slurm_train.sbatch [more Hydra overrides]
#SBATCH --job-name=rnnpose
#SBATCH --nodes=2
#SBATCH --ntasks-per-node=4
#SBATCH --gpus-per-node=4
#SBATCH --cpus-per-task=8
#SBATCH --mem=64G
#SBATCH --time=24:00:00
#SBATCH --signal=SIGUSR1@120
#SBATCH --requeue
#SBATCH --open-mode=append
#SBATCH --output=logs/slurm/%x-%j.out

set -euo pipefail
srun python -m rnnpose.train trainer=ddp trainer.devices=4 trainer.num_nodes=2 \
    data.num_workers=6 hydra.run.dir=logs/train/slurm/${SLURM_JOB_ID} "$@"
