# morphnet-merge: one HDF5 file of virtual datasets over the shards of a generation job.
#   morphnet-merge out=mag3.h5          (finds mag3-shard-<i>-of-<n>.h5 next to it)
out: ???
shards: null            # explicit list of shard files in shard order (default: found next to out)
overwrite: false

hydra:
  callbacks:  # an earlier run's .hydra/ records in a reused run dir move to .hydra/previous/<time>/
    keep_records: {_target_: morphnet.util.hydra.KeepRunRecords}
  run:
    dir: outputs/merge/${now:%Y-%m-%d_%H-%M-%S}-${morphnet.run_id:}
  job:
    chdir: false
