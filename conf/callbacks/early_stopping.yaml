defaults:
  - default
  - _self_
early_stopping:
  monitor: val/loss
  mode: min
  patience: 8
  min_delta: 0.0
