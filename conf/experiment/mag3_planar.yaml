# @package _global_
# Benchmark recipe for mag3_planar (≥ 2·10⁵ training samples; test file generated with another seed):
#   morphnet-train experiment=mag3_planar data.path=train.h5 data.test_path=test.h5
defaults:
  - override /model: mlp
data:
  split: [0.9, 0.05, 0.05]   # with data.test_path: train/val = the first two, renormalised (95 % / 5 %)
  batch_size: 1024
model:
  hidden: 64              # 64x3 + field features + angle harmonics: ≥ 99.7 % on every strategy at 1.9·10⁵
  depth: 3                # samples, ~6·10⁵ predictions/s on one core (morphnet-bench 'suites=[surrogate]')
  harmonics: 4
  optim:
    lr: 3.0e-3
trainer:
  max_epochs: 20
