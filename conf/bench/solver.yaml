# Batched solver against per-sample scipy (trust-exact, same energy: a direct solve from rest and the same
# continuation ramp) on the same random actuations; float32 vs float64; continuation vs direct branch
# agreement; then every scene against the number of joints (time per Newton iteration).
scenes: [mag3_planar, tip_magnet_planar, mag3_planar_gravity, epm_planar, mag3_spatial, tendon_spatial, tdcr_2seg]
n: {mag3_planar: 10000, tip_magnet_planar: 10000, mag3_planar_gravity: 4000, epm_planar: 2000,
    mag3_spatial: 2000, tendon_spatial: 2000, tdcr_2seg: 2000}     # torch batch (an int: every scene)
scipy_n: {mag3_planar: 200, tip_magnet_planar: 200, mag3_planar_gravity: 100, epm_planar: 100,
          mag3_spatial: 50, tendon_spatial: 50, tdcr_2seg: 50}      # per-sample scipy subset
repeats: 3          # interleaved repeats (torch f64, scipy, torch f32, torch direct); medians reported
seed: 0
chunk_size: null    # Scene.solve chunk size (null: automatic)
scipy_maxiter: 200  # trust-exact iterations per ramp increment
direct: true        # also solve with method=direct and compare branches
mem_probe: false    # measure peak RSS of one batch in a fresh subprocess
sweep_n_joints: [20, 40, 80, 160]   # N of the scaling sweep
sweep_n: {mag3_planar: 2048, tip_magnet_planar: 2048, mag3_planar_gravity: 1024, epm_planar: 512,
          mag3_spatial: 256, tendon_spatial: 256, tdcr_2seg: 256}    # samples per N
quick_overrides:
  scenes: [mag3_planar]
  n: 300
  scipy_n: 10
  repeats: 1
  sweep_n_joints: [20, 40]
  sweep_n: 64
