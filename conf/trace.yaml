# morphnet-trace: equilibria and Morse classes along an actuation path (quasi-static), with snap-throughs,
# pitchforks and the scene's hysteresis map. Writes trace.h5 (or .npz) and PNG figures into the run dir.
#   morphnet-trace scene=tip_magnet_planar path=rotate path.magnitude=0.02
#   morphnet-trace path=ramp path.angle=150 path.magnitude=0.06
#   morphnet-trace path=line 'path.start=[0, 0.02]' 'path.stop=[0.03, -0.02]'
#   morphnet-trace path=file path.file=u.npy format=npz
defaults:
  - scene: mag3_planar
  - solver: default        # the start equilibrium (default rule) and its solver options
  - path: rotate           # rotate | ramp | line | file
  - _self_

trace:                     # morphnet.trace.TraceOptions (unknown keys are rejected)
  tol: null                # Newton tolerance per sub-step (rad); null = 1e-10 (float64) / 1e-4 (float32)
  max_iter: 40
  max_correction: 0.1      # largest Newton correction (rad) of an accepted sub-step
  max_drop: 0.5            # largest relative fall of λ_min over an accepted sub-step
  min_substep: 1.0e-6      # fraction of a step
  max_substeps: 400
  event_eigenvalue: 0.25   # λ_min below which folds and pitchforks are located
  event_tol: null          # location tolerance (fraction of a step); null = 1e-10 (float64) / 1e-4 (float32)
  event_max_iter: 50
  symmetry_tol: 1.0e-8
  snap_push: 0.1           # rad, along the critical mode when leaving a fold
  pitchfork_push: 1.0e-3
  snap_max_step: 0.1       # rad per iteration of the descent after a fold
  snap_max_iter: 500
  stability_tol: 1.0e-9
  chunk_size: 1024         # paths per chunk
strategies: [initial]      # Morse strategies labelled along the path; the first one is plotted
hysteresis:                # the scene's hysteresis map (field angle × |B|, or the first two actuations)
  enabled: true
  nx: 73
  ny: 16
  turns: 2                 # passes each way of a closed row (field angle −180° … 180°)
format: h5                 # h5 | npz
out: trace                 # file stem in the run directory
plot: true                 # trace.png, jumps.png, hysteresis.png
plot_path: 0               # which path of a batch is plotted
overwrite: false           # replace an earlier run's outputs of the same name in the run directory
device: cpu
dtype: float64
threads: 1

hydra:
  callbacks:  # an earlier run's .hydra/ records in a reused run dir move to .hydra/previous/<time>/
    keep_records: {_target_: morphnet.util.hydra.KeepRunRecords}
  run:
    dir: outputs/trace/${scene.name}/${now:%Y-%m-%d_%H-%M-%S}-${morphnet.run_id:}
  job:
    chdir: false
