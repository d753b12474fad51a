# Default sizes of morphnet-pipeline (≤ 15 min on a 2-core machine; see morphnet.pipeline.PipelineConfig).
n_train: 200000           # training file (5 % of it validates)
n_test: 50000             # test file, drawn with test_seed
workers: 2                # processes per file (shards merged into one file; the samples do not depend on it)
seed: 1
test_seed: 2
experiment: auto          # morphnet-train experiment: auto = conf/experiment/<scene>.yaml if it exists
epochs: 20
hidden: 64                # MLP width …
depth: 3                  # … and hidden layers
train_overrides: []       # more morphnet-train overrides, e.g. [data.batch_size=512]
reuse_training: true      # a re-run in the same out= skips training done with the same overrides and data
n_predict: 1048576        # random actuations timed through the surrogate
n_exact: 4000             # random actuations solved + labelled exactly (speed-up, agreement)
error_rates: [0.0, 0.0001, 0.001]  # δ of the hybrid predict(fallback=exact, error_rate=δ) on those actuations
grid_nx: 121              # class map: field angle …
grid_ny: 40               # … × |B|
n_shapes: 60              # random equilibria in the shape figures
n_targets: 32             # random feasible inverse targets
target_direction: random  # random (a new direction per target) | initial | distal
target_seed: 1
inverse_overrides: []     # morphnet-inverse overrides, e.g. [options.n_starts=8]
n_inverse_figures: 4      # inverse targets drawn
