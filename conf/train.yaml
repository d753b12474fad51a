# morphnet-train: learn actuation → Morse class (one head per direction strategy) from a generated dataset.
#   morphnet-train data.path=mag3.h5
#   morphnet-train data.path=mag3.h5 data.test_path=mag3_test.h5 experiment=mag3_planar
#   morphnet-train data.path=mag3.h5 trainer=ddp_sim              # DDP on two CPU processes
# Groups: data, model, trainer, callbacks, logger, experiment (experiment overrides everything).
defaults:
  - _self_
  - data: default
  - model: mlp
  - trainer: default
  - callbacks: default
  - logger: csv
  - experiment: null

seed: 0               # seed_everything(seed, workers=True)
output_dir: null      # run directory; null = Hydra's run dir (or ./outputs/train/<time>-<id> without Hydra)
overwrite: false      # replace another run's artefacts in output_dir (surrogate.pt, summary.json, …)
threads: null         # torch.set_num_threads (null = torch's default; in a Slurm job its CPUs per task)
evaluate: true        # after training: test metrics, plots and surrogate.pt next to the best checkpoint
plots: true           # write the metric plots (PNG)
calibrate: true       # split-conformal calibration on the test split, stored in surrogate.pt (fallback=exact)

hydra:
  callbacks:  # an earlier run's .hydra/ records in a reused run dir move to .hydra/previous/<time>/
    keep_records: {_target_: morphnet.util.hydra.KeepRunRecords}
  run:
    dir: outputs/train/${now:%Y-%m-%d_%H-%M-%S}-${morphnet.run_id:}
  sweep:
    dir: multirun/train/${now:%Y-%m-%d_%H-%M-%S}-${morphnet.run_id:}
    subdir: ${hydra.job.num}
  job:
    chdir: false
