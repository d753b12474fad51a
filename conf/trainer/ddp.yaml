# Multi-GPU / multi-node DDP (Lightning launches or joins the ranks: torchrun, Slurm, or one process per
# device). Not with Hydra multirun locally (it hangs): use the submitit launcher, or trainer=ddp_spawn.
defaults:
  - default
  - _self_
accelerator: gpu
devices: 2
num_nodes: 1
strategy: ddp
sync_batchnorm: false
