# morphnet-bench: how accurate each part of morphnet is for the time it costs, and how the numerics behave
# (error against run time of the PRB model, the batched solver, the Morse labeller, dataset generation, the
# surrogate, the hybrid prediction and the inverse solver; the stability report). Writes report.md,
# report.json and PNG figures into `out`. A suite's keys are set under its name: surrogate.scene=mag3_spatial.
#
#   morphnet-bench                                  # every suite, full sizes
#   morphnet-bench suites=[prb,solver] quick=true   # a subset, small sizes (each suite < 1 min)
#   morphnet-bench prb.n_joints=[10,20,40] out=/tmp/report
defaults:
  - _self_
  - bench@prb: prb
  - bench@solver: solver
  - bench@labeller: labeller
  - bench@datagen: datagen
  - bench@surrogate: surrogate
  - bench@hybrid: hybrid
  - bench@inverse: inverse
  - bench@trace: trace
  - bench@sensing: sensing
  - bench@certify: certify
  - bench@dynamics: dynamics
  - optional bench@stability: stability

suites: [prb, solver, labeller, datagen, surrogate, hybrid, inverse, stability, trace, sensing, certify, dynamics]
quick: false        # small sizes (the tests, pipeline=quick)
threads: 1          # torch intra-op threads (on 2 shared cores one thread is fastest, see README)
out: null           # report folder; null = the Hydra run directory (outputs/bench/<time>)
title: morphnet benchmark report

hydra:
  callbacks:  # an earlier run's .hydra/ records in a reused run dir move to .hydra/previous/<time>/
    keep_records: {_target_: morphnet.util.hydra.KeepRunRecords}
  run:
    dir: outputs/bench/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
