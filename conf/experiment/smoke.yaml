# @package _global_
# A few seconds of training (smoke tests of a new data set): small MLP, 3 epochs, no plots.
defaults:
  - override /model: mlp_small
trainer:
  max_epochs: 3
  enable_model_summary: false
plots: false
