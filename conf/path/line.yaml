# Straight between two actuations (lists in the scene's actuation layout, SI).
kind: line
magnitude: null
start: ???
stop: ???
angle: 90.0
steps: 100
back: false
file: null
