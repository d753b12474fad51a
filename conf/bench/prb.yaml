# PRB accuracy against run time: tip error of the pseudo-rigid-body chain against continuum references
# (morphnet.references) for N joints in both layouts, and the time per equilibrium of a batched solve.
n_joints: [5, 10, 20, 40, 80, 160]
layouts: [hencky, uniform]
cases: [tip_magnet, elastica, epm, tendon]   # see morphnet.bench.prb.CASES
repeats: 5          # timed solves per (case, layout, N); the median is reported
dtype: float64
label_links: 400    # links of the resampled reference curve that gives the reference Morse label
quick_overrides:    # applied when quick=true
  n_joints: [5, 10, 20, 40]
  repeats: 3
