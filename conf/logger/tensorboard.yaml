# TensorBoard (skipped with a warning when the tensorboard package is not installed).
tensorboard:
  name: tensorboard
  version: null
