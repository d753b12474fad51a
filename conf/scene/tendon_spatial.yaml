# Three tendons at 0°, 120°, 240° around the axis, 0.8 mm off the centreline, anchored at the tip.
# T r L/EI ≈ 51 T[N]: 0.1 N bends the robot by ≈ 5 rad.
name: tendon_spatial
description: three tendons at 120° (spatial)
robot: {length: 0.05, n_joints: 20, youngs_modulus: 1.0e6, poisson: 0.5, outer_diameter: 2.0e-3, planar: false}
loads:
  - {type: tendon, offset: 8.0e-4, psi: 0.0, max_tension: 0.1}
  - {type: tendon, offset: 8.0e-4, psi: 2.0943951023931953, max_tension: 0.1}
  - {type: tendon, offset: 8.0e-4, psi: 4.1887902047863905, max_tension: 0.1}
