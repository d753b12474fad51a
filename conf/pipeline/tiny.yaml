# morphnet-pipeline pipeline=tiny: a smoke run (tests; well under a minute on one core).
defaults:
  - default
  - _self_

n_train: 4000
n_test: 1000
epochs: 2
train_overrides: [data.batch_size=128]
n_predict: 16384
n_exact: 200
grid_nx: 31
grid_ny: 8
n_shapes: 12
n_targets: 2
n_inverse_figures: 1
