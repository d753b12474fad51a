# Uniform-field vectors as magnitude × direction (direction uniform on the circle/sphere); any other
# actuation columns uniform in scene.bounds. Default: uniform in the ball |B| ≤ the scene's field bound.
name: field
magnitude: ball         # ball (|B|^dim uniform) | uniform | log_uniform | power (min + (max-min)·U^exponent)
min_magnitude: 0.0      # T
max_magnitude: null     # T; null = the scene's uniform_field max_magnitude
exponent: 1.0           # for magnitude=power
