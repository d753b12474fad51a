# @package hydra.launcher
# Slurm array through submitit (morphnet's launcher: hydra_plugins/morphnet_slurm), one task per shard:
#   morphnet-generate -m hydra/launcher=slurm hydra.launcher.partition=cpu \
#     shard=$(seq -s, 0 31) num_shards=32 out=/scratch/.../mag3.h5
# One CPU per shard by default, and torch uses as many threads as Slurm gives a task (threads=null follows
# cpus_per_task). Accounting (sacct) is required and checked before anything is submitted. A job that
# cannot start (a pending reason that never clears) or fails ends the launcher with one line; a job
# requeued after a timeout or preemption resumes from its last complete chunk (max_num_timeout), and
# re-running the same command resumes every unfinished shard.
defaults:
  - morphnet_slurm
partition: null          # your cluster's CPU partition (e.g. cpu, short); null = the cluster default
account: null            # your Slurm account, where the cluster wants one
timeout_min: 240         # per shard; stay under the partition's MaxTime (sinfo -o "%P %l")
cpus_per_task: 1         # raise together with the shard's work: torch threads follow it
mem_gb: 4                # peak memory does not grow with n_samples (≈ 0.4 GiB; see data_gen/README.md)
tasks_per_node: 1
nodes: 1
array_parallelism: 64
max_num_timeout: 3       # resubmissions on timeout; safe: generation resumes from its parts
setup: null              # e.g. ["module load python", "source ~/venvs/morphnet/bin/activate"]
poll_s: 10               # seconds between looks at the queue
stuck_s: 60              # a never-clearing pending reason (PartitionConfig, …) lasting this long ends the launch
