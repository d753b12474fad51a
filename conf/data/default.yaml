# Generated morphnet dataset (morphnet-generate / morphnet-merge output), split once with a seeded generator.
path: ???                 # HDF5 file (a generated file or a merged virtual file)
test_path: null           # separate test file (another seed); then `split` is (train, val) of `path`
allow_mismatch: false     # accept a test_path of other physics (robot, magnets, loads, solver, labeller) than
                          # `path` for a deliberate transfer study (reported); refused otherwise
split: [0.8, 0.1, 0.1]    # train, val, test fractions of `path` (with test_path: the first two, renormalised)
split_seed: 0
max_train_samples: null   # use at most this many training samples (learning curves)
strategies: null          # heads to train; null = every strategy labelled in the file
batch_size: 1024
eval_batch_size: 8192
num_workers: 0            # in-memory batches need no workers
in_memory: true           # false: read the training batches from the file (lazy per-process handles)
# filters and weights (training split; validation too when filter_val; the test split only drops
# unconverged samples and non-finite labels)
require_converged: true
require_stable: false
drop_ambiguous: true      # drop labels flagged ambiguous (margin below the labeller tol)
min_margin: 0.0           # rad; drop training samples whose label margin is smaller
margin_strategies: null   # strategies whose margin the filter uses; null = all trained
margin_weighting: none    # none | linear | sqrt: loss weight max(weight_floor, f(min(margin/margin_scale, 1)))
margin_scale: 0.01        # rad
weight_floor: 0.1
filter_val: true
# inputs: actuation (u) or points: noisy measurements of each equilibrium's centreline, resampled (a surrogate
# that classifies a seen shape; morphnet.sensing.classify_points). The measurement is simulated once per file.
inputs: actuation
# the dataset fields the network reads side by side; null = the file's own inputs (a generated dataset:
# actuation; a step dataset of morphnet-simulate steps.n=…: actuation_before, actuation — the class after the
# motion of the step between them); e.g. [actuation] trains a step dataset on the actuation after the step only
input_fields: null
points:
  n_points: 40            # measured points per shape, at uneven arc lengths
  noise: 0.005            # isotropic noise std, fraction of the robot length
  coverage: 1.0           # measured fraction of the length, from the tip
  features: 16            # resampled points the network reads (x, z per point planar; x, y, z spatial)
  seed: 0
