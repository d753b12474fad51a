"""Morphology control: find actuations whose equilibrium has chosen critical points.

Public API::

    from morphnet import inverse
    res = inverse.solve(scene, [inverse.Target(joint=10, direction="initial")], surrogate=None)
    res.success, res.u, res.reasons, res.equilibrium, res.morse

See :mod:`morphnet.inverse.target` for the objective (the seed's eq. ``inverseproblem`` adapted to the
labeller's sign-change criterion), :mod:`morphnet.inverse.reduced` for the reduced-space (IFT/adjoint)
solver, :mod:`morphnet.inverse.full_space` for the SciPy reference, :mod:`morphnet.inverse.verify` for
verification and the infeasibility certificate, :mod:`morphnet.inverse.path` for the check along the path
from a start state, and :mod:`morphnet.inverse.warmstart` for rankers.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from morphnet.inverse.path import PathCheck, check_path
from morphnet.inverse.search import InverseOptions, InverseResult, InverseStatus, solve
from morphnet.inverse.target import Target, objective_terms, objective_theta_gradient
from morphnet.inverse.verify import certify_infeasible, random_targets, turning_bound, verify
from morphnet.inverse.warmstart import (
    PoolRanker,
    Ranker,
    RankerPrediction,
    as_prediction,
    cold_starts,
    warm_starts,
)
from morphnet.physics.feasible import FeasibleSet
from morphnet.physics.sensitivity import (
    adjoint_gradient,
    forward_sensitivity,
    mixed_derivative,
)

if TYPE_CHECKING:
    import numpy as np
    from torch import Tensor

    from morphnet.physics.scene import Scene

__all__ = [
    "FeasibleSet",
    "InverseOptions",
    "InverseResult",
    "InverseStatus",
    "PathCheck",
    "PoolRanker",
    "Ranker",
    "RankerPrediction",
    "Target",
    "adjoint_gradient",
    "as_prediction",
    "certify_infeasible",
    "check_path",
    "cold_starts",
    "forward_sensitivity",
    "mixed_derivative",
    "objective_terms",
    "objective_theta_gradient",
    "random_targets",
    "reduced_gradient",
    "solve",
    "turning_bound",
    "verify",
    "warm_starts",
]


def reduced_gradient(
    scene: Scene,
    u: Tensor | np.ndarray,
    theta: Tensor,
    target: Target,
) -> tuple[Tensor, Tensor]:
    """``J`` and ``dJ/du`` (SI) of one target at equilibria ``theta (B, N, d)`` of actuations ``u``."""
    import torch

    from morphnet.inverse.problem import spec_rows

    spec = spec_rows(scene, [target])[0]
    spec = spec.select(torch.zeros(theta.shape[0], dtype=torch.long))
    terms, dj = objective_theta_gradient(scene, theta, spec)
    g, _ = adjoint_gradient(scene, theta, torch.as_tensor(u, dtype=theta.dtype), dj)
    return terms["J"], g
