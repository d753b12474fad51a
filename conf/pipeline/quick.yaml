# morphnet-pipeline pipeline=quick: the whole job in ≤ 2 min (smaller data, fewer epochs and targets).
defaults:
  - default
  - _self_

n_train: 30000
n_test: 5000
epochs: 10
n_predict: 131072
n_exact: 1000
grid_nx: 61
grid_ny: 20
n_shapes: 40
n_targets: 8
n_inverse_figures: 2
