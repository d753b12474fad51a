"""Stability suite of ``morphnet-bench``: how the equilibrium solver and the labeller behave on stiff and
extreme cases, and where they stop being reliable.

Cases (each a Markdown table; parameters in ``conf/bench/stability.yaml``, ``quick`` overrides per case):

* ``stiffness_spread`` — EI varying geometrically along the robot over ratios up to 10⁸ (tip magnet with an
  exact PRB reference, three-magnet robot planar and spatial);
* ``stiffness_scale`` — uniform EI scaled over 8 orders of magnitude with the field (β fixed): the result
  must not change;
* ``strong_fields`` — tip magnet up to β = |m||B|L/EI = 50 (continuation with fewer increments and direct
  solves compared), very soft three-magnet robots against a finely ramped reference;
* ``pitchfork`` — anti-parallel fields around β = 1 (exact, ±10⁻³ rad imperfect), planar and spatial, and
  the dead-load Euler buckling of the discrete chain (``prb_buckling_alpha``);
* ``joint_count`` — N from 2 to 400 (spatial to 60), float32 against float64;
* ``stiff_segments`` — magnet segments 10²…10⁸× stiffer than the matrix and rigid segments;
* ``morse_degenerate`` — tip tangent at ε from the plane ⟂ the base tangent (labels, margins, ambiguous
  flags) and nearly planar spatial curves for the exact ``max`` strategy;
* ``tendon_zigzag`` — tendons routed parallel to the backbone and between disks one joint apart, across
  the disk routing's zig-zag bound Σ T l²/(4EI) = 1.

Every row reports converged / stable / flagged (UNSTABLE, MAX_ITER, FAILED) counts, the largest residual
of the converged samples, condition numbers at the solution of the stiffness-scaled Hessian
``Ĥ = K^{-1/2} H K^{-1/2}`` (what the solver factorises) and of the raw Hessian ``H`` (both evaluated in
float64 at the returned state), non-finite outputs that are not flagged FAILED (must be 0), samples
reported converged that violate the residual or definiteness contract (must be 0), the time per
equilibrium and, where a reference exists, the error against it.

The scene builders (:mod:`morphnet.bench.stability.common`, on the reference rod of :mod:`morphnet.bench.prb`)
are shared with ``tests/test_robustness.py``.
"""

from __future__ import annotations

from morphnet.bench.prb import EI, M_TIP, D, E, L
from morphnet.bench.stability.cases_chain import case_joint_count, case_tendon_zigzag
from morphnet.bench.stability.cases_fields import case_pitchfork, case_strong_fields
from morphnet.bench.stability.cases_labeller import case_morse_degenerate
from morphnet.bench.stability.cases_stiffness import (
    case_stiff_segments,
    case_stiffness_scale,
    case_stiffness_spread,
)
from morphnet.bench.stability.common import (
    DTYPES,
    MAG3_SEGMENTS,
    STD_HEADER,
    CaseResult,
    compliance,
    field_for,
    mag3_scene,
    output_violations,
    residual_limit,
    rod,
    segment_profile,
    solution_stats,
    spread_profile,
    tip_angle_reference,
    tip_magnet_scene,
)
from morphnet.bench.stability.suite import CASES, run

__all__ = [
    "CASES",
    "DTYPES",
    "EI",
    "MAG3_SEGMENTS",
    "M_TIP",
    "STD_HEADER",
    "CaseResult",
    "D",
    "E",
    "L",
    "case_joint_count",
    "case_morse_degenerate",
    "case_pitchfork",
    "case_stiff_segments",
    "case_stiffness_scale",
    "case_stiffness_spread",
    "case_strong_fields",
    "case_tendon_zigzag",
    "compliance",
    "field_for",
    "mag3_scene",
    "output_violations",
    "residual_limit",
    "rod",
    "run",
    "segment_profile",
    "solution_stats",
    "spread_profile",
    "tip_angle_reference",
    "tip_magnet_scene",
]
