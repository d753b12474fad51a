# morphnet-pipeline: the main job on one scene — generate a dataset (train + test files), train the
# surrogate, evaluate it (accuracy vs majority class, speed vs exact solve + label), draw the morphology
# (shapes, class maps), solve inverse targets with surrogate warm starts and cold starts, write one report.
#   morphnet-pipeline                        # default sizes (≤ 15 min on a 2-core machine)
#   morphnet-pipeline pipeline=quick         # ≤ 2 min
#   morphnet-pipeline out=runs/p1            # fixed folder: a re-run reuses its data files and training
#   morphnet-pipeline launcher=slurm out=/scratch/$USER/p1   # data array, DDP training, final job on Slurm
# Sizes: conf/pipeline/{default,quick,tiny}.yaml (pipeline.n_train=…, pipeline.epochs=…, …).
defaults:
  - scene: mag3_planar
  - solver: default
  - pipeline: default
  - launcher: local     # local | slurm (conf/launcher/slurm.yaml: the stages as Slurm jobs)
  - _self_

out: outputs/pipeline/${scene.name}/${now:%Y-%m-%d_%H-%M-%S}-${morphnet.run_id:}   # report folder (= Hydra's run dir)
threads: 1        # torch intra-op threads of every stage (1 is fastest on shared 2-core machines)
progress: true    # progress of generation and training: bars on a terminal, else a few plain lines (headers always)

hydra:
  callbacks:  # an earlier run's .hydra/ records in a reused run dir move to .hydra/previous/<time>/
    keep_records: {_target_: morphnet.util.hydra.KeepRunRecords}
  run:
    dir: ${out}
  job:
    chdir: false
