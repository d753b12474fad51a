# One Ø1×2 mm N52 tip magnet (axial) on a 50 mm, Ø2 mm, E = 1 MPa rod in a uniform field.
# β = mBL/EI ≈ 115 B[T]; at |B| = 30 mT β ≈ 3.4 (bistable for fields near 90°+).
name: tip_magnet_planar
description: tip magnet in a uniform field (planar)
robot: {length: 0.05, n_joints: 20, youngs_modulus: 1.0e6, poisson: 0.5, outer_diameter: 2.0e-3, planar: true}
magnets:
  - {s_rel: 1.0, direction: [0, 0, 1], remanence: 1.44, diameter: 1.0e-3, height: 2.0e-3}
loads:
  - {type: uniform_field, max_magnitude: 0.03}
