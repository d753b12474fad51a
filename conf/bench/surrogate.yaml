# Learned surrogate: test accuracy against training time (model size, training-set size) and prediction
# throughput against the exact solve + label, on data made by the dataset generator.
scene: mag3_planar
n_joints: null      # override the scene's robot.n_joints
n_train: 200000     # samples of the training file
n_test: 50000       # samples of the test file (drawn with test_seed)
seed: 1
test_seed: 2
solver: continuation            # solver.method of the generated data (continuation | direct)
models: [[64, 3], [128, 3]]     # [hidden, depth]
fractions: [0.1, 1.0]           # training-set fractions (learning curve)
epochs: 20
experiment: mag3_planar         # experiment config applied to every training run (null: none)
extra: []                       # more morphnet-train overrides
n_predict: 1048576
n_exact: 4000
work_dir: null      # data files and training runs (null: <report folder>/surrogate_work; reused if complete)
quick_overrides:
  n_train: 20000
  n_test: 5000
  solver: direct
  models: [[64, 3]]
  fractions: [1.0]
  epochs: 5
  n_predict: 65536
  n_exact: 1000
