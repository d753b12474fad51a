"""Options and per-target status codes of the inverse solver."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from enum import IntEnum
from typing import Any

from morphnet.physics.equilibrium import SolverOptions
from morphnet.util.options import from_mapping

__all__ = ["InverseOptions", "InverseStatus"]


class InverseStatus(IntEnum):
    """Per-target outcome."""

    SUCCESS = 0
    """Verified: the default-rule equilibrium at ``u`` is stable and meets the target."""
    NOT_CRITICAL = 1
    """Every start stopped short of the shape: the target joints without a sign change, or another count
    (J stationary, or verification found it so)."""
    UNSTABLE = 2
    """The default-rule equilibrium at the best ``u`` is not stable (or its solve failed)."""
    BRANCH_DIFFERS = 3
    """The optimiser's branch meets the target but the default rule lands on another equilibrium."""
    INFEASIBLE = 4
    """Proved impossible within the bounds (see :func:`morphnet.inverse.verify.certify_infeasible`)."""
    MAX_ITER = 5
    """The iteration budget ran out first."""
    JUMP = 6
    """With a start state: the target is reached along the path from it only through a snap-through."""
    MARGIN_TOO_SMALL = 7
    """The target joints are critical (or the count is met) on the best start, but with less than the
    required margin."""


@dataclass
class InverseOptions:
    """Knobs of :func:`solve` (all have working defaults; each is documented where it is declared)."""

    stop: str = "feasible"
    """``"feasible"`` ends a start as soon as its tracked equilibrium meets the target (with the ``centre``
    rule) and verifies it; ``"optimal"`` runs to a stationary point of J first."""
    metric: str = "gauss-newton"
    """``"gauss-newton"`` (model Hessian from the residual Jacobian, Levenberg-Marquardt factor starting at
    ``lm_init``) or ``"bfgs"``."""
    lm_init: float = 1e-3
    centre: float = 0.5
    """``"feasible"`` also requires ``|a_i| ≤ centre · |c_i|/2`` at target joints (the zero of ``v·t`` in
    the middle ``centre`` fraction of the joint's wedge); 1 accepts any sign change."""
    n_starts: int = 4
    """Starts per target (warm: best ranked; cold: ``u = 0`` nudged, then random)."""
    pool_size: int = 1024
    """Sobol candidates ranked for warm starts."""
    separation: float = 0.05
    """Least scaled distance between chosen warm starts."""
    refine_steps: int = 0
    """Gradient steps through a differentiable ranker before solving."""
    refine_lr: float = 0.02
    """Step size of those ``refine_steps``."""
    start_theta: str = "continuation"
    """``"continuation"`` (starts solved by the default rule) or ``"predicted"`` (direct solve from the
    ranker's θ when it gives one; falls back to continuation)."""
    max_iter: int = 60
    """Optimiser iterations per start."""
    max_backtracks: int = 10
    """Line-search trials per iteration."""
    init_step: float = 0.05
    """First gradient step (scaled actuation, ∞-norm)."""
    max_step: float = 0.25
    """Largest step (scaled actuation, ∞-norm)."""
    gtol: float = 1e-9
    """Stationarity test on the projected gradient."""
    ftol: float = 1e-12
    """Stationarity test on the relative J change (with a step below ``xtol``)."""
    xtol: float = 1e-10
    """The step below which the relative J change ``ftol`` counts."""
    c1: float = 1e-4
    """Armijo constant."""
    max_reanchors: int = 2
    """How often a start whose branch differs from the default rule restarts from the default-rule
    equilibrium at its actuation."""
    branch_tol: float = 1e-6
    """Largest joint difference (rad) of the same equilibrium."""
    jump_ratio: float = 0.5
    """Branch-jump guard of the tracking solves, relative (see :mod:`~morphnet.inverse.reduced`)."""
    jump_abs: float = 0.05
    """Branch-jump guard of the tracking solves, absolute (see :mod:`~morphnet.inverse.reduced`)."""
    consistent: str = "never"
    """When trial steps are also checked against the default rule (a continuation solve per trial; a step
    onto an equilibrium the default rule does not reach is rejected): ``"after_reanchor"`` (pairs that
    once verified on another branch), ``"always"``, ``"never"``."""
    verify_fraction: float = 0.25
    """Candidates wait (paused, with their sibling starts) until they number ``verify_fraction`` × the
    running pairs, or ``verify_wait`` iterations, or nothing else runs; each verification call is one
    batched continuation solve."""
    verify_wait: int = 3
    """Iterations a candidate waits at most for its verification (see ``verify_fraction``)."""
    first_wave: int = 0
    """Warm (ranked or given) starts run in two waves: the best ``first_wave`` per target, then the others
    for the targets still open (0: all at once). Cold starts run together."""
    shortlist: int = 4
    """Warm starts: the ranker's best ``shortlist`` candidates per target are solved by the default rule
    (batched over targets) and re-ranked exactly; the best ``n_starts`` are kept (their solves double as
    verification of an unmoved start). 0 keeps the ranker's order."""
    shortlist_weak: int = 16
    """The shortlist where the ranker says nothing about the target joint (a classifier without a
    regression head, for a joint target): spread-out candidates of high predicted criticality."""
    shortlist_batch: int = 0
    """Above this many shortlisted candidates in a call, each target's ``shortlist_first`` best-ranked
    candidates are solved first and its others only if none meets the target (two calls; the same starts
    as solving all at once, whose result does not depend on the batch). 0 always solves the best-ranked
    candidates first (lowest latency of a single target)."""
    shortlist_first: int = 1
    """How many best-ranked candidates per target that first call solves (a continuation of two or three
    similar actuations costs little more than one)."""
    low_load: float = 0.8
    """Cost-aware warm ranking: candidates scoring at least ``low_load`` × the best come first, least
    loaded first (their default-rule solve needs fewer continuation increments; see
    :func:`~morphnet.inverse.warmstart.warm_starts`). 0: by score alone."""
    low_load_slack: float = 0.0
    """> 0: the least-loaded candidates whose predicted score (sine of the margin, capped by the centring
    slack) is at least this come first, instead of the relative rule."""
    cold_fallback: bool = True
    """Targets that no warm start solves also get the cold starts: with a shortlist, right away (same wave)
    for every target whose best-ranked candidate does not already meet it; otherwise as a last wave."""
    track_tol: float = 1e-10
    """Newton tolerance of the warm-started tracking solves."""
    track_max_iter: int = 40
    """Newton iterations of the warm-started tracking solves."""
    path_steps: int = 32
    """With a start state, the steps of the traced straight path from it to each ``u``."""
    full_space_method: str = "SLSQP"
    """SciPy method of the reference (full-space) formulation."""
    full_space_maxiter: int = 300
    """SciPy iterations of the reference (full-space) formulation."""
    seed: int = 0
    """Random/Sobol seed."""
    verbose: bool = False

    @property
    def track(self) -> SolverOptions:
        """Solver options of the warm-started tracking solves (``track_tol``, ``track_max_iter``)."""
        return SolverOptions(method="direct", tol=self.track_tol, max_iter=self.track_max_iter)

    @classmethod
    def from_mapping(cls, options: Mapping[Any, Any]) -> InverseOptions:
        """Options from an ``options`` config section (a mapping); an unknown key or a bad value is a
        ``ValueError`` naming it."""
        return from_mapping(cls, options, "options")

    def __post_init__(self) -> None:
        if self.stop not in ("feasible", "optimal"):
            raise ValueError(f"stop must be 'feasible' or 'optimal', got {self.stop!r}")
        if self.start_theta not in ("continuation", "predicted"):
            raise ValueError(f"start_theta must be 'continuation' or 'predicted', got {self.start_theta!r}")
        if not 0 < self.centre <= 1:
            raise ValueError(f"centre must be in (0, 1], got {self.centre!r}")
        for name in ("n_starts", "pool_size", "max_iter", "max_backtracks", "track_max_iter", "path_steps"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1")
        if self.metric not in ("gauss-newton", "bfgs"):
            raise ValueError(f"metric must be 'gauss-newton' or 'bfgs', got {self.metric!r}")
        if self.consistent not in ("after_reanchor", "always", "never"):
            raise ValueError(
                f"consistent must be 'after_reanchor', 'always' or 'never', got {self.consistent!r}"
            )
        if self.full_space_method not in ("SLSQP", "trust-constr"):
            raise ValueError("full_space_method must be 'SLSQP' or 'trust-constr'")
