# Small, fast MLP (smoke tests, CPU throughput).
defaults:
  - mlp
  - _self_
hidden: 64
depth: 2
