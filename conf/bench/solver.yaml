# Batched solver against per-sample scipy (trust-exact, same energy and continuation ramp) on the same
# random fields; float32 vs float64; continuation vs direct branch agreement.
scenes: [mag3_planar, mag3_spatial]
n: {mag3_planar: 10000, mag3_spatial: 2000}     # torch batch (an int applies to every scene)
scipy_n: {mag3_planar: 200, mag3_spatial: 50}   # per-sample scipy subset (the first of the batch)
repeats: 3          # interleaved repeats (torch f64, scipy, torch f32, torch direct); medians reported
seed: 0
chunk_size: null    # Scene.solve chunk size (null: automatic)
scipy_maxiter: 200  # trust-exact iterations per ramp increment
direct: true        # also solve with method=direct and compare branches
mem_probe: false    # measure peak RSS of one batch in a fresh subprocess
quick_overrides:
  n: 300
  scipy_n: 10
  repeats: 1
