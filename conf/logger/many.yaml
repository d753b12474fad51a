defaults:
  - csv
  - tensorboard
  - _self_
