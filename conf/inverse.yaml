# morphnet-inverse: actuations whose (default-branch) equilibrium has chosen critical points.
#   morphnet-inverse 'targets=[{joint: 10, direction: initial}]'
#   morphnet-inverse scene=mag3_spatial targets_file=targets.yaml ranker=pool
#   morphnet-inverse 'targets=[{count: S}]' ranker=surrogate ckpt=surrogate.pt
defaults:
  - scene: mag3_planar
  - solver: default        # the default branch rule used for start equilibria and verification
  - _self_

# A target: joint (int 1..N or a list) | count (int or class name, e.g. C/S along initial), direction
# (initial | distal | [x, y, z] | planar [x, z]), alpha, epsilon, margin (rad), lower/upper/field_max
# (bounds replacing the scene's), name.
targets:
  - {joint: 20, direction: initial}
targets_file: null         # YAML or JSON file with a list of targets (or {targets: [...]}); replaces `targets`

formulation: reduced       # reduced (IFT/adjoint, batched) | full (SciPy SLSQP, equilibrium as constraint)
ranker: none               # none (cold starts) | pool (stand-in: kernel interpolation of an exact pool) | surrogate
ckpt: null                 # surrogate checkpoint (ranker=surrogate)
pool_ranker: {n: 1024, kind: kernel, seed: 12345}

options:                   # morphnet.inverse.InverseOptions (unknown keys are rejected)
  stop: feasible           # feasible | optimal
  centre: 0.5
  n_starts: 4
  pool_size: 2048
  low_load: 0.8            # warm: near-best candidates (score ≥ 0.8 × best) least loaded first (cheaper solves)
  shortlist_first: 1       # warm: best-ranked candidates solved (and verified) before the rest of the shortlist
  max_iter: 60
  seed: 0

threads: 1                 # torch intra-op threads (1 is fastest for these small batched problems)
plot: true                 # one PNG per target: verified shape, critical joints, target joint, direction
save: true                 # result.json with u*, status, labels and the verified shape
overwrite: false           # replace another run's result.json / u_star.npy / figures in the run directory

hydra:
  callbacks:  # an earlier run's .hydra/ records in a reused run dir move to .hydra/previous/<time>/
    keep_records: {_target_: morphnet.util.hydra.KeepRunRecords}
  run:
    dir: outputs/inverse/${scene.name}/${now:%Y-%m-%d_%H-%M-%S}-${morphnet.run_id:}
  job:
    chdir: false
