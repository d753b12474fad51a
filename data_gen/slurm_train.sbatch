#!/usr/bin/env bash
# Surrogate training as one Slurm job: DDP with one process per device on one node (Lightning joins the
# ranks that srun starts). On CPUs, gloo with one process per task:
#   DATA=/scratch/$USER/morphnet/mag3.h5 TEST=/scratch/$USER/morphnet/mag3_test.h5 \
#     OUTPUT_DIR=/scratch/$USER/morphnet/train1 sbatch --ntasks-per-node=2 data_gen/slurm_train.sbatch
# On GPUs: sbatch --ntasks-per-node=4 --gpus-per-node=4 data_gen/slurm_train.sbatch (ACCELERATOR=gpu).
# Extra morphnet-train overrides: TRAIN_ARGS="trainer.max_epochs=30 data.batch_size=1024".
# Use --ntasks-per-node (not -n): Lightning refuses --ntasks without it. trainer.devices follows the tasks.
#SBATCH --job-name=morphnet-train
#SBATCH --nodes=1
#SBATCH --ntasks-per-node=2
#SBATCH --cpus-per-task=1
#SBATCH --mem=8G
#SBATCH --time=04:00:00
#SBATCH --output=%x-%j.out
set -euo pipefail
: "${DATA:?set DATA (the training file, on a shared file system)}"
: "${OUTPUT_DIR:?set OUTPUT_DIR (the run folder, on a shared file system)}"
srun morphnet-train data.path="$DATA" ${TEST:+data.test_path="$TEST"} output_dir="$OUTPUT_DIR" \
  trainer=ddp trainer.accelerator="${ACCELERATOR:-cpu}" trainer.devices="$SLURM_NTASKS_PER_NODE" \
  trainer.num_nodes=1 trainer.enable_progress_bar=false ${TRAIN_ARGS:-}
