# morphnet-classify: pictures of a scene's morphological classification (PNG files in the run dir).
defaults:
  - scene: mag3_planar
  - solver: default
  - _self_

strategies: [initial, distal, max]
grid: {nx: 121, ny: 40}    # class map: field angle × magnitude (field scenes) or the first two actuations
hysteresis:                # mark where two stable classes coexist on the grid's rows swept up and down
  enabled: false           # (morphnet.hysteresis.hysteresis_map) and the folds bounding that region
  turns: 2                 # passes each way of a closed row (field angle −180° … 180°)
n_shapes: 60               # random equilibria drawn in the shape plots
sphere:
  sample: 0                # which random equilibrium gets the sphere map
  resolution: 90
seed: 0
overwrite: false    # replace an earlier run's figures in the run directory
device: cpu
dtype: float64

hydra:
  callbacks:  # an earlier run's .hydra/ records in a reused run dir move to .hydra/previous/<time>/
    keep_records: {_target_: morphnet.util.hydra.KeepRunRecords}
  run:
    dir: outputs/classify/${scene.name}/${now:%Y-%m-%d_%H-%M-%S}-${morphnet.run_id:}
  job:
    chdir: false
