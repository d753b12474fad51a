# mag3_planar held horizontally: gravity along −x acts on the silicone (ρ = 1100 kg/m³, wL³/EI ≈ 5)
# and on the magnets (N52, ρ ≈ 7500 kg/m³, Ø1×2 mm ≈ 11.8 mg).
name: mag3_planar_gravity
description: mag3_planar with gravity transverse to the robot
robot: {length: 0.05, n_joints: 20, youngs_modulus: 1.0e6, poisson: 0.5, outer_diameter: 2.0e-3, planar: true,
        density: 1100.0}
magnets:
  - {s_rel: 0.3333333333333333, direction: [0, 0, 1], remanence: 1.44, diameter: 1.0e-3, height: 2.0e-3, mass: 1.18e-5}
  - {s_rel: 0.6666666666666666, direction: [0, 0, -1], remanence: 1.44, diameter: 1.0e-3, height: 2.0e-3, mass: 1.18e-5}
  - {s_rel: 1.0, direction: [0, 0, 1], remanence: 1.44, diameter: 1.0e-3, height: 2.0e-3, mass: 1.18e-5}
loads:
  - {type: uniform_field, max_magnitude: 0.08}
  - {type: gravity, g: [-9.81, 0.0, 0.0]}
