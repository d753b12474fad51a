# @package hydra.launcher
# Slurm array through submitit: morphnet-generate -m hydra/launcher=slurm hydra.launcher.partition=cpu \
#   shard=$(seq -s, 0 31) num_shards=32 out=/scratch/.../mag3.h5 threads=4
# A job requeued after a timeout or preemption resumes from its last complete chunk (max_num_timeout).
defaults:
  - submitit_slurm
partition: null          # your cluster's CPU partition (e.g. cpu, short); null = the cluster default
timeout_min: 240
cpus_per_task: 4         # match threads=4
mem_gb: 8                # peak memory does not grow with n_samples (see data_gen/README.md)
tasks_per_node: 1
nodes: 1
array_parallelism: 64
max_num_timeout: 3       # resubmissions on timeout; safe: generation resumes from its parts
setup: null              # e.g. ["module load python", "source ~/venvs/morphnet/bin/activate"]
