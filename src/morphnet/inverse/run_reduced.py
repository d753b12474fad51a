"""The reduced-space runner: batched optimisation of (target, start) pairs with verification.

Each pair moves by :func:`~morphnet.inverse.reduced.reduced_step` (IFT/adjoint gradient, Gauss-Newton
or BFGS metric, line search, branch-jump guard); a pair whose tracked equilibrium meets its target
becomes a candidate, and candidates are verified in batches (one default-rule solve each, paused with
their sibling starts until a batch is worth the call). A pair verified on another branch than the
default rule's restarts from the default-rule equilibrium (re-anchoring).
"""

from __future__ import annotations

import math
import time

import torch
from torch import Tensor

from morphnet.inverse.ledger import Ledger
from morphnet.inverse.options import InverseOptions
from morphnet.inverse.problem import feasible_mask
from morphnet.inverse.reduced import PairState, evaluate_pairs, reduced_step
from morphnet.inverse.target import ObjectiveSpec
from morphnet.inverse.verify import check
from morphnet.physics.equilibrium import Equilibrium, SolverOptions
from morphnet.physics.feasible import FeasibleSet
from morphnet.physics.linalg import mv
from morphnet.physics.scene import Scene

__all__ = ["run_reduced"]


def run_reduced(
    scene: Scene,
    book: Ledger,
    spec: ObjectiveSpec,
    fs: FeasibleSet,
    x0: Tensor,
    theta0: Tensor,
    pt: Tensor,
    gid: list[int],
    default_eq: dict[int, Equilibrium],
    options: InverseOptions,
    solver_options: SolverOptions | None,
    track: SolverOptions,
) -> Tensor:
    """Optimise one wave of pairs (``pt``: their targets, ``gid``: their global ids) from scaled starts
    ``x0`` at equilibria ``theta0``; returns the final actuations (SI). Verified pairs settle their
    targets in ``book``; ``default_eq`` holds the default-rule equilibria of unmoved pairs."""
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
            j, g, tm, sn, jc = evaluate_pairs(scene, state.x[pi], th, spec.select(pi), fs.select(pi))
            fresh_state = PairState(
                x=state.x[pi],
                theta=th,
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
            state.assign(pi, fresh_state)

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
            track,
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
        for r in stop_bad.nonzero()[:, 0].tolist():
            p = int(act[r])
            active[p] = False
            if not pair_reason[gid[p]]:
                pair_reason[gid[p]] = (
                    "stationary point of J, not critical" if bool(stationary[r]) else "max iterations"
                )
            elif bool(stationary[r]):
                pair_reason[gid[p]] = pair_reason[gid[p]] + "; then stationary, not critical"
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
