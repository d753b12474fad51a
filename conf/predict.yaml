# morphnet-predict: morphology of actuations from a trained surrogate (fast), optionally verified exactly.
#   morphnet-predict ckpt=outputs/train/…/checkpoints/surrogate.pt input=u.npy
#   morphnet-predict ckpt=best.ckpt input=test.h5 output=pred.csv verify=true
defaults:
  - scene: null       # scene=NAME: a shipped scene to check the checkpoint against (and to solve with
  - _self_            # verify=true; other physics, e.g. scene.robot.n_joints=…, needs allow_mismatch=true);
                      # none = the checkpoint's scene

ckpt: ???             # surrogate.pt or a morphnet-train .ckpt (loaded with weights_only: no pickled code)
input: ???            # .npy (n, n_u) | .csv (header = actuation names) | .h5 (a morphnet dataset's actuation)
columns: null         # a CSV without a header: the actuation name of each column, e.g. [B_x, B_z]
output: null          # .npy (structured array) | .csv; null = a table on stdout
overwrite: false      # replace an existing output (an output that is the input or the checkpoint: always refused)
allow_mismatch: false # accept scene= or an .h5 input of other physics than the checkpoint's (transfer study)
verify: false         # solve + label exactly and report the agreement per strategy
verify_max: null      # verify at most this many samples (the first ones); null = all
solver: {}            # overrides of the checkpoint's solver options for verify (e.g. +solver.method=direct)
fallback: null        # exact: solve + label exactly the low-confidence and out-of-domain samples
error_rate: null      # δ with fallback=exact: P(a returned label is not exact) ≤ δ (calibrated; 0 = solve all)
confidence: null      # 1 − α: that bound holds with probability 1 − α over the calibration draw (null: on average)
device: cpu
batch_size: 65536
max_rows: 20          # rows of the stdout table
threads: null

hydra:
  run:
    dir: outputs/predict/${now:%Y-%m-%d_%H-%M-%S}-${morphnet.run_id:}
  output_subdir: null
  job:
    chdir: false
