# A path from a file: .npy, .csv (one actuation per row) or .h5 (dataset `path` or `actuation`),
# (T, n_u) or (B, T, n_u), SI.
kind: file
magnitude: null
start: null
stop: null
angle: 90.0
steps: 1
back: false
file: ???
