# Wider and deeper residual MLP with angle harmonics (large data sets).
defaults:
  - mlp
  - _self_
hidden: 512
depth: 4
residual: true
harmonics: 4
