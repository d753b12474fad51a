# Ø2×2 mm N52 tip magnet (7.2 mA·m²) steered by an external permanent magnet (Ø50×50 mm N52,
# |m_A| ≈ 112.5 A·m²) modelled as a point dipole; actuation = EPM position (x, z) and moment (x, z).
name: epm_planar
description: tip magnet and an external permanent magnet (planar)
robot: {length: 0.05, n_joints: 20, youngs_modulus: 1.0e6, poisson: 0.5, outer_diameter: 2.0e-3, planar: true}
magnets:
  - {s_rel: 1.0, direction: [0, 0, 1], remanence: 1.44, diameter: 2.0e-3, height: 2.0e-3}
loads:
  - type: dipole_field
    max_moment: 112.5
    position_bounds: [[-0.15, 0.12], [0.15, 0.2]]
    min_distance: 0.08
