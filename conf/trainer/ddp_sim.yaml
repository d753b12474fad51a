# Simulated DDP on two CPU processes (tests): ddp_spawn, gloo backend.
defaults:
  - default
  - _self_
accelerator: cpu
devices: 2
strategy: ddp_spawn
