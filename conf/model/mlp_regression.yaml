# MLP with a regression head on the per-link projections v·t_k of the initial strategy (warm starts).
defaults:
  - mlp
  - _self_
regression: projections_initial
optim:
  regression_weight: 1.0
