# morphnet-measure: Morse labels and the fitted state (actuation ± σ, χ², labels of the fitted shape) of
# measured centreline points; writes measure.json, measure.h5 and measure.png into the run directory.
#   morphnet-measure input=points.csv noise=2.5e-4
#   morphnet-measure scene=mag3_spatial input=shapes.npy noise=5e-4 fit.tip_force=true
# Points in metres in the robot's base frame (base at the origin, undeformed along +z), proximal to distal.
defaults:
  - scene: mag3_planar
  - _self_

input: ???                 # .csv (a header naming x, y, z [, curve]), .npy ((K,3) or (B,K,3)), .h5 ('points', 'mask')
noise: ???                 # standard deviation of the isotropic point noise (m)
columns: null              # a CSV without a header: the name of each column, e.g. [curve, x, y, z]
strategies: [initial, distal, max]
labeller:                  # morphnet.morse.describe_points (persistence filter of the points)
  factor: 4.242640687119285  # threshold in noise scales: 3 std of a height difference (3·√2)
  tol: 1.4142135623730951    # ambiguous within this many noise scales of the threshold (√2)
  window: 20.0             # arc length of the end windows of the tangent fits, in noise scales
  max_level: 7             # "max": deepest icosahedral subdivision of the branch and bound
  max_cells: 1024          # "max": cells per curve and level
fit:                       # morphnet.sensing.FitOptions
  tip_force: false         # also estimate an unknown tip force
  force_scale: null        # N; null = EI/L²
  starts: 2                # pool shapes fitted per curve (the best is kept)
  pool: 256                # default-branch equilibria the starts are chosen from
  pool_points: 12
  seed: 0
  max_iter: 40
  ftol: 1.0e-3             # converged when χ² falls by less than this in an accepted step
  xtol: 1.0e-9
  damping: 1.0e-3
  backend: auto            # torch | fused | auto: the compiled kernel for planar scenes without an EPM
plot: true
plot_index: 0              # which curve is drawn
out: measure               # file stem in the run directory
overwrite: false           # replace an earlier run's outputs of the same name in the run directory
threads: 1

hydra:
  callbacks:  # an earlier run's .hydra/ records in a reused run dir move to .hydra/previous/<time>/
    keep_records: {_target_: morphnet.util.hydra.KeepRunRecords}
  run:
    dir: outputs/measure/${scene.name}/${now:%Y-%m-%d_%H-%M-%S}-${morphnet.run_id:}
  job:
    chdir: false
