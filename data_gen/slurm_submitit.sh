#!/usr/bin/env bash
# Slurm scale-out through Hydra's submitit launcher (conf/hydra/launcher/slurm.yaml), run from a login
# node inside tmux/screen: submits one array job of NUM_SHARDS tasks, waits for them, then merges.
#   PARTITION=cpu NUM_SHARDS=64 N_SAMPLES=10000000 OUT=/scratch/$USER/morphnet/mag3_planar_10M.h5 \
#     bash data_gen/slurm_submitit.sh
# CPUS (default 1) CPUs per shard; torch uses as many threads. Timeouts/preemptions are resubmitted
# (max_num_timeout) and resume from the last complete chunk; a shard that cannot start or fails ends the
# launcher with one line; run the same command again: finished shards report "already complete".
set -euo pipefail
OUT=${OUT:?set OUT to an absolute path on a shared file system}
N_SAMPLES=${N_SAMPLES:-10000000}
NUM_SHARDS=${NUM_SHARDS:-64}
SHARDS=$(seq -s, 0 $((NUM_SHARDS - 1)))
mkdir -p "$(dirname "$OUT")"
morphnet-generate -m hydra/launcher=slurm \
  hydra.launcher.partition="${PARTITION:-null}" hydra.launcher.cpus_per_task="${CPUS:-1}" \
  hydra.launcher.timeout_min="${TIMEOUT_MIN:-240}" hydra.launcher.mem_gb="${MEM_GB:-4}" \
  scene="${SCENE:-mag3_planar}" n_samples="$N_SAMPLES" seed="${SEED:-0}" out="$OUT" \
  shard="$SHARDS" num_shards="$NUM_SHARDS" progress=false "$@"
morphnet-merge out="$OUT"
