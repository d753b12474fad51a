# Certified labels (morphnet.certify) against continuum references: certified rate, certified-but-wrong
# labels with a 95 % bound, cost against the solve, true tangent error against the bound (warm reference).
# The measurements in the README used n = 100000 per scene (mag3_spatial: see there).
scenes:
  - {name: mag3_planar, n: 20000}                        # exact chains of arcs
  - {name: tdcr_2seg, n: 4000}                           # Kirchhoff rod (helices)
  - {name: mag3_spatial, n: 1000, reference: warm}       # PRB N = 80 warm-started from the sample
converged_n: 80
seed: 100
block: 4096
quick_overrides:
  scenes:
    - {name: mag3_planar, n: 400}
    - {name: tdcr_2seg, n: 64}
    - {name: mag3_spatial, n: 24, reference: warm}
