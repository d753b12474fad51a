# From zero to an actuation: the field at `angle` (deg from +z toward +x) and `magnitude`, or `stop`.
kind: ramp
magnitude: null      # |B| (T) at the end; null = the scene's field bound
start: null
stop: null           # the end actuation (list, SI); replaces angle and magnitude (e.g. tensions)
angle: 90.0
steps: 100
back: true
file: null
