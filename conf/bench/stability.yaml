# Stability suite of morphnet-bench (issue 7): morphnet.bench.stability.run(cfg.stability, out_dir, quick, echo).
# Composed by conf/bench.yaml as `bench@stability: stability`. Each case's `quick:` entries replace its own
# when quick=true (tests, pipeline=quick). `expect:` holds the documented minimums the checks assert.
seed: 0
dtypes: [float64, float32]        # default per case; a case may list its own
cases: [stiffness_spread, stiffness_scale, strong_fields, pitchfork, joint_count, stiff_segments,
        morse_degenerate, tendon_zigzag]

stiffness_spread:                 # EI(s) = EI0 * ratio^(s/L - 1/2)
  ratios: [1.0, 1.0e+2, 1.0e+4, 1.0e+6, 1.0e+8]
  scenes: [tip_planar, mag3_planar, mag3_spatial]
  n_joints: 20
  spatial_n_joints: 10
  n_samples: 64
  spatial_n_samples: 16
  # float32 at r = 1e8: a few MAX_ITER (95 % measured), same cause as stiff_segments
  expect: {min_converged_float64: 1.0, min_converged_float32: 0.75, max_error_float64: 1.0e-8,
           max_error_float32: 1.0e-3}
  quick: {ratios: [1.0, 1.0e+8], n_samples: 8, spatial_n_samples: 2}

stiffness_scale:                  # uniform EI * f with the field * f: same dimensionless problem
  factors: [1.0e-4, 1.0e-2, 1.0, 1.0e+2, 1.0e+4]
  scenes: [mag3_planar, mag3_spatial]
  n_joints: 20
  spatial_n_joints: 10
  n_samples: 64
  spatial_n_samples: 16
  expect: {min_converged: 1.0, max_error_float64: 1.0e-9, max_error_float32: 1.0e-3}
  quick: {factors: [1.0e-4, 1.0e+4], n_samples: 8, spatial_n_samples: 2}

strong_fields:                    # tip magnet up to beta = 50; very soft three-magnet robot
  betas: [1.0, 2.0, 5.0, 10.0, 20.0, 35.0, 50.0]
  n_phi: 15                       # random field angles per beta (plus 0.999 pi)
  scenes: [tip_planar, tip_spatial]
  n_joints: 40
  spatial_n_joints: 10
  variants:                       # solver options compared (the first is the default, also in float32)
    - {label: default}
    - {label: steps=4, steps: 4}
    - {label: steps=2, steps: 2}
    - {label: direct, method: direct}
  mag3_betas: [2.0, 5.0, 10.0, 20.0, 50.0]   # m|B_max|L/EI per magnet
  mag3_field: 0.08
  n_joints_mag3: 20
  mag3_n_samples: 48
  expect: {min_converged_default: 1.0, min_on_branch_default: 1.0, max_error_float64: 1.0e-8,
           min_converged_mag3: 1.0}
  quick: {betas: [5.0, 50.0], n_phi: 2, mag3_betas: [20.0], mag3_n_samples: 4,
          variants: [{label: default}, {label: direct, method: direct}]}

pitchfork:                        # field at pi, pi - delta, pi + delta around beta = 1
  betas: [0.5, 0.9, 0.99, 0.999, 1.0, 1.001, 1.01, 1.1, 1.5, 2.0, 4.0]
  delta: 1.0e-3
  scenes: [tip_planar, tip_spatial]
  n_joints: 20
  spatial_n_joints: 10
  force_ratios: [0.5, 0.9, 0.99, 0.999, 1.001, 1.01, 1.1, 1.5]   # alpha / alpha_c (dead tip force)
  expect: {flag_band: 0.015, neutral_tol: 1.0e-6, max_error_float64: 1.0e-8, max_eig_error_float64: 1.0e-8}
  quick: {betas: [0.5, 1.0, 1.01, 2.0], force_ratios: [0.9, 1.1]}

joint_count:
  n_joints: [3, 5, 10, 20, 50, 100, 200, 400]   # the three-magnet robot has three elastic sections
  spatial_n_joints: [5, 10, 20, 40, 60]
  scenes: [tip_planar, mag3_planar, mag3_spatial]
  n_samples: 32
  spatial_n_samples: 8
  expect: {min_converged_float64: 1.0, min_converged_float32: 1.0, max_error_float64: 1.0e-8,
           max_float32_tip_diff: 1.0e-3}
  quick: {n_joints: [3, 400], spatial_n_joints: [5], n_samples: 4, spatial_n_samples: 2}

stiff_segments:                   # 2 mm magnet segments ratio x stiffer, and rigid segments
  ratios: [1.0e+2, 1.0e+4, 1.0e+6, 1.0e+8]
  scenes: [tip_planar, mag3_planar, mag3_spatial]
  n_joints: 100
  spatial_n_joints: 30
  n_samples: 32
  spatial_n_samples: 6
  # float32 is only claimed up to float32_max_ratio (beyond it fails: see the report)
  expect: {min_converged_float64: 1.0, min_converged_float32: 1.0, max_error_float64: 1.0e-8,
           max_error_float32: 1.0e-3, float32_max_ratio: 1.0e+4}
  quick: {ratios: [1.0e+4], n_joints: 40, spatial_n_joints: 12, n_samples: 4, spatial_n_samples: 2}

morse_degenerate:                 # tip angle pi/2 +- eps; nearly planar spatial curves
  eps: [1.0e-2, 1.0e-3, 1.0e-4, 1.0e-5, 1.0e-6, 1.0e-7, 1.0e-8, 1.0e-10, 1.0e-12, 0.0]
  label_tol: 1.0e-6
  n_joints: 20
  deltas: [0.0, 1.0e-10, 1.0e-8, 1.0e-6, 1.0e-4, 1.0e-2]
  spatial_n_joints: 20
  spatial_n_samples: 32
  expect: {max_wrong_unflagged_float64: 0, max_margin_error_float64: 1.0e-9}
  quick: {eps: [1.0e-2, 1.0e-6, 1.0e-10, 0.0], deltas: [0.0, 1.0e-6], spatial_n_samples: 4}

tendon_zigzag:                    # parallel and disk routing; z = sum T l^2 / (4 EI) across 1
  offset: 8.0e-4
  max_tension: 0.1
  scenes: [tendon_planar, tendon_spatial]
  n_joints: [4, 6, 8, 12, 20, 40]
  n_tensions: 16
  spatial_n_joints: [7, 10, 20]
  spatial_n_samples: 4
  solver: {}                      # SolverOptions overrides for this case (the defaults in the full run)
  expect: {min_converged_below: 1.0, z_always_flagged: 1.5}
  # quick: a hopeless sample costs the whole default budget (seconds); a smaller one keeps the test fast
  quick: {n_joints: [6, 20], n_tensions: 3, spatial_n_joints: [20], spatial_n_samples: 2, dtypes: [float64],
          solver: {max_iter: 30, step_max_iter: 20, min_substep: 0.03125}}
