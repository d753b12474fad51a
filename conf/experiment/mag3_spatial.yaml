# @package _global_
# Recipe for mag3_spatial (3-D field; the field direction on the sphere is a model feature):
#   morphnet-train experiment=mag3_spatial data.path=train.h5 data.test_path=test.h5
defaults:
  - override /model: mlp
data:
  split: [0.9, 0.05, 0.05]   # with data.test_path: train/val = the first two, renormalised (95 % / 5 %)
  batch_size: 1024
model:
  hidden: 256
  depth: 3
trainer:
  max_epochs: 40
