"""Independent continuum / analytic reference solutions (pure numpy + scipy).

This package is deliberately self-contained: it imports nothing from the rest of ``morphnet`` and does not
use torch, so that the pseudo-rigid-body (PRB) solver can be tested against solutions computed by
completely separate code (see ``docs/physics.md`` §7).

Conventions (shared by every function here)
-------------------------------------------
* Rod clamped at the origin, undeformed along +z; a planar rod lies in the x–z plane.
* Arc length ``s`` in ``[0, L]``; planar tangent angle ``theta(s)`` measured from +z toward +x, so the unit
  tangent is ``t = (sin theta, 0, cos theta)``.  ``theta(0) = 0`` (clamp).
* A positive couple about +y bends the rod toward +x (it increases ``theta``).  For two in-plane vectors
  ``a, b`` the y-component of the cross product is ``(a x b)_y = a_z b_x - a_x b_z``.
* SI units throughout: lengths in m, forces in N, couples in N·m, bending stiffness ``EI`` in N·m²,
  magnetic moments in A·m², flux densities in T.
* Kirchhoff rod: inextensible, unshearable, linear constitutive law ``M = EI theta'`` (spatial: body
  moment ``K u`` with ``K = diag(EI, EI, GJ)``).
* Dimensionless groups (docs/physics.md §5): ``beta = m B L / EI`` (tip magnet), ``alpha = F L² / EI`` (tip
  force), ``T r L / EI`` (tendon).

Modules
-------
* :mod:`~morphnet.references.tip_loads` — loads at the tip: tip magnet arcs, the tip-force elastica and
  buckling, the tendon arc, small deflection, point-dipole fields, the EPM Kirchhoff BVP.
* :mod:`~morphnet.references.beams` — small vibrations of a clamped-free Euler–Bernoulli beam: the roots
  ``β_n L``, mode slopes and the tip's response to a step tip force (modal superposition).
* :mod:`~morphnet.references.rods` — loads inside the robot: point magnets in a uniform field (exact chains
  of arcs, planar) and the spatial Kirchhoff rod with point magnets, tendons (parallel or disk routing)
  and tip loads (shooting).
"""

from morphnet.references.rods import (
    RodMagnet,
    RodTendon,
    arcs_position,
    arcs_theta,
    kirchhoff_rod,
    point_magnets_planar,
)
from morphnet.references.tip_loads import (
    MU0,
    SmallDeflection,
    arc_tip_position,
    cantilever_small_deflection,
    dipole_field,
    dipole_field_gradient,
    dipole_force,
    elastica_tip_force,
    euler_buckling_alpha,
    hencky_layout,
    kirchhoff_epm_planar,
    prb_buckling_alpha,
    tendon_arc,
    tip_magnet_continuation_angle,
    tip_magnet_is_stable,
    tip_magnet_tip_angles,
    uniform_layout,
)

__all__ = [
    "MU0",
    "RodMagnet",
    "RodTendon",
    "SmallDeflection",
    "arc_tip_position",
    "arcs_position",
    "arcs_theta",
    "cantilever_small_deflection",
    "dipole_field",
    "dipole_field_gradient",
    "dipole_force",
    "elastica_tip_force",
    "euler_buckling_alpha",
    "hencky_layout",
    "kirchhoff_epm_planar",
    "kirchhoff_rod",
    "point_magnets_planar",
    "prb_buckling_alpha",
    "tendon_arc",
    "tip_magnet_continuation_angle",
    "tip_magnet_is_stable",
    "tip_magnet_tip_angles",
    "uniform_layout",
]
