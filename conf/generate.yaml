# morphnet-generate: sample actuations, solve equilibria in chunks, label them (Morse), write HDF5.
#   morphnet-generate scene=mag3_planar n_samples=1000000 seed=0 out=mag3.h5 chunk_size=65536
# Resumable (re-run the same command), deterministic (same seed → same samples for any chunk_size or
# sharding), shardable (shard=i num_shards=n, then morphnet-merge out=...). See data_gen/README.md.
defaults:
  - scene: mag3_planar
  - solver: default
  - sampler: field        # field (|B| × direction, uniform in the ball) | uniform | sobol | lhs
  - labeller: default
  - _self_

n_samples: 10000        # samples of the whole job (all shards)
seed: 0
out: ???                # output file; shard i of n writes <stem>-shard-<i>-of-<n><suffix> next to it
chunk_size: 65536       # samples per resumable part (rounded up to whole solve blocks)
block_size: 4096        # samples solved + labelled together: the deterministic unit (changes the bits)
shard: 0
num_shards: 1
overwrite: false        # replace an existing file or work directory of another config
device: cpu
dtype: float64
threads: null           # blocks computed at a time, one thread each (torch.set_num_threads); null = torch's choice, in a Slurm job its CPUs per task; 1 with joblib
progress: true          # progress on stderr: a tqdm bar on a terminal, else a few plain lines (rate, ETA)

store:
  projections: null     # strategies whose v·t_k profile is stored; null = [initial]; true = all; false = none
  directions: null      # strategies whose direction is stored; null = [max]; true = all; false = none
  positions: false      # positions (n, N+2, 3) float32
  hysteresis: false     # hysteresis/<strategy>: another stable class on a swept path (a trace per sample)
  hysteresis_steps: 72  # steps per swept turn (field scenes) or corner path (others)
  certify: true         # certified/<strategy> + error/{tangent,tip,min_eigenvalue}: discretisation error estimate
  compression: gzip     # gzip | lzf | none (always shuffle + fletcher32)
  compression_level: 4
  hdf5_chunk: 4096      # rows per HDF5 chunk

filter:
  exclude_unconverged: false   # drop samples whose solver status is not CONVERGED (counted in the file)

hydra:
  callbacks:  # an earlier run's .hydra/ records in a reused run dir move to .hydra/previous/<time>/
    keep_records: {_target_: morphnet.util.hydra.KeepRunRecords}
  run:
    dir: outputs/generate/${scene.name}/${now:%Y-%m-%d_%H-%M-%S}-${morphnet.run_id:}
  sweep:
    dir: multirun/generate/${scene.name}/${now:%Y-%m-%d_%H-%M-%S}-${morphnet.run_id:}
    subdir: ${hydra.job.num}_shard${shard}
  job:
    chdir: false
