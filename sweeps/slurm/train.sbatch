#!/bin/bash
# One training with plain sbatch + srun (no Hydra launcher): srun starts one task per device,
# Lightning's SLURMEnvironment reads the ranks from SLURM, and the trainer follows the allocation
# (nodes, tasks per node, GPUs where the job has some, data workers from the CPUs per task).
# Resources are sbatch's options; the lines below are the defaults (2 CPU nodes, one task each):
#   sweeps/slurm/train.sbatch [SBATCH OPTIONS] [-- HYDRA OVERRIDES]     creates logs/slurm/ and submits
#   sweeps/slurm/train.sbatch --gpus-per-node=4 --ntasks-per-node=4 --cpus-per-task=8 --mem=64G -- ablation=no_rect
#   sbatch [SBATCH OPTIONS] sweeps/slurm/train.sbatch [HYDRA OVERRIDES]  the same, log in the current folder
# PYTHON: the interpreter of the tasks (default python). On the time limit SLURM sends SIGUSR1
# (--signal, 120 s before): every rank saves checkpoints/last.ckpt at the end of its step, Lightning
# (auto-requeue) saves hpc_ckpt_N.ckpt and requeues the job, and the requeued job (same
# SLURM_JOB_ID, so the same run directory) resumes from them. The job's log holds every rank's lines,
# each prefixed by its rank (srun --label).
#SBATCH --job-name=rnnpose
#SBATCH --nodes=2
#SBATCH --ntasks-per-node=1
#SBATCH --cpus-per-task=2
#SBATCH --mem=4G
#SBATCH --time=24:00:00
#SBATCH --signal=SIGUSR1@120
#SBATCH --requeue
#SBATCH --open-mode=append
#SBATCH --output=rnnpose-%j.out

set -euo pipefail
if [[ -z ${SLURM_JOB_ID:-} ]]; then  # run by hand: the log folder first (SLURM does not create it), then sbatch
    options=()
    while [[ $# -gt 0 && $1 != -- ]]; do options+=("$1"); shift; done
    [[ ${1:-} == -- ]] && shift
    mkdir -p logs/slurm
    exec sbatch --output=logs/slurm/%x-%j.out "${options[@]}" "$0" "$@"
fi

accelerator=cpu
[[ -n ${SLURM_GPUS_PER_NODE:-${SLURM_GPUS_ON_NODE:-}} ]] && accelerator=gpu
srun --label "${PYTHON:-python}" -m rnnpose.train trainer=ddp trainer.accelerator=$accelerator \
    trainer.devices="${SLURM_NTASKS_PER_NODE:-1}" trainer.num_nodes="$SLURM_JOB_NUM_NODES" \
    data.num_workers=$((${SLURM_CPUS_PER_TASK:-1} - 1)) hydra.run.dir=logs/train/slurm/"$SLURM_JOB_ID" "$@"
