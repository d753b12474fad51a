#!/usr/bin/env bash
# Local scale-out: N shard processes through Hydra's joblib launcher (one torch thread each), then merge.
#   NUM_SHARDS=2 N_SAMPLES=1000000 OUT=data/mag3_planar_1M.h5 bash data_gen/local_multirun.sh
# Re-running the same command resumes every unfinished shard (finished ones report "already complete").
set -euo pipefail
OUT=${OUT:-data/mag3_planar_1M.h5}
N_SAMPLES=${N_SAMPLES:-1000000}
NUM_SHARDS=${NUM_SHARDS:-$(nproc)}
SEED=${SEED:-0}
SHARDS=$(seq -s, 0 $((NUM_SHARDS - 1)))
mkdir -p "$(dirname "$OUT")"
morphnet-generate -m hydra/launcher=local hydra.launcher.n_jobs="$NUM_SHARDS" \
  scene=mag3_planar n_samples="$N_SAMPLES" seed="$SEED" out="$OUT" \
  shard="$SHARDS" num_shards="$NUM_SHARDS" threads=1 "$@"
morphnet-merge out="$OUT"
