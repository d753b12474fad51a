"""Reduced-space optimiser: ``min_u J(θ*(u))`` over the admissible set, batched over (target, start) pairs.

* ``θ*(u)`` comes from the equilibrium solver, warm-started from the previous iterate
  (``scene.solve(u, theta0=θ_prev)``, a direct damped-Newton solve), so each pair follows one branch.
* ``dJ/du`` comes from the adjoint (:func:`~morphnet.physics.sensitivity.adjoint_gradient`).
* Metric: Gauss-Newton (default): ``J = Σ R_k²`` is a sum of squares
  (:func:`~morphnet.inverse.target.residuals`),
  so ``2 (dR/dx)ᵀ(dR/dx)`` with ``dR/dx = ∂R/∂θ · dθ*/dx`` (forward sensitivities, ``n_u`` Hessian solves,
  forward-mode products) plus a Levenberg-Marquardt shift is the model Hessian; the step uses the adjoint
  gradient. ``metric="bfgs"`` uses a BFGS inverse Hessian instead.
* Bounds: a projected quasi-Newton method in the scaled coordinates ``x = u/scale``. The metric
  acts on the free subspace (the complement of active box faces and of the radial direction
  of an active field ball, Bertsekas' two-metric projection); trial points ``P(x + t d)`` are projected
  onto box ∩ ball and accepted by a backtracking Armijo test along the projected arc. A failed
  quasi-Newton search resets the metric; a failed gradient search is a stationary point.
* A trial whose warm-started solve is not converged and stable is rejected (shorter step), so the
  iterates stay on stable equilibria; so is a trial whose equilibrium deviates from its first-order
  prediction ``θ + (dθ*/dx) Δx`` by more than ``max(jump_ratio·|prediction step|, jump_abs)`` rad (a jump to
  another branch, which would otherwise be accepted whenever it lowers J).

The optimiser only moves the pairs; stopping rules and verification live in
:mod:`morphnet.inverse.run_reduced`.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

import torch
from torch import Tensor

from morphnet.inverse.target import (
    ObjectiveSpec,
    objective_terms,
    objective_theta_gradient,
    residual_jacobian,
)
from morphnet.physics.equilibrium import SolverOptions
from morphnet.physics.feasible import FeasibleSet
from morphnet.physics.linalg import mm, mv, spd_solve
from morphnet.physics.scene import Scene
from morphnet.physics.sensitivity import (
    adjoint_gradient,
    forward_sensitivity,
)

__all__ = ["PairState", "evaluate_pairs", "reduced_step"]


@dataclass
class PairState:
    """State of the active pairs (all tensors share the pair axis)."""

    x: Tensor  # (P, n_u) scaled actuation
    theta: Tensor  # (P, N, d) tracked equilibrium
    J: Tensor  # (P,)
    grad: Tensor  # (P, n_u) dJ/dx
    hinv: Tensor  # (P, n_u, n_u) inverse-Hessian approximation (free subspace)
    curved: Tensor  # (P,) bool: hinv holds curvature information
    terms: dict[str, Tensor]
    sens: Tensor  # (P, N·d, n_u) dθ*/dx, for the branch-jump guard
    jac: Tensor  # (P, m, n_u) dR/dx of the residuals (Gauss-Newton metric)
    lm: Tensor  # (P,) Levenberg-Marquardt factor of the Gauss-Newton metric
    fallback: Tensor | None = None  # (P,) bool: the last metric step failed, take a gradient step

    def select(self, idx: Tensor) -> PairState:
        """The pairs ``idx`` (copies)."""
        picked: dict[str, Any] = {
            f.name: (
                {k: v[idx] for k, v in self.terms.items()}
                if f.name == "terms"
                else (None if getattr(self, f.name) is None else getattr(self, f.name)[idx])
            )
            for f in fields(self)
        }
        return PairState(**picked)

    def assign(self, idx: Tensor, sub: PairState) -> None:
        """Write ``sub`` (a state of the pairs ``idx``) back into this state."""
        for f in fields(self):
            value = getattr(sub, f.name)
            if f.name == "terms":
                for k in self.terms:
                    self.terms[k][idx] = value[k]
            elif value is not None and getattr(self, f.name) is not None:
                getattr(self, f.name)[idx] = value


def evaluate_pairs(
    scene: Scene, x: Tensor, theta: Tensor, spec: ObjectiveSpec, fs: FeasibleSet
) -> tuple[Tensor, Tensor, dict[str, Tensor], Tensor, Tensor]:
    """Objective, its scaled reduced gradient ``dJ/dx`` (adjoint), the objective terms, the forward
    sensitivities ``dθ*/dx`` (branch-jump guard) and the residual Jacobian ``dR/dx`` (Gauss-Newton
    metric) at equilibria."""
    terms, dj_dth = objective_theta_gradient(scene, theta, spec)
    gu, pd = adjoint_gradient(scene, theta, fs.to_u(x), dj_dth)
    grad = gu * fs.scale
    grad = torch.where(pd[:, None], grad, torch.full_like(grad, float("nan")))
    sens, _ = forward_sensitivity(scene, theta, fs.to_u(x))
    sens = sens * fs.scale
    _, jac = residual_jacobian(scene, theta, spec, sens)
    return terms["J"], grad, terms, sens, jac


def _direction(
    state: PairState, proj: Tensor, init_step: float, max_step: float, metric: str
) -> tuple[Tensor, Tensor]:
    """Search direction ``(P, n_u)`` and whether it is the (scaled) projected gradient."""
    pg = mv(proj, state.grad)
    n = pg.shape[1]
    eye = torch.eye(n, dtype=pg.dtype).expand(pg.shape[0], n, n)
    if metric == "gauss-newton":
        m = 2.0 * mm(state.jac.transpose(1, 2), state.jac)
        size = torch.diagonal(m, dim1=1, dim2=2).sum(-1) / n
        mu = state.lm * size.clamp_min(1e-300)
        mf = mm(mm(proj, m), proj) + (eye - proj) + mu[:, None, None] * eye
        qn = -mv(proj, spd_solve(mf, pg)[0])
        usable = torch.isfinite(qn).all(-1) & (size > 0)
        if state.fallback is not None:
            usable = usable & ~state.fallback
    else:
        qn = -mv(proj, mv(state.hinv, pg))
        usable = state.curved & torch.isfinite(qn).all(-1)
    slope = (qn * state.grad).sum(-1)
    use_qn = usable & (slope < 0)
    size = pg.abs().amax(-1).clamp_min(1e-300)
    gd = -pg * (init_step / size)[:, None]
    d = torch.where(use_qn[:, None], qn, gd)
    cap = torch.clamp(max_step / d.abs().amax(-1).clamp_min(1e-300), max=1.0)
    return d * cap[:, None], ~use_qn


def reduced_step(
    scene: Scene,
    state: PairState,
    spec: ObjectiveSpec,
    fs: FeasibleSet,
    track: SolverOptions,
    *,
    init_step: float,
    max_step: float,
    max_backtracks: int,
    c1: float,
    feasible_fn=None,
    jump_ratio: float = 0.5,
    jump_abs: float = 0.05,
    consistent: Tensor | None = None,
    default_options: SolverOptions | None = None,
    branch_tol: float = 1e-6,
    metric: str = "gauss-newton",
) -> dict[str, Tensor]:
    """One projected quasi-Newton iteration for every pair; updates ``state`` in place.

    Args:
        feasible_fn: ``terms, spec -> (P,) bool``: a trial that meets the target is accepted even if
            the Armijo test fails (it ends the search).
        jump_ratio, jump_abs: branch-jump guard (see the module docstring).
        consistent: ``(P,)`` pairs whose accepted trials must also be what the default rule
            (``scene.solve(u, options=default_options)``) reaches within ``branch_tol``.

    Returns:
        ``accepted (P,)``, ``gradient_failed (P,)`` (a gradient search found no decrease: stationary),
        ``solves (P,)`` (equilibrium solves spent), ``dx (P,)`` (max step), ``dJ (P,)``.
    """
    p = state.x.shape[0]
    proj = fs.free_projector(state.x, state.grad)
    d, is_gradient = _direction(state, proj, init_step, max_step, metric)
    t = torch.ones(p, dtype=state.x.dtype)
    accepted = torch.zeros(p, dtype=torch.bool)
    solves = torch.zeros(p, dtype=torch.long)
    new_x = state.x.clone()
    new_theta = state.theta.clone()
    new_j = state.J.clone()
    new_terms = {k: v.clone() for k, v in state.terms.items()}
    pending = torch.isfinite(d).all(-1) & torch.isfinite(state.grad).all(-1)
    for _ in range(max_backtracks):
        idx = pending.nonzero()[:, 0]
        if idx.numel() == 0:
            break
        xt = fs.select(idx).project(state.x[idx] + t[idx, None] * d[idx])
        eq = scene.solve(fs.to_u(xt), theta0=state.theta[idx], options=track)
        solves[idx] += 1
        sub = spec.select(idx)
        terms = objective_terms(eq.tangents, sub)
        jt = terms["J"]
        ok_eq = eq.converged & eq.stable & torch.isfinite(jt)
        # branch-jump guard: the new equilibrium must be near its first-order prediction
        dxt = xt - state.x[idx]
        lin = mv(state.sens[idx], dxt)
        dev = (
            (eq.theta.reshape(idx.numel(), -1) - state.theta[idx].reshape(idx.numel(), -1) - lin)
            .abs()
            .amax(-1)
        )
        ok_eq = ok_eq & (dev <= torch.clamp(jump_ratio * lin.abs().amax(-1), min=jump_abs))
        armijo = jt <= state.J[idx] + c1 * (state.grad[idx] * (xt - state.x[idx])).sum(-1)
        good = ok_eq & armijo
        if feasible_fn is not None:
            good = good | (ok_eq & feasible_fn(terms, sub))
        moved = (xt - state.x[idx]).abs().amax(-1) > 0
        good = good & moved
        if consistent is not None and bool((good & consistent[idx]).any()):
            chk = (good & consistent[idx]).nonzero()[:, 0]
            ut = fs.to_u(xt[chk])
            ref = scene.solve(ut, options=default_options)
            solves[idx[chk]] += 1
            diff = (ref.theta - eq.theta[chk]).reshape(chk.numel(), -1).abs().amax(-1)
            good[chk[~(diff <= branch_tol)]] = False
        acc = idx[good]
        accepted[acc] = True
        pending[acc] = False
        new_x[acc] = xt[good]
        new_theta[acc] = eq.theta[good]
        new_j[acc] = jt[good]
        for k in new_terms:
            new_terms[k][acc] = terms[k][good]
        rej = idx[~good]
        t[rej] = t[rej] * torch.where(ok_eq[~good], 0.5, 0.25)
        pending[idx[~moved]] = False
    full_step = accepted & (t == 1)
    state.lm = torch.where(
        full_step,
        (state.lm / 4).clamp_min(1e-10),
        torch.where(accepted, state.lm, (state.lm * 4).clamp_max(1e4)),
    )
    dx = (new_x - state.x).abs().amax(-1)
    dj = new_j - state.J
    gradient_failed = ~accepted & is_gradient
    # metric reset after a failed quasi-Newton search; a failed metric step is followed by a gradient one
    state.curved[~accepted] = False
    state.fallback = ~accepted & ~is_gradient
    acc = accepted.nonzero()[:, 0]
    if acc.numel():
        j_new, g_new, terms_new, sens_new, jac_new = evaluate_pairs(
            scene, new_x[acc], new_theta[acc], spec.select(acc), fs.select(acc)
        )
        s = new_x[acc] - state.x[acc]
        y = g_new - state.grad[acc]
        sy = (s * y).sum(-1)
        good_curv = (
            sy > 1e-12 * torch.linalg.vector_norm(s, dim=-1) * torch.linalg.vector_norm(y, dim=-1)
        ) & (torch.isfinite(y).all(-1))
        h = state.hinv[acc]
        first = ~state.curved[acc]
        n = s.shape[1]
        eye = torch.eye(n, dtype=s.dtype).expand_as(h)
        yy = (y * y).sum(-1).clamp_min(1e-300)
        h = torch.where(first[:, None, None], eye * (sy / yy)[:, None, None], h)
        rho = 1.0 / torch.where(good_curv, sy, torch.ones_like(sy))
        v = eye - rho[:, None, None] * s[:, :, None] * y[:, None, :]
        h_upd = mm(mm(v, h), v.transpose(1, 2)) + rho[:, None, None] * s[:, :, None] * s[:, None, :]
        state.hinv[acc] = torch.where(good_curv[:, None, None], h_upd, state.hinv[acc])
        state.curved[acc] = good_curv | (state.curved[acc] & ~first)
        state.x[acc] = new_x[acc]
        state.theta[acc] = new_theta[acc]
        state.J[acc] = j_new
        state.grad[acc] = g_new
        state.sens[acc] = sens_new
        state.jac[acc] = jac_new
        for k in state.terms:
            state.terms[k][acc] = terms_new[k]
    return {"accepted": accepted, "gradient_failed": gradient_failed, "solves": solves, "dx": dx, "dJ": dj}
