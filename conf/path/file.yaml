# A path from a file, read by meaning: .npy ((T, n_u) or (B, T, n_u), the scene's actuation order),
# .csv (a header naming the actuation columns, any order; an optional `path` column numbers the paths of a
# batch) or .h5 (dataset `path` or `actuation`, of the same scene), SI.
kind: file
magnitude: null
start: null
stop: null
angle: 90.0
steps: 1
back: false
file: ???
columns: null     # a CSV file without a header: the actuation name of each column, e.g. [B_x, B_z]
allow_mismatch: false  # accept an .h5 recording another scene (other physics): a transfer study
