# Tracing along paths: rotating-field paths on a scene (throughput against the number of paths traced
# together, one thread) and the fold location against the tip-magnet formula.
scene: mag3_planar
n_paths: 1000         # the benchmark: 1000 paths × 360 steps (target: within target_s on one thread)
steps: 360
max_field: 0.08       # T: |B| from max_field / n_paths to max_field
batches: [10, 100]    # smaller batches traced first (throughput against batch size)
repeats: 3            # interleaved runs of the default backend and backend=torch per batch (CPU-time medians)
solve_subset: 2000    # default-rule solves timed on this many of the traced actuations
betas: [1.5, 2.0, 3.0]
fold_steps: 360       # steps per turn of the tip-magnet fold check
target_s: 60.0
quick_overrides:
  n_paths: 50
  steps: 90
  batches: [10]
  repeats: 1
  solve_subset: 200
  betas: [2.0]
  fold_steps: 180
