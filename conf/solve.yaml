# morphnet-solve: solve and label random actuations of a scene and print a summary.
defaults:
  - scene: mag3_planar
  - solver: default
  - _self_

n_samples: 10000
seed: 0
device: cpu
dtype: float64
strategies: [initial, distal, max]
plot: true          # write shapes.png (a sample of equilibria coloured by class) into the run directory
overwrite: false    # replace an earlier run's figures in the run directory

hydra:
  callbacks:  # an earlier run's .hydra/ records in a reused run dir move to .hydra/previous/<time>/
    keep_records: {_target_: morphnet.util.hydra.KeepRunRecords}
  run:
    dir: outputs/solve/${scene.name}/${now:%Y-%m-%d_%H-%M-%S}-${morphnet.run_id:}
  job:
    chdir: false
