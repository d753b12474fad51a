# @package hydra.launcher
# Local shards as joblib (loky) processes: morphnet-generate -m hydra/launcher=local shard=0,1 num_shards=2 ...
# One process per core; pass threads=1 so that torch does not oversubscribe the cores.
defaults:
  - joblib
n_jobs: 2
