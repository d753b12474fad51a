# morphnet-pipeline launcher=slurm: the stages as Slurm jobs (submitit) — each data file an array of
# `shards` tasks, the training one DDP job of `train_tasks` tasks on one node (one process per device),
# the evaluation, morphology and inverse stages one job. Needs Slurm accounting (sacct) and `out`, the
# submit directory and the Python environment on a file system the compute nodes share. Re-running the
# same command with the same out= resumes (finished shards, files and training are reused).
#   morphnet-pipeline launcher=slurm out=/scratch/$USER/p1 launcher.partition=cpu launcher.shards=16
name: slurm
partition: null        # the cluster's default partition
account: null
qos: null
timeout_min: 60        # per job; stay under the partition's MaxTime (sinfo -o "%P %l")
cpus_per_task: 1       # per shard / training rank / final job; torch threads follow it
mem_gb: 4              # per job
shards: 2              # array tasks per data file
train_tasks: 2         # DDP processes of the training job (srun --ntasks-per-node), one per device
accelerator: cpu       # cpu (gloo, one process per task) | gpu (one GPU per task)
max_num_timeout: 3     # requeues after a timeout (the work resumes)
setup: []              # shell lines before each job, e.g. ["source /shared/venv/bin/activate"]
poll_s: 10             # seconds between looks at the queue
stuck_s: 60            # a never-clearing pending reason lasting this long ends the run
