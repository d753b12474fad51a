"""Top level of the inverse solver: targets → starts → exact optimisation → verification → result.

:func:`solve` resolves the targets (:mod:`~morphnet.inverse.problem`), certifies the infeasible ones,
builds the starts (warm: ranked and shortlisted, :mod:`~morphnet.inverse.warmstart`; cold; or given),
runs them in waves through a runner (:func:`~morphnet.inverse.reduced.run_reduced` or
:func:`~morphnet.inverse.full_space.run_full`) that settles verified targets in a
:class:`~morphnet.inverse.result.Ledger`, and assembles the :class:`~morphnet.inverse.result.InverseResult`.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import fields
from typing import Any

import numpy as np
import torch
from torch import Tensor

from morphnet.inverse.full_space import run_full
from morphnet.inverse.options import InverseOptions, InverseStatus
from morphnet.inverse.problem import (
    as_targets,
    cat_sets,
    cat_specs,
    count_roles,
    feasible_mask,
    spec_rows,
    target_bounds,
)
from morphnet.inverse.reduced import run_reduced
from morphnet.inverse.result import InverseResult, Ledger, Wave, assemble
from morphnet.inverse.target import Target, objective_terms
from morphnet.inverse.verify import certify_infeasible
from morphnet.inverse.warmstart import Ranker, Starts, cold_starts, exact_shortlist, warm_starts
from morphnet.physics.equilibrium import Equilibrium, SolverOptions
from morphnet.physics.feasible import FeasibleSet
from morphnet.physics.scene import Scene

__all__ = ["InverseOptions", "InverseResult", "InverseStatus", "feasible_mask", "solve"]

_spec_rows = spec_rows  # former private name (kept for callers of the old module layout)


def solve(
    scene: Scene,
    targets: Target | Mapping | Sequence[Target | Mapping],
    surrogate: Ranker | None = None,
    *,
    formulation: str = "reduced",
    starts: Tensor | np.ndarray | None = None,
    start: tuple[Tensor | np.ndarray, Tensor | np.ndarray] | None = None,
    options: InverseOptions | None = None,
    solver_options: SolverOptions | None = None,
    **overrides: Any,
) -> InverseResult:
    """Find actuations whose default-branch equilibrium meets each target.

    Args:
        scene: the scene.
        targets: one or several :class:`Target` (or mappings for :meth:`Target.from_mapping`).
        surrogate: a ranker (any object with ``predict(u)``, see :mod:`morphnet.inverse.warmstart`) for
            warm starts; None gives cold starts (``u = 0`` nudged, then random).
        formulation: ``"reduced"`` (IFT/adjoint, batched) or ``"full"`` (SciPy, equilibrium as an
            equality constraint; per pair).
        starts: explicit starting actuations ``(k, n_u)`` for every target or ``(T, k, n_u)`` (SI).
        start: the robot's current state ``(u0 (n_u,), θ0 (N, d))``: every returned ``u`` is then verified
            along the straight actuation path from it (:mod:`~morphnet.inverse.path`): success needs the
            path to end on the target morphology without a snap-through; a target it reaches only
            through one is reported as ``JUMP`` with where along the path.
        options: :class:`InverseOptions`; keyword ``overrides`` replace single fields.
        solver_options: options of the default-rule solves (verification and start equilibria).

    Returns:
        :class:`InverseResult` with one verified status per target.
    """
    t_start = time.perf_counter()
    if options is None:
        options = InverseOptions(**overrides)
    elif overrides:
        options = InverseOptions(
            **{**{f.name: getattr(options, f.name) for f in fields(options)}, **overrides}
        )
    if formulation not in ("reduced", "full"):
        raise ValueError(f"formulation must be 'reduced' or 'full', got {formulation!r}")
    tlist = as_targets(targets)
    if not tlist:
        raise ValueError("no targets")
    path_start = None if start is None else _start_state(scene, start)
    n_t = len(tlist)
    specs = spec_rows(scene, tlist)
    sets = []
    field_bounds = []
    for tg in tlist:
        lo, hi, fmax = target_bounds(scene, tg)
        sets.append(FeasibleSet.build(scene, lo[None], hi[None], np.array([fmax])))
        corner = np.linalg.norm(
            np.maximum(np.abs(lo), np.abs(hi))[scene.actuation_slices().get("UniformField", slice(0, 0))]
        )
        field_bounds.append(min(fmax, float(corner)) if corner > 0 else fmax)
    # ---------------------------------------------------------------- certificates
    reasons_t: list[str | None] = [
        certify_infeasible(scene, tg, fb) for tg, fb in zip(tlist, field_bounds, strict=True)
    ]
    book = Ledger.start(tlist, [r is not None for r in reasons_t], t_start)
    # ---------------------------------------------------------------- starts
    if starts is not None:
        st = torch.as_tensor(np.asarray(starts, dtype=float))
        if st.ndim == 2:
            st = st[None].expand(n_t, -1, -1)
        if st.ndim != 3 or st.shape[0] != n_t or st.shape[2] != scene.actuation_dim:
            raise ValueError(
                f"starts must have shape (k, {scene.actuation_dim}) or ({n_t}, k, {scene.actuation_dim})"
            )
        start_set = Starts(
            [st[i].clone() for i in range(n_t)],
            [None] * n_t,
            [[f"given#{k}" for k in range(st.shape[1])]] * n_t,
        )
        start_set.u = [
            sets[i].to_u(sets[i].select(torch.zeros(st.shape[1], dtype=torch.long)).project(sets[i].to_x(u)))
            for i, u in enumerate(start_set.u)
        ]
    elif surrogate is not None:
        shortlist = max(options.shortlist, options.n_starts)
        live = [i for i in range(n_t) if reasons_t[i] is None]
        start_set = warm_starts(
            scene,
            tlist,
            specs,
            sets,
            surrogate,
            shortlist if options.shortlist else options.n_starts,
            options.pool_size,
            options.seed,
            options.separation,
            options.refine_steps,
            options.refine_lr,
            n_weak=max(options.shortlist_weak, shortlist) if options.shortlist else None,
            low_load=options.low_load,
            slack=options.low_load_slack,
            centre=options.centre if options.stop == "feasible" else None,
        )
        if options.shortlist and live:
            sub = Starts(
                [start_set.u[i] for i in live], [None] * len(live), [start_set.labels[i] for i in live]
            )
            live_specs = [specs[i] for i in live]

            def accept(t: Tensor, r: int) -> Tensor:
                rows = live_specs[r].expand(t.shape[0])
                return feasible_mask(objective_terms(t, rows), rows, options.centre)

            sub = exact_shortlist(
                scene,
                sub,
                [tlist[i] for i in live],
                live_specs,
                options.n_starts,
                solver_options,
                accept=accept if options.stop == "feasible" else None,
                stage_limit=options.shortlist_batch,
                first=options.shortlist_first,
            )
            for r, i in enumerate(live):
                book.solves[i] += sub.solve_counts[r]  # type: ignore[index]
            solved: list[Any] = [None] * n_t
            for r, i in enumerate(live):
                start_set.u[i], start_set.labels[i], solved[i] = sub.u[r], sub.labels[r], sub.solved[r]  # type: ignore[index]
                start_set.theta[i] = None
            start_set.solved = solved
            accepted_first = [True] * n_t
            for r, i in enumerate(live):
                accepted_first[i] = bool(sub.first_accepted[r]) if sub.first_accepted else False
            start_set.first_accepted = accepted_first
    else:
        start_set = cold_starts(scene, tlist, sets, options.n_starts, options.seed)
    # pairs (skip certified-infeasible targets)
    pair_target: list[int] = []
    pair_start: list[int] = []
    for i in range(n_t):
        if reasons_t[i] is not None:
            continue
        for k in range(start_set.u[i].shape[0]):
            pair_target.append(i)
            pair_start.append(k)
    n_p = len(pair_target)
    pt = torch.as_tensor(pair_target, dtype=torch.long)
    track = options.track
    target_done, pair_reason = book.target_done, book.pair_reason
    pair_reason.extend([""] * n_p)
    setup_time = 0.0
    final_u = torch.zeros(n_p, scene.actuation_dim, dtype=torch.float64)
    n_first = options.first_wave if options.first_wave > 0 else options.n_starts
    if surrogate is None and starts is None:
        n_first = max(n_first, options.n_starts)  # cold starts are not ranked: run them together
    waves = [(0, n_first), (n_first, 1 << 30)]
    runner = run_reduced if formulation == "reduced" else run_full
    ran: set[int] = set()
    fallback_added = surrogate is None or not options.cold_fallback

    def add_cold(open_t: list[int]) -> None:
        nonlocal n_p, pt, final_u
        cold = cold_starts(
            scene, [tlist[i] for i in open_t], [sets[i] for i in open_t], options.n_starts, options.seed
        )
        for r, i in enumerate(open_t):
            k0 = start_set.u[i].shape[0]
            start_set.u[i] = torch.cat([start_set.u[i], cold.u[r]])
            start_set.labels[i] = list(start_set.labels[i]) + cold.labels[r]
            for k in range(cold.u[r].shape[0]):
                pair_target.append(i)
                pair_start.append(k0 + k)
                pair_reason.append("")
        n_p = len(pair_target)
        pt = torch.as_tensor(pair_target, dtype=torch.long)
        extra = torch.zeros(n_p - final_u.shape[0], scene.actuation_dim, dtype=torch.float64)
        final_u = torch.cat([final_u, extra])

    if not fallback_added and start_set.first_accepted is not None:
        # the shortlist already tells which targets need optimisation: they get the cold starts too,
        # in the same wave (no serial tail)
        fallback_added = True
        add_cold([i for i in range(n_t) if reasons_t[i] is None and not start_set.first_accepted[i]])
        waves = [(0, 1 << 30)]
    w = 0
    while True:
        if w == len(waves):
            if fallback_added:
                break
            # warm starts exhausted: the targets still open also get the cold starts (a last wave)
            fallback_added = True
            open_t = [i for i in range(n_t) if not bool(target_done[i]) and reasons_t[i] is None]
            if not open_t:
                break
            add_cold(open_t)
            waves.append((0, 1 << 30))
        lo_k, hi_k = waves[w]
        w += 1
        gid = [
            p
            for p in range(n_p)
            if lo_k <= pair_start[p] < hi_k and not bool(target_done[pair_target[p]]) and p not in ran
        ]
        ran.update(gid)
        if not gid:
            continue
        sel = torch.as_tensor(gid, dtype=torch.long)
        ptw = pt[sel]
        spec = cat_specs([specs[pair_target[p]] for p in gid])
        fs = cat_sets([sets[pair_target[p]] for p in gid])
        u0 = torch.stack([start_set.u[pair_target[p]][pair_start[p]] for p in gid]).to(torch.float64)
        theta0, default_eq, fresh = _start_equilibria(
            scene,
            u0,
            [pair_target[p] for p in gid],
            [pair_start[p] for p in gid],
            start_set,
            options,
            solver_options,
            track,
        )
        book.solves.index_add_(0, ptw, fresh.long())
        terms0 = objective_terms(scene.pose(theta0).tangents, spec)
        if bool((spec.count >= 0).any()):
            spec.roles = count_roles(terms0, spec)
        if lo_k == 0:
            setup_time = time.perf_counter() - t_start
        wave = Wave(ptw, gid, spec, fs, fs.to_x(u0), theta0, default_eq)
        final_u[sel] = runner(scene, book, wave, options, solver_options)
    book.use_fallbacks()  # verified but uncentred starts of targets the optimiser could not improve
    result = assemble(
        scene,
        book,
        specs,
        reasons_t,
        pair_target,
        pair_start,
        start_set,
        setup_time,
        formulation,
        solver_options,
        final_u,
    )
    if path_start is None:
        return result
    from morphnet.inverse.path import apply_path, check_path

    u0, theta0 = path_start
    checked = check_path(
        scene, u0, theta0, result.u, tlist, cat_specs(specs), options.path_steps, solver_options
    )
    return apply_path(result, checked)


def _start_state(
    scene: Scene, start: tuple[Tensor | np.ndarray, Tensor | np.ndarray]
) -> tuple[Tensor, Tensor]:
    """The start ``(u0 (n_u,), θ0 (N, d))`` checked; a ``ValueError`` names the bad part."""
    if not isinstance(start, (tuple, list)) or len(start) != 2:
        raise ValueError("start must be a pair (u0, theta0)")
    try:
        u0 = scene.check_actuation(start[0])
    except ValueError as exc:
        raise ValueError(f"start u0: {exc}") from None
    if u0.shape[0] != 1:
        raise ValueError(f"start u0 must be one actuation ({scene.actuation_dim},), got {tuple(u0.shape)}")
    th = torch.as_tensor(np.asarray(start[1], dtype=float)).reshape(-1)
    if th.numel() != scene.n_joints * scene.dof or not bool(torch.isfinite(th).all()):
        raise ValueError(f"start theta0 must be {scene.n_joints * scene.dof} finite joint coordinates (N, d)")
    return u0[0], th.reshape(scene.n_joints, scene.dof)


def _start_equilibria(
    scene: Scene,
    u0: Tensor,
    pair_target: list[int],
    pair_start: list[int],
    start_set: Starts,
    options: InverseOptions,
    solver_options: SolverOptions | None,
    track: SolverOptions,
) -> tuple[Tensor, dict[int, Equilibrium], Tensor]:
    """Start equilibria; the default-rule solutions (row → 1-sample Equilibrium) where the start was
    solved by the default rule (those double as the verification of an unmoved start); and which rows
    needed a solve here."""
    n_p = u0.shape[0]
    theta = torch.zeros(n_p, scene.n_joints, scene.dof, dtype=torch.float64)
    need = torch.ones(n_p, dtype=torch.bool)
    default: dict[int, Equilibrium] = {}
    if start_set.solved is not None:
        for p, (t, k) in enumerate(zip(pair_target, pair_start, strict=True)):
            rows = start_set.solved[t]
            if rows is not None and k < len(rows):
                default[p] = rows[k]
                theta[p] = rows[k].theta[0]
                need[p] = False
    if options.start_theta == "predicted":
        have = [
            i
            for i, (t, k) in enumerate(zip(pair_target, pair_start, strict=True))
            if start_set.theta[t] is not None and bool(need[i])
        ]
        if have:
            idx = torch.as_tensor(have)
            th = torch.stack([start_set.theta[pair_target[i]][pair_start[i]] for i in have])  # type: ignore[index]
            eq = scene.solve(u0[idx], theta0=th, options=track)
            ok = eq.converged & eq.stable
            theta[idx[ok]] = eq.theta[ok]
            need[idx[ok]] = False
    idx = need.nonzero()[:, 0]
    if idx.numel():
        eq = scene.solve(u0[idx], options=solver_options)
        theta[idx] = eq.theta
        for r, p in enumerate(idx.tolist()):
            default[p] = eq[r : r + 1]
    fresh = torch.ones(n_p, dtype=torch.bool)
    if start_set.solved is not None:
        for p, (t, k) in enumerate(zip(pair_target, pair_start, strict=True)):
            rows = start_set.solved[t]
            fresh[p] = not (rows is not None and k < len(rows))
    return theta, default, fresh
