# PRB dynamics: a tip-force step on a clamped-free rod against the continuum modal solution (error against
# wall time, side by side with PyElastica when installed: pip install -e ".[elastica]"), and throughput of
# batched damped steps (sample-steps/s, one thread, float64).
n_joints: [10, 20, 40]
steps_per_period: [20, 80, 320, 1280]   # dt = T1 / steps
periods: 1.0
alpha: 1.0e-3          # PL²/EI: linear regime, where the modal solution is the continuum reference
slenderness: 50.0      # L / d
modes: 16
elastica_elements: [10, 20, 40]   # [] skips PyElastica
elastica_courant: 0.2  # dt = courant · min(dl, d/4) / sqrt(E/ρ) (PyElastica is explicit); [] skips it
throughput_joints: 20
batches: [1, 100, 1000, 4000]
spatial_batches: [1, 100, 1000]
throughput_steps: 40
throughput_sample_steps: 4000   # at least this many sample-steps per row (a batch of one: 4000 steps)
damping_ratio: 0.2     # Kelvin–Voigt, first mode
planar_target: 1.0e+5
spatial_target: 1.0e+4
planar_scene: mag3_planar     # field steps on a shipped scene (rod density, magnet masses); "" skips
spatial_scene: mag3_spatial
adaptive_joints: 20    # adaptive steps: a damped field step through a fold (tip-magnet rod), fixed against
adaptive_periods: 8.0  #   error-controlled steps, error against a fixed step of T1/1280
adaptive_fixed: [1, 2, 4, 8, 16, 32]        # fixed steps T1/(10 k)
adaptive_rtol: [1.0e-3, 1.0e-4, 1.0e-5, 1.0e-6]   # atol = rtol / 100 (rad)
adaptive_backends: [auto, torch]   # auto: the fused kernel (one sample each)
adaptive_batch: 100    # and a batch (β from 1.2 to 2) on auto; 1 skips it
map_scene: mag3_planar # dynamic morphology map (rotation rate × |B| against the trace); "" skips
map_joints: 10
map_start: 0.0         # field angle (deg) turned from …
map_stop: 270.0        # … to
map_turn_periods: [10.0, 5.0, 2.0, 1.0, 0.5, 0.3, 0.2, 0.1, 0.05, 0.03]   # time of the turn (first periods)
map_fields: [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0]          # |B| (fractions of the bound)
map_damping: 0.05      # Kelvin–Voigt ratio of the first mode
map_settle_periods: 6.0
map_steps_per_period: 80   # T1/20 leaves the fast turns at full field FAILED or halved; T1/160 changes one cell of 100
quick_overrides:
  n_joints: [10, 20]
  steps_per_period: [20, 40]
  elastica_elements: [10]
  batches: [1, 100]
  spatial_batches: [10]
  throughput_steps: 10
  throughput_sample_steps: 40
  adaptive_joints: 8
  adaptive_periods: 4.0
  adaptive_fixed: [2, 8]
  adaptive_rtol: [1.0e-4]
  adaptive_batch: 4
  map_turn_periods: [5.0, 0.3, 0.03]
  map_fields: [0.4, 1.0]
