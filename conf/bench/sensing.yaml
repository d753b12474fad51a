# Measured shapes: label error of raw sign changes vs persistence count vs fitted shape against the noise,
# fit error and interval coverage, fit throughput (morphnet.bench.sensing). Synthetic measurements of known
# equilibria of every shipped scene: n_points at uneven arc lengths, Gaussian noise σ = noise·L.
scenes: [epm_planar, mag3_planar, mag3_planar_gravity, mag3_spatial, tdcr_2seg, tendon_spatial, tip_magnet_planar]
noise: [0.0, 0.0025, 0.005, 0.01, 0.015, 0.02]
n: 150              # equilibria per scene and noise level
n_max: 40           # of which the persistence "max" (branch and bound, ~0.1 s per noisy curve) labels
n_points: 40        # measured points per curve
seed: 0
throughput_n: 512   # mag3_planar fits in one call for the throughput
throughput_noise: 0.005
throughput_repeats: 3  # interleaved calls of the kernel and the torch path (medians)
quick_overrides:
  scenes: [mag3_planar, mag3_spatial]
  noise: [0.0, 0.005, 0.02]
  n: 24
  n_max: 4
  throughput_n: 64
  throughput_repeats: 1
