# As mag3_planar, but the middle magnet is magnetised transversely (body x): shapes leave the plane
# and twist. Three DoF per joint (exp map, torsion GJ = EI/(1+ν)).
name: mag3_spatial
description: three embedded magnets, transverse middle magnet (spatial)
robot: {length: 0.05, n_joints: 20, youngs_modulus: 1.0e6, poisson: 0.5, outer_diameter: 2.0e-3, planar: false}
magnets:
  - {s_rel: 0.3333333333333333, direction: [0, 0, 1], remanence: 1.44, diameter: 1.0e-3, height: 2.0e-3}
  - {s_rel: 0.6666666666666666, direction: [1, 0, 0], remanence: 1.44, diameter: 1.0e-3, height: 2.0e-3}
  - {s_rel: 1.0, direction: [0, 0, 1], remanence: 1.44, diameter: 1.0e-3, height: 2.0e-3}
loads:
  - {type: uniform_field, max_magnitude: 0.08}
