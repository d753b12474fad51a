# Morse labeller: throughput, and the sampled spherical search (the seed's method) against the exact
# maximum over the sphere: error rate against the number of directions and the time per curve.
n_links: 21
step: 0.45          # turning per link of the random-walk curves (rad)
n_fixed: 200000     # curves for the cheap strategies (fixed direction, initial)
n_max: 20000        # curves for the exact maximum
n_sampled: 2000     # curves for the sampled search
n_directions: [20, 50, 200, 1000, 5000]
repeats: 5
equilibria: {scene: mag3_spatial, n: 1000, seed: 0}   # also real equilibrium shapes (n: 0 to skip)
# the robust max label of random-field equilibria against float32 tangents, perturbed tangents and the
# chain with n_joints joints, its time against max_exact, its certified fraction (n: 0 to skip)
robustness: {scene: mag3_spatial, n: 10000, n_joints: 80, perturbation: 1.0e-12, seed: 0}
quick_overrides:
  n_fixed: 50000
  n_max: 2000
  n_sampled: 300
  n_directions: [20, 200, 1000]
  repeats: 2
  equilibria: {scene: mag3_spatial, n: 100, seed: 0}
  robustness: {n: 100}
