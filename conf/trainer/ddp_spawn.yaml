# DDP with spawned worker processes (safe under Hydra multirun on one machine).
defaults:
  - default
  - _self_
accelerator: auto
devices: 2
strategy: ddp_spawn
