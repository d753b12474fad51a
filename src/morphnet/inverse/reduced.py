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
:func:`morphnet.inverse.reduced.run_reduced`.

The runner (:func:`run_reduced`) moves a wave of pairs by :func:`reduced_step`; a pair whose tracked
equilibrium meets its target becomes a candidate, and candidates are verified in batches (one default-rule
solve each, paused with their sibling starts until a batch is worth the call). A pair verified on another
branch than the default rule's restarts from the default-rule equilibrium (re-anchoring).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, fields
from typing import Any

import torch
from torch import Tensor

from morphnet.inverse.options import InverseOptions
from morphnet.inverse.problem import count_roles, feasible_mask, shortfall
from morphnet.inverse.result import Ledger, Wave
from morphnet.inverse.target import (
    ObjectiveSpec,
    objective_terms,
    objective_theta_gradient,
    residual_jacobian,
)
from morphnet.inverse.verify import check
from morphnet.physics.equilibrium import Equilibrium, SolverOptions
from morphnet.physics.feasible import FeasibleSet
from morphnet.physics.linalg import mm, mv, spd_solve
from morphnet.physics.scene import Scene
from morphnet.physics.sensitivity import (
    adjoint_gradient,
    forward_sensitivity,
)

__all__ = ["PairState", "evaluate_pairs", "reduced_step", "run_reduced"]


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


def run_reduced(
    scene: Scene, book: Ledger, wave: Wave, options: InverseOptions, solver_options: SolverOptions | None
) -> Tensor:
    """Optimise one wave of pairs from its scaled starts ``x0`` at equilibria ``theta0``; returns the
    final actuations (SI). Verified pairs settle their targets in ``book``; ``default_eq`` holds the
    default-rule equilibria of unmoved pairs."""
    pt, gid, spec, fs, default_eq = wave.pt, wave.gid, wave.spec, wave.fs, wave.default_eq
    x0, theta0 = wave.x0, wave.theta0
    tlist, target_done, pair_reason = book.targets, book.target_done, book.pair_reason
    n_p = x0.shape[0]
    n_u = x0.shape[1]
    # starts solved by the default rule that already meet the target settle without any derivative;
    # verified ones that are not centred become the target's fallback while the optimiser centres them
    if options.stop == "feasible" and default_eq:
        book.presettle(scene, spec, theta0, pt, options, default_eq, gid)
    live = (~target_done[pt]).nonzero()[:, 0]
    if live.numel() == 0:
        return fs.to_u(x0)
    j0, g0, terms, sens0, jac0 = evaluate_pairs(
        scene, x0[live], theta0[live], spec.select(live), fs.select(live)
    )

    def full(value: Tensor, fill: float) -> Tensor:
        out = torch.full((n_p, *value.shape[1:]), fill, dtype=value.dtype)
        out[live] = value
        return out

    state = PairState(
        x=x0.clone(),
        theta=theta0.clone(),
        J=full(j0, math.inf),
        grad=full(g0, math.nan),
        hinv=torch.eye(n_u, dtype=torch.float64).repeat(n_p, 1, 1),
        curved=torch.zeros(n_p, dtype=torch.bool),
        terms={k: full(v, 0.0) for k, v in terms.items()},
        sens=full(sens0, 0.0),
        jac=full(jac0, 0.0),
        lm=torch.full((n_p,), options.lm_init, dtype=torch.float64),
        fallback=torch.zeros(n_p, dtype=torch.bool),
    )
    active = torch.isfinite(state.grad).all(-1)
    for p in (~active & ~target_done[pt]).nonzero()[:, 0].tolist():
        pair_reason[gid[p]] = "start equilibrium not stable"
    reanchors = torch.zeros(n_p, dtype=torch.long)
    pair_iter = torch.zeros(n_p, dtype=torch.long)

    def feas(terms_: dict[str, Tensor], sp: ObjectiveSpec, centre: float = options.centre) -> Tensor:
        return feasible_mask(terms_, sp, centre)

    def handle_candidates(cand: Tensor) -> None:
        idx = (cand & active & ~target_done[pt]).nonzero()[:, 0]
        if idx.numel() == 0:
            return
        known = [p for p in idx.tolist() if p in default_eq]
        fresh = [p for p in idx.tolist() if p not in default_eq]
        if known:  # unmoved since a default-rule solve at this very actuation: that solve is the verification
            eq_known = Equilibrium.concatenate([default_eq[p] for p in known])
        if fresh:
            fi = torch.as_tensor(fresh, dtype=torch.long)
            uf = fs.to_u(state.x[fi])
            eq_fresh = scene.solve(uf, options=solver_options)
            book.solves.index_add_(0, pt[fi], torch.ones(len(fresh), dtype=torch.long))
        idx = torch.as_tensor(known + fresh, dtype=torch.long)
        eq_all = Equilibrium.concatenate(([eq_known] if known else []) + ([eq_fresh] if fresh else []))
        ver = check(
            eq_all,
            [tlist[int(pt[p])] for p in idx.tolist()],
            spec.select(idx),
            tracked=state.theta[idx],
            branch_tol=options.branch_tol,
        )
        failed = book.settle(ver, idx, pt, gid)
        active[idx[ver.ok]] = False
        re = []
        for r in failed:
            p = int(idx[r])
            eq_ok = bool(ver.equilibrium.converged[r] & ver.equilibrium.stable[r])
            if ver.reasons[r] == "branch differs" and eq_ok and int(reanchors[p]) < options.max_reanchors:
                re.append(r)
            else:
                active[p] = False
        if re:
            ri = torch.as_tensor(re, dtype=torch.long)
            pi = idx[ri]
            reanchors[pi] += 1
            th = ver.equilibrium.theta[ri]
            for r, p in zip(re, pi.tolist(), strict=True):
                default_eq[p] = ver.equilibrium[r : r + 1]
            evaluated = evaluate_pairs(scene, state.x[pi], th, spec.select(pi), fs.select(pi))
            state.assign(pi, fresh_state(pi, state.x[pi], th, evaluated))

    def fresh_state(pi: Tensor, x: Tensor, theta: Tensor, evaluated: tuple[Tensor, ...]) -> PairState:
        """Pairs ``pi`` restarted at ``(x, θ)`` with their evaluated objective and a reset metric."""
        j, g, tm, sn, jc = evaluated
        return PairState(
            x=x,
            theta=theta,
            J=j,
            grad=g,
            hinv=torch.eye(n_u, dtype=torch.float64).repeat(pi.numel(), 1, 1),
            curved=torch.zeros(pi.numel(), dtype=torch.bool),
            terms=tm,
            sens=sn,
            jac=jc,
            lm=torch.full((pi.numel(),), options.lm_init, dtype=torch.float64),
            fallback=torch.zeros(pi.numel(), dtype=torch.bool),
        )

    def repick_roles(p: int) -> bool:
        """A count target stuck at another count: the joints to make critical picked anew on the shape
        reached (they were picked on the start shape) and the metric reset; False where the pick is the
        same."""
        pi = torch.tensor([p])
        roles = count_roles({"s": state.terms["s"][pi]}, spec.select(pi))
        if torch.equal(roles, spec.roles[pi]):
            return False
        reanchors[pi] += 1
        spec.roles[pi] = roles
        evaluated = evaluate_pairs(scene, state.x[pi], state.theta[pi], spec.select(pi), fs.select(pi))
        state.assign(pi, fresh_state(pi, state.x[pi], state.theta[pi], evaluated))
        return True

    # starts that already meet the target are verified first; later candidates wait (paused, with
    # their sibling starts) until a batch is worth a verification call (each is a continuation solve)
    pending = (
        feas(state.terms, spec) & active if options.stop == "feasible" else torch.zeros(n_p, dtype=torch.bool)
    )
    waited = torch.zeros(n_p, dtype=torch.long)
    while True:  # ends: every stepping iteration advances pair_iter, capped at max_iter
        active[target_done[pt]] = False
        pending &= active
        held = torch.zeros(len(tlist), dtype=torch.bool)
        held[pt[pending]] = True
        act = (active & ~held[pt]).nonzero()[:, 0]
        n_pend = int(pending.sum())
        if n_pend and (
            act.numel() == 0
            or n_pend >= options.verify_fraction * act.numel()
            or int(waited[pending].max()) >= options.verify_wait
        ):
            handle_candidates(pending.clone())
            pending[:] = False
            waited[:] = 0
            continue
        if act.numel() == 0:
            break
        waited[pending] += 1
        sub = state.select(act)
        sp = spec.select(act)
        fsa = fs.select(act)
        proj = fsa.free_projector(sub.x, sub.grad)
        pg = mv(proj, sub.grad).abs().amax(-1)
        consistent = (
            reanchors[act] > 0
            if options.consistent == "after_reanchor"
            else (torch.full((act.numel(),), options.consistent == "always"))
        )
        info = reduced_step(
            scene,
            sub,
            sp,
            fsa,
            options.track,
            init_step=options.init_step,
            max_step=options.max_step,
            max_backtracks=options.max_backtracks,
            c1=options.c1,
            feasible_fn=(lambda tm, s_: feas(tm, s_)) if options.stop == "feasible" else None,
            jump_ratio=options.jump_ratio,
            jump_abs=options.jump_abs,
            consistent=consistent,
            default_options=solver_options,
            branch_tol=options.branch_tol,
            metric=options.metric,
        )
        for p in act[info["accepted"]].tolist():
            default_eq.pop(p, None)
        state.assign(act, sub)
        pair_iter[act] += 1
        book.iterations.index_add_(0, pt[act], torch.ones(act.numel(), dtype=torch.long))
        book.solves.index_add_(0, pt[act], info["solves"])
        small = (
            info["accepted"]
            & (info["dx"] <= options.xtol)
            & (info["dJ"].abs() <= options.ftol * sub.J.abs().clamp_min(1.0))
        )
        stationary = (
            info["gradient_failed"] | small | (pg <= options.gtol) | ~torch.isfinite(sub.grad).all(-1)
        )
        strict = feas(sub.terms, sp)
        loose = feas(sub.terms, sp, 1.0)
        cand = (strict | (stationary & loose)) if options.stop == "feasible" else (stationary & loose)
        out_of_budget = pair_iter[act] >= options.max_iter
        cand = cand | (out_of_budget & loose)
        stop_bad = (stationary | out_of_budget) & ~cand
        rows = stop_bad.nonzero()[:, 0]
        why = shortfall({"s": sub.terms["s"][rows]}, sp.select(rows)) if rows.numel() else []
        for r, short in zip(rows.tolist(), why, strict=True):
            p = int(act[r])
            stuck = short.startswith("count") and bool(stationary[r])
            if stuck and int(reanchors[p]) < options.max_reanchors and repick_roles(p):
                continue  # a count target whose roles were picked on another shape
            active[p] = False
            text = "stationary point of J" if bool(stationary[r]) else "max iterations"
            text = f"{text}: {short}" if short else text
            pair_reason[gid[p]] = f"{pair_reason[gid[p]]}; then {text}" if pair_reason[gid[p]] else text
        pending[act[cand]] = True
        if options.verbose:
            print(
                f"[inverse] it {int(pair_iter[act].max())}: running {act.numel()}, accepted "
                f"{int(info['accepted'].sum())}, candidates {int(cand.sum())} "
                f"(pending {int(pending.sum())}), "
                f"stationary {int(stationary.sum())}, solved targets {int(target_done.sum())}, "
                f"t={time.perf_counter() - book.t_start:.2f}s; pair0 J={float(sub.J[0]):.3e} "
                f"x={sub.x[0].tolist()} lm={float(sub.lm[0]):.1e} dx={float(info['dx'][0]):.2e}",
                flush=True,
            )
    for p in (active & ~target_done[pt]).nonzero()[:, 0].tolist():
        if not pair_reason[gid[p]]:
            pair_reason[gid[p]] = "max iterations"
    return fs.to_u(state.x)
