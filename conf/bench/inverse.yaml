# inverse suite: verified success rate and time per target of the inverse solver — cold starts, surrogate
# warm starts and the SciPy full-space reference (keys: see morphnet.bench.inverse).
scenes: [mag3_planar, mag3_spatial]
n: 200              # random feasible targets per scene
latency: 20         # targets timed one call each (latency)
scipy_n: 40         # targets for the full-space SciPy reference
methods: [cold, warm, scipy]
ckpt: null          # {scene: surrogate.pt} (a θ-regression head scores any direction); null: the default
                    # surrogate below
ranker: surrogate   # surrogate (ckpt, else the default surrogate) | pool (the stand-in PoolRanker: kernel
                    # interpolation of exact equilibria on a Sobol pool, no training)
surrogate:          # the default warm-start surrogate per scene: trained once (≈ 30 s planar, 2.5 min
                    # spatial), then reused from cache_dir while these settings stay the same
  n_train: {mag3_planar: 100000, mag3_spatial: 20000}   # an int applies to every scene
  n_test: 2000
  seed: 11
  solver: continuation
  hidden: 64
  depth: 3
  epochs: 20
cache_dir: outputs/bench/cache   # relative to the working directory; null: inside the report folder
pool_ranker: 1024   # pool size of the stand-in ranker
n_starts: 4
seed: 1
