# Hybrid prediction Surrogate.predict(u, fallback="exact", error_rate=δ) on fresh samples: fallback rate,
# agreement with the exact labels and throughput against the exact solve + label (morphnet.bench.hybrid).
data:               # data and training: the surrogate suite's keys (conf/bench/surrogate.yaml), one run
  scene: mag3_planar
  n_joints: null
  n_train: 200000   # samples of the training file (seed 1)
  n_test: 50000     # samples of the test file (seed 2): the conformal calibration set
  seed: 1
  test_seed: 2
  solver: continuation
  models: [[64, 3]]
  fractions: [1.0]
  epochs: 20
  experiment: mag3_planar
  extra: [plots=false, threads=2]   # morphnet-train overrides: 2 training threads
  work_dir: null    # data files and the training run (null: <report folder>/hybrid_work; reused if complete)
n_fresh: 100000     # fresh actuations from the dataset sampler (seed 3), solved and labelled exactly once
error_rates: [0.0, 1.0e-4, 1.0e-3]   # δ (also 1/(n_calibration + 1), the smallest that lets the network answer)
confidence: 0.95    # also the rows of the high-probability rule at this confidence
quick_overrides:
  data: {n_train: 20000, n_test: 5000, epochs: 4}
  n_fresh: 5000
