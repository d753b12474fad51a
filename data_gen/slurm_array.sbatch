#!/usr/bin/env bash
# Plain sbatch alternative to the submitit launcher: one array task per shard, then a dependent merge job.
# Run it with bash from the submit directory (a shared file system, like OUT and the Python environment):
#   OUT=/scratch/$USER/morphnet/mag3_planar_10M.h5 NUM_SHARDS=64 bash data_gen/slurm_array.sbatch
# It creates logs/ and submits itself as the array (--array=0-$((NUM_SHARDS-1))) and the merge job
# (--dependency=afterok); extra arguments go to sbatch (--partition=cpu --account=myproj --time=02:00:00).
# A requeued, resubmitted or re-run task resumes from its last complete chunk (same command, same shard);
# re-running the whole command resubmits every shard (finished ones report "already complete").
# Submitted with plain `sbatch --array=…` instead, its log goes to the submit directory (no logs/ needed).
#SBATCH --job-name=morphnet-generate
#SBATCH --cpus-per-task=1
#SBATCH --mem=4G
#SBATCH --time=04:00:00
#SBATCH --requeue
#SBATCH --output=%x-%A_%a.out
set -euo pipefail
: "${OUT:?set OUT (absolute path on a shared file system)}"
if [[ -z ${SLURM_JOB_ID:-} ]]; then  # on the submit host: submit the array and the merge
  NUM_SHARDS=${NUM_SHARDS:?set NUM_SHARDS (array tasks)}
  mkdir -p logs "$(dirname "$OUT")"
  export OUT NUM_SHARDS
  array=$(sbatch --parsable --array=0-$((NUM_SHARDS - 1)) --output='logs/%x-%A_%a.out' "$@" "$0")
  merge=$(sbatch --parsable --job-name=morphnet-merge --dependency=afterok:"$array" --output='logs/%x-%j.out' \
    --cpus-per-task=1 --mem=2G --time=00:30:00 "$@" --wrap "morphnet-merge out='$OUT'")
  echo "submitted the array as Slurm job $array (logs/morphnet-generate-${array}_<shard>.out) and the merge as $merge"
  exit 0
fi
NUM_SHARDS=${NUM_SHARDS:-$SLURM_ARRAY_TASK_COUNT}
srun morphnet-generate scene="${SCENE:-mag3_planar}" n_samples="${N_SAMPLES:-10000000}" seed="${SEED:-0}" \
  out="$OUT" shard="$SLURM_ARRAY_TASK_ID" num_shards="$NUM_SHARDS" progress=false ${GENERATE_ARGS:-} \
  hydra.run.dir="logs/hydra/${SLURM_ARRAY_JOB_ID}_${SLURM_ARRAY_TASK_ID}"
