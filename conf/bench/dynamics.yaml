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
damping_ratio: 0.2     # Kelvin–Voigt, first mode
planar_target: 1.0e+5
spatial_target: 1.0e+4
planar_scene: mag3_planar     # field steps on a shipped scene (rod density, magnet masses); "" skips
spatial_scene: mag3_spatial
quick_overrides:
  n_joints: [10, 20]
  steps_per_period: [20, 40]
  elastica_elements: [10]
  batches: [1, 100]
  spatial_batches: [10]
  throughput_steps: 10
