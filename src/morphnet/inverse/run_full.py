"""The full-space runner: the SciPy reference formulation (over (u, θ), equilibrium as an equality
constraint; :func:`~morphnet.inverse.full_space.full_space_pair`), pair by pair, each result polished
by an exact equilibrium solve and verified by the default rule."""

from __future__ import annotations

import torch
from torch import Tensor

from morphnet.inverse.full_space import full_space_pair
from morphnet.inverse.ledger import Ledger
from morphnet.inverse.options import InverseOptions
from morphnet.inverse.problem import feasible_mask
from morphnet.inverse.target import ObjectiveSpec, objective_terms
from morphnet.inverse.verify import check, verify
from morphnet.physics.equilibrium import Equilibrium, SolverOptions
from morphnet.physics.feasible import FeasibleSet
from morphnet.physics.scene import Scene

__all__ = ["run_full"]


def run_full(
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
    """Solve one wave of pairs one at a time with the SciPy full-space formulation (same arguments as
    :func:`~morphnet.inverse.run_reduced.run_reduced`); returns the final actuations (SI)."""
    tlist, target_done, pair_reason = book.targets, book.target_done, book.pair_reason
    n_p = x0.shape[0]
    for p in range(n_p):
        tgi = int(pt[p])
        if bool(target_done[tgi]):
            continue
        sp = spec.select(torch.tensor([p]))
        fsp = fs.select(torch.tensor([p]))
        terms = objective_terms(scene.pose(theta0[p : p + 1]).tangents, sp)
        if options.stop == "feasible" and p in default_eq and bool(feasible_mask(terms, sp, 1.0)[0]):
            book.presettle(scene, sp, theta0[p : p + 1], pt[p : p + 1], options, {0: default_eq[p]}, [gid[p]])
            if bool(target_done[tgi]):
                continue
        if options.stop == "feasible" and bool(feasible_mask(terms, sp, options.centre)[0]):
            x, th, nit = x0[p], theta0[p], 0
        else:
            res = full_space_pair(
                scene,
                x0[p],
                theta0[p],
                sp,
                fsp,
                method=options.full_space_method,
                maxiter=options.full_space_maxiter,
                feasible_fn=(lambda tm, s_: feasible_mask(tm, s_, options.centre))
                if options.stop == "feasible"
                else None,
            )
            x, th, nit = res.x, res.theta, res.iterations
            book.solves[tgi] += res.evaluations
            # polish: exact equilibrium at the returned actuation from the returned state
            eq = scene.solve(fsp.to_u(x[None]), theta0=th[None], options=track)
            th = eq.theta[0]
            if not bool(eq.converged[0] & eq.stable[0]):
                pair_reason[gid[p]] = f"full-space result not a stable equilibrium ({res.message})"
        book.iterations[tgi] += nit
        if nit == 0 and p in default_eq:  # unmoved start solved by the default rule: that is the check
            ver = check(default_eq[p], [tlist[tgi]], sp, tracked=th[None], branch_tol=options.branch_tol)
        else:
            ver = verify(
                scene,
                fsp.to_u(x[None]),
                [tlist[tgi]],
                sp,
                solver_options,
                tracked=th[None],
                branch_tol=options.branch_tol,
            )
            book.solves[tgi] += 1
        reason_before = pair_reason[gid[p]]
        book.settle(ver, torch.tensor([p]), pt, gid)
        if reason_before and not bool(ver.ok[0]):
            pair_reason[gid[p]] = f"{ver.reasons[0]} ({reason_before})"
        x0[p] = x
        theta0[p] = th
    return fs.to_u(x0)
