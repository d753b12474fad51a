# PRB accuracy against run time: tip error of the pseudo-rigid-body chain against continuum references
# (morphnet.references) for N joints in each layout, and the time per equilibrium of a batched solve; then
# every shipped scene at its own N on random actuations against its continuum or converged reference.
n_joints: [5, 10, 20, 40, 80, 160]
layouts: [hencky, gauss, uniform, grid]   # grid: Hencky with loads inside the robot on the link grid (those cases
                                          # only); N below a layout's fewest joints is skipped
cases: [tip_magnet, elastica, epm, magnets_planar, magnets_spatial, epm_inside, tendon, tdcr, tdcr_force,
        tendon_disks]   # see morphnet.bench.prb.CASES
repeats: 5          # timed solves per (case, layout, N); the median is reported
dtype: float64
scenes: [tip_magnet_planar, mag3_planar, mag3_planar_gravity, epm_planar, mag3_spatial, tendon_spatial,
         tdcr_2seg]
scene_layouts: [own, gauss]   # each scene with its own layout, and with the Gauss layout (same N)
scene_samples: 1000 # random actuations per shipped scene
converged_n: 160    # joints of a converged reference (spatial scenes: half), tip Richardson-extrapolated
expect: {max_median_tip_error: 2.0e-3, min_label_agreement: 0.997}
quick_overrides:    # applied when quick=true
  n_joints: [5, 10, 20, 40]
  repeats: 3
  scenes: [mag3_planar, tdcr_2seg]
  scene_samples: 64
  converged_n: 40
