# Three Ø1×2 mm N52 magnets at L/3, 2L/3, L with axial moments +, −, + (J/C/S multimodal robot).
# Fields up to 80 mT (eMNS range; β ≈ 9 per magnet) cover the J, C and S classes.
name: mag3_planar
description: three opposite-magnetised embedded magnets in a uniform field (planar, default scene)
robot: {length: 0.05, n_joints: 20, youngs_modulus: 1.0e6, poisson: 0.5, outer_diameter: 2.0e-3, planar: true}
magnets:
  - {s_rel: 0.3333333333333333, direction: [0, 0, 1], remanence: 1.44, diameter: 1.0e-3, height: 2.0e-3}
  - {s_rel: 0.6666666666666666, direction: [0, 0, -1], remanence: 1.44, diameter: 1.0e-3, height: 2.0e-3}
  - {s_rel: 1.0, direction: [0, 0, 1], remanence: 1.44, diameter: 1.0e-3, height: 2.0e-3}
loads:
  - {type: uniform_field, max_magnitude: 0.08}
