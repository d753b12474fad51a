# Two-segment tendon-driven continuum robot (TDCR): the benchmark robot of Rao, Peyron, Lilge and
# Burgner-Kahrs (2021), "How to model tendon-driven continuum robots and benchmark modelling performance".
# Two 0.2 m segments on a nitinol backbone (E = 54 GPa, ν = 0.3, Ø1.4 mm); three tendons per segment at
# 90°, −30°, 210° on a 10 mm pitch radius; segment-1 tendons end at 0.2 m, segment-2 tendons at 0.4 m and
# pass through segment 1; tensions 0–4 N. Tendons run parallel to the backbone (continuum routing); the
# physical robot's 10 disks per segment are `routing: disks, disks: 10` (straight between holes).
# Add `{type: tip_force, max_magnitude: F}` to the loads for an external tip force.
name: tdcr_2seg
description: two-segment tendon-driven continuum robot (Rao et al. 2021 benchmark, spatial)
robot: {length: 0.4, n_joints: 20, youngs_modulus: 54.0e9, poisson: 0.3, outer_diameter: 1.4e-3, planar: false}
loads:
  - {type: tendon, offset: 0.01, psi: 1.5707963267948966, s_end: 0.2, max_tension: 4.0, name: T1}
  - {type: tendon, offset: 0.01, psi: -0.5235987755982988, s_end: 0.2, max_tension: 4.0, name: T2}
  - {type: tendon, offset: 0.01, psi: 3.6651914291880923, s_end: 0.2, max_tension: 4.0, name: T3}
  - {type: tendon, offset: 0.01, psi: 1.5707963267948966, s_end: 0.4, max_tension: 4.0, name: T4}
  - {type: tendon, offset: 0.01, psi: -0.5235987755982988, s_end: 0.4, max_tension: 4.0, name: T5}
  - {type: tendon, offset: 0.01, psi: 3.6651914291880923, s_end: 0.4, max_tension: 4.0, name: T6}
