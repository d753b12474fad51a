# Equilibrium solver options (morphnet.equilibrium.SolverOptions); unknown keys are rejected.
method: continuation   # continuation (quasi-static ramp from rest, the default branch rule) | direct
steps: 8               # most continuation increments
step_load: 2.0         # dimensionless load level per increment (sizes the ramp per sample)
tol: null              # Newton correction tolerance (rad); null = 1e-10 (float64) / 1e-4 (float32)
step_tol: 1.0e-5
max_iter: 100
step_max_iter: 40
max_step: 0.5
min_substep: 0.001953125
stability_tol: 1.0e-9
chunk_size: null       # samples per chunk; null = from the problem size (memory bound)
backend: auto          # auto (fused numba kernel for CPU float64 solves of covered scenes, else torch) | torch | fused
