# Field angle swept at fixed |B| (uniform-field scenes), degrees from +z toward +x.
kind: rotate
magnitude: null      # |B| (T); null = the scene's field bound
start: 0.0
stop: 360.0
angle: 90.0          # (ramp only)
steps: 360
back: true           # then back to start
file: null
