# Dataset generation end to end (sample → solve → label initial/distal/max → write HDF5): throughput in
# one process and in parallel one-thread shards, per-stage costs, peak memory of fresh processes and bytes
# per sample (morphnet.bench.datagen).
scene: mag3_planar
n_joints: 20
n: 20000              # samples of the throughput runs (one process, and split over the shards)
rss_n: [20000, 100000]   # job sizes of the peak-memory runs (fresh processes)
chunk_size: 65536     # chunk size of the throughput runs
rss_chunk_size: 16384 # chunk size of the memory runs
block_size: 4096
threads: 2            # torch threads of this process's runs and of the memory runs (shards: always 1)
procs: 2              # concurrent one-thread shard processes (0: skip)
quick_overrides:
  n: 8192
  rss_n: [8192, 24576]
  chunk_size: 8192
  rss_chunk_size: 8192
