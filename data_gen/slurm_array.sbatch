#!/usr/bin/env bash
# Plain sbatch alternative to the submitit launcher: one array task per shard, then a dependent merge:
#   OUT=/scratch/$USER/morphnet/mag3_planar_10M.h5 sbatch --array=0-63 data_gen/slurm_array.sbatch
#   sbatch --dependency=afterok:<array job id> --wrap "morphnet-merge out=$OUT"
# A requeued or re-submitted task resumes from its last complete chunk (same command, same shard).
#SBATCH --job-name=morphnet-generate
#SBATCH --cpus-per-task=1
#SBATCH --mem=4G
#SBATCH --time=04:00:00
#SBATCH --requeue
#SBATCH --output=logs/%x-%A_%a.out
set -euo pipefail
: "${OUT:?set OUT (absolute path on a shared file system)}"
NUM_SHARDS=${NUM_SHARDS:-$SLURM_ARRAY_TASK_COUNT}
srun morphnet-generate scene=mag3_planar n_samples="${N_SAMPLES:-10000000}" seed="${SEED:-0}" out="$OUT" \
  shard="$SLURM_ARRAY_TASK_ID" num_shards="$NUM_SHARDS" threads="${SLURM_CPUS_PER_TASK:-1}" progress=false \
  hydra.run.dir="logs/hydra/${SLURM_ARRAY_JOB_ID}_${SLURM_ARRAY_TASK_ID}"
