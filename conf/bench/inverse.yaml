# inverse suite: success rate and time of the inverse solver (cold starts, surrogate warm starts, scipy).
scenes: [mag3_planar, mag3_spatial]
n: 200              # targets per scene
latency: 20         # targets timed one at a time (latency)
scipy_n: 40         # targets for the full-space scipy reference
methods: [cold, warm, scipy]
ckpt: null          # surrogate checkpoint for warm starts (null: train a small one)
n_starts: 4
seed: 1
