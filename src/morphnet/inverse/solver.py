"""Top level of the inverse solver: targets → starts → exact optimisation → verification → result."""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from enum import IntEnum
from typing import Any

import numpy as np
import torch
from torch import Tensor

from morphnet import morse
from morphnet.equilibrium import Equilibrium, SolverOptions
from morphnet.inverse.feasible import FeasibleSet
from morphnet.inverse.full_space import full_space_pair
from morphnet.inverse.linalg import mv
from morphnet.inverse.reduced import PairState, evaluate_pairs, reduced_step
from morphnet.inverse.target import ObjectiveSpec, Target, local_margin, objective_terms
from morphnet.inverse.verify import Verification, certify_infeasible, check, verify
from morphnet.inverse.warmstart import Ranker, Starts, cold_starts, exact_shortlist, warm_starts
from morphnet.scene import Scene

__all__ = ["InverseOptions", "InverseResult", "InverseStatus", "solve"]


class InverseStatus(IntEnum):
    """Per-target outcome."""

    SUCCESS = 0
    """Verified: the default-rule equilibrium at ``u`` is stable and meets the target."""
    NOT_CRITICAL = 1
    """Every start stopped (stationary point of J, or verification found the joint not critical)."""
    UNSTABLE = 2
    """The default-rule equilibrium at the best ``u`` is not stable (or its solve failed)."""
    BRANCH_DIFFERS = 3
    """The optimiser's branch meets the target but the default rule lands on another equilibrium."""
    INFEASIBLE = 4
    """Proved impossible within the bounds (see :func:`morphnet.inverse.verify.certify_infeasible`)."""
    MAX_ITER = 5
    """The iteration budget ran out first."""


@dataclass
class InverseOptions:
    """Knobs of :func:`solve` (all have working defaults).

    Attributes:
        stop: ``"feasible"`` ends a start as soon as its tracked equilibrium meets the target (with the
            ``centre`` rule) and verifies it; ``"optimal"`` runs to a stationary point of J first.
        metric: ``"gauss-newton"`` (model Hessian from the residual Jacobian, Levenberg-Marquardt factor
            starting at ``lm_init``) or ``"bfgs"``.
        centre: ``"feasible"`` also requires ``|a_i| ≤ centre · |c_i|/2`` at target joints (the zero of
            ``v·t`` in the middle ``centre`` fraction of the joint's wedge); 1 accepts any sign change.
        n_starts: starts per target (warm: best ranked; cold: ``u = 0`` nudged, then random).
        pool_size: Sobol candidates ranked for warm starts.
        separation: least scaled distance between chosen warm starts.
        refine_steps, refine_lr: gradient steps through a differentiable ranker before solving.
        start_theta: ``"continuation"`` (starts solved by the default rule) or ``"predicted"`` (direct
            solve from the ranker's θ when it gives one; falls back to continuation).
        max_iter: optimiser iterations per start.
        max_backtracks: line-search trials per iteration.
        init_step, max_step: first gradient step and largest step (scaled actuation, ∞-norm).
        gtol, ftol, xtol: stationarity tests (projected gradient, relative J change with a step below
            ``xtol``).
        c1: Armijo constant.
        max_reanchors: how often a start whose branch differs from the default rule restarts from the
            default-rule equilibrium at its actuation.
        branch_tol: largest joint difference (rad) of the same equilibrium.
        jump_ratio, jump_abs: branch-jump guard of the tracking solves (see :mod:`~morphnet.inverse.reduced`).
        consistent: when trial steps are also checked against the default rule (a continuation solve
            per trial; a step onto an equilibrium the default rule does not reach is rejected):
            ``"after_reanchor"`` (pairs that once verified on another branch), ``"always"``, ``"never"``.
        shortlist: warm starts: the ranker's best ``shortlist`` candidates per target are solved by the
            default rule (batched over targets) and re-ranked exactly; the best ``n_starts`` are kept
            (their solves double as verification of an unmoved start). 0 keeps the ranker's order.
        shortlist_weak: the shortlist where the ranker says nothing about the target joint (a
            classifier without a regression head, for a joint target): spread-out candidates of high
            predicted criticality.
        cold_fallback: targets that no warm start solves also get the cold starts: with a shortlist,
            right away (same wave) for every target whose best-ranked candidate does not already meet
            it; otherwise as a last wave.
        shortlist_batch: above this many shortlisted candidates in a call, each target's best-ranked
            candidate is solved first and its others only if it does not meet the target (two calls;
            the same starts as solving all at once, whose result does not depend on the batch). 0
            always solves the best-ranked candidate first (lowest latency of a single target).
        low_load: cost-aware warm ranking: candidates scoring at least ``low_load`` × the best come
            first, least loaded first (their default-rule solve needs fewer continuation increments;
            see :func:`~morphnet.inverse.warmstart.warm_starts`). 0: by score alone.
        first_wave: warm (ranked or given) starts run in two waves: the best ``first_wave`` per target,
            then the others for the targets still open (0: all at once). Cold starts run together.
        verify_fraction, verify_wait: candidates wait (paused, with their sibling starts) until they
            number ``verify_fraction`` × the running pairs, or ``verify_wait`` iterations, or nothing
            else runs; each verification call is one batched continuation solve.
        track_tol, track_max_iter: Newton tolerance/iterations of the warm-started tracking solves.
        full_space_method, full_space_maxiter: SciPy method and iterations of the reference formulation.
        seed: random/Sobol seed.
    """

    stop: str = "feasible"
    metric: str = "gauss-newton"
    lm_init: float = 1e-3
    centre: float = 0.5
    n_starts: int = 4
    pool_size: int = 1024
    separation: float = 0.05
    refine_steps: int = 0
    refine_lr: float = 0.02
    start_theta: str = "continuation"
    max_iter: int = 60
    max_backtracks: int = 10
    init_step: float = 0.05
    max_step: float = 0.25
    gtol: float = 1e-9
    ftol: float = 1e-12
    xtol: float = 1e-10
    c1: float = 1e-4
    max_reanchors: int = 2
    branch_tol: float = 1e-6
    jump_ratio: float = 0.5
    jump_abs: float = 0.05
    consistent: str = "never"
    verify_fraction: float = 0.25
    verify_wait: int = 3
    first_wave: int = 0
    shortlist: int = 4
    shortlist_weak: int = 16
    shortlist_batch: int = 0
    low_load: float = 0.8
    cold_fallback: bool = True
    track_tol: float = 1e-10
    track_max_iter: int = 40
    full_space_method: str = "SLSQP"
    full_space_maxiter: int = 300
    seed: int = 0
    verbose: bool = False

    def __post_init__(self) -> None:
        if self.stop not in ("feasible", "optimal"):
            raise ValueError(f"stop must be 'feasible' or 'optimal', got {self.stop!r}")
        if self.start_theta not in ("continuation", "predicted"):
            raise ValueError(f"start_theta must be 'continuation' or 'predicted', got {self.start_theta!r}")
        if not 0 < self.centre <= 1:
            raise ValueError(f"centre must be in (0, 1], got {self.centre!r}")
        for name in ("n_starts", "pool_size", "max_iter", "max_backtracks", "track_max_iter"):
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


@dataclass
class InverseResult:
    """Per-target results (first axis = target).

    Attributes:
        targets: the targets.
        u: returned actuation ``(T, n_u)`` (SI): the verified one on success, else the best attempt.
        success: ``(T,)`` bool.
        status: ``(T,)`` :class:`InverseStatus` codes; ``reasons`` the human-readable detail.
        objective: ``J`` of the verified shape ``(T,)``.
        local_margin: signed local margin (rad) of the verified shape at the target joints ``(T,)``.
        equilibrium: the verification equilibria (default rule from rest at ``u``).
        morse: the labeller's result along each target's direction on those equilibria.
        start: index of the start that produced ``u`` ``(T,)`` (−1 when none ran).
        start_labels: the labels of the starts per target.
        iterations, solves: optimiser iterations and equilibrium solves spent per target (all starts).
        elapsed: wall time (s) from the call until the target was settled ``(T,)``.
        setup_time: time spent on starts (ranking, start equilibria) before the optimiser ran.
        formulation: ``"reduced"`` or ``"full"``.
    """

    targets: list[Target]
    u: Tensor
    success: Tensor
    status: Tensor
    reasons: list[str]
    objective: Tensor
    local_margin: Tensor
    equilibrium: Equilibrium
    morse: morse.MorseResult
    start: Tensor
    start_labels: list[list[str]]
    iterations: Tensor
    solves: Tensor
    elapsed: Tensor
    setup_time: float
    formulation: str
    actuation_names: tuple[str, ...] = ()
    extra: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.targets)

    def summary(self) -> dict[str, float]:
        n = max(1, len(self))
        counts = torch.bincount(self.status.long(), minlength=len(InverseStatus))
        return {
            "targets": float(len(self)),
            "success_rate": float(self.success.sum()) / n,
            "median_elapsed_s": float(self.elapsed.median()) if len(self) else 0.0,
            "total_iterations": float(self.iterations.sum()),
            "total_solves": float(self.solves.sum()),
            **{f"status_{s.name.lower()}": float(counts[s]) for s in InverseStatus},
        }

    def rows(self) -> list[dict[str, Any]]:
        """One plain dict per target (JSON-serialisable)."""
        out = []
        for i, tg in enumerate(self.targets):
            crit = (self.morse.critical[i].nonzero()[:, 0] + 1).tolist()
            out.append(
                {
                    "target": tg.describe(),
                    "success": bool(self.success[i]),
                    "status": InverseStatus(int(self.status[i])).name.lower(),
                    "reason": self.reasons[i],
                    "u": dict(zip(self.actuation_names, self.u[i].tolist(), strict=False)),
                    "objective": float(self.objective[i]),
                    "local_margin_rad": float(self.local_margin[i]),
                    "morse_count": int(self.morse.count[i]),
                    "critical_joints": crit,
                    "direction": self.morse.direction[i].tolist(),
                    "stable": bool(self.equilibrium.stable[i]),
                    "min_eigenvalue": float(self.equilibrium.min_eigenvalue[i]),
                    "start": int(self.start[i]),
                    "iterations": int(self.iterations[i]),
                    "solves": int(self.solves[i]),
                    "elapsed_s": float(self.elapsed[i]),
                }
            )
        return out

    def table(self) -> str:
        lines = [f"{'target':<32} {'status':<15} {'margin':>8} {'iters':>5}  u"]
        for row in self.rows():
            u = ", ".join(f"{k}={v:+.5g}" for k, v in row["u"].items())
            lines.append(
                f"{row['target'][:32]:<32} {row['status']:<15} {row['local_margin_rad']:>8.4f} "
                f"{row['iterations']:>5}  {u}"
            )
        return "\n".join(lines)


# ------------------------------------------------------------------------------------ resolution
def _as_targets(targets: Any) -> list[Target]:
    if isinstance(targets, Target | Mapping):
        targets = [targets]
    out = []
    for t in targets:
        out.append(t if isinstance(t, Target) else Target.from_mapping(t))
    return out


def _vector(scene: Scene, target: Target) -> Tensor:
    if isinstance(target.direction, str):
        return torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    v = np.asarray(target.direction, dtype=float).reshape(-1)
    if v.size == 2:
        if not scene.planar:
            raise ValueError(f"target {target.describe()}: a 2-vector direction needs a planar scene")
        v = np.array([v[0], 0.0, v[1]])
    return torch.as_tensor(v / np.linalg.norm(v), dtype=torch.float64)


def _bounds(scene: Scene, target: Target) -> tuple[np.ndarray, np.ndarray, float]:
    lo, hi = (np.asarray(b, dtype=float).copy() for b in scene.bounds)
    if target.lower is not None:
        lo = np.asarray(target.lower, dtype=float).reshape(-1)
    if target.upper is not None:
        hi = np.asarray(target.upper, dtype=float).reshape(-1)
    if lo.shape != (scene.actuation_dim,) or hi.shape != (scene.actuation_dim,):
        raise ValueError(f"target {target.describe()}: bounds need {scene.actuation_dim} entries each")
    if np.any(lo > hi):
        raise ValueError(f"target {target.describe()}: lower bound exceeds upper")
    ball = scene.actuation_slices().get("UniformField")
    fmax = math.inf
    if ball is not None:
        fmax = target.field_max if target.field_max is not None else (scene.field_max or math.inf)
    elif target.field_max is not None:
        raise ValueError(f"target {target.describe()}: field_max given but the scene has no uniform field")
    return lo, hi, float(fmax)


def _spec_rows(scene: Scene, targets: list[Target]) -> list[ObjectiveSpec]:
    n = scene.n_joints
    rows = []
    for tg in targets:
        for j in tg.joints:
            if j > n:
                raise ValueError(f"target {tg.describe()}: joint {j} > N = {n}")
            if tg.direction == "distal" and j == n:
                raise ValueError(f"target {tg.describe()}: joint N never counts along 'distal' (⟂ tip link)")
        roles = torch.zeros(1, n, dtype=torch.float64)
        for j in tg.joints:
            roles[0, j - 1] = 1.0
        rows.append(
            ObjectiveSpec(
                v=_vector(scene, tg)[None],
                distal=torch.tensor([tg.direction == "distal"]),
                roles=roles,
                alpha=torch.tensor([float(tg.alpha)], dtype=torch.float64),
                epsilon=torch.tensor([float(tg.epsilon)], dtype=torch.float64),
                margin=torch.tensor([float(tg.margin)], dtype=torch.float64),
                count=torch.tensor([-1 if tg.count is None else int(tg.count)]),
            )
        )
    return rows


def _cat_specs(rows: list[ObjectiveSpec]) -> ObjectiveSpec:
    return ObjectiveSpec(
        *(torch.cat([getattr(r, f.name) for r in rows]) for f in fields(ObjectiveSpec) if f.name != "extra")
    )


def _cat_sets(sets: list[FeasibleSet]) -> FeasibleSet:
    s0 = sets[0]
    return FeasibleSet(
        torch.cat([s.lower for s in sets]),
        torch.cat([s.upper for s in sets]),
        torch.cat([s.radius for s in sets]),
        s0.ball,
        s0.scale,
        s0.epm,
    )


def feasible_mask(terms: dict[str, Tensor], spec: ObjectiveSpec, centre: float) -> Tensor:
    """Whether tracked shapes meet their targets: joints critical with margin and centred; counts exact
    with the global margin."""
    s, a, c = terms["s"], terms["a"], terms["c"]
    joint_rows = spec.count < 0
    target = spec.roles > 0
    lm = local_margin(s, spec.roles)
    centred = (a.abs() <= centre * c.abs() / 2) | ~target
    ok_joint = (lm >= spec.margin * (1 + 1e-9)) & centred.all(-1) & (target.any(-1))
    cnt = ((s[:, :-1] * s[:, 1:]) < 0).sum(-1)
    big = torch.full_like(s, 2.0)
    s_abs = torch.where(spec.distal[:, None] & (torch.arange(s.shape[1]) == s.shape[1] - 1), big, s.abs())
    gm = torch.asin(s_abs.amin(-1).clamp(max=1.0))
    ok_count = (cnt == spec.count) & (gm >= spec.margin * (1 + 1e-9))
    return torch.where(joint_rows, ok_joint, ok_count)


def _count_roles(terms: dict[str, Tensor], spec: ObjectiveSpec) -> Tensor:
    """Joint roles of count rows from their start shapes: the n joints closest to critical."""
    roles = spec.roles.clone()
    s = terms["s"]
    near = torch.minimum(s[:, :-1].abs(), s[:, 1:].abs())
    signed = torch.where(s[:, :-1] * s[:, 1:] < 0, near, -near)
    n_j = s.shape[1] - 1
    for r in (spec.count >= 0).nonzero()[:, 0].tolist():
        n = int(spec.count[r])
        allowed = torch.ones(n_j, dtype=torch.bool)
        if bool(spec.distal[r]):
            allowed[-1] = False
        key = torch.where(allowed, signed[r], torch.full_like(signed[r], -math.inf))
        roles[r] = torch.where(allowed, -1.0, 0.0)
        if n > 0:
            roles[r, torch.argsort(key, descending=True)[:n]] = 1.0
    return roles


# ------------------------------------------------------------------------------------ main entry
def solve(
    scene: Scene,
    targets: Target | Mapping | Sequence[Target | Mapping],
    surrogate: Ranker | None = None,
    *,
    formulation: str = "reduced",
    starts: Tensor | np.ndarray | None = None,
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
    tlist = _as_targets(targets)
    if not tlist:
        raise ValueError("no targets")
    n_t = len(tlist)
    specs = _spec_rows(scene, tlist)
    sets = []
    field_bounds = []
    for tg in tlist:
        lo, hi, fmax = _bounds(scene, tg)
        sets.append(FeasibleSet.build(scene, lo[None], hi[None], np.array([fmax])))
        corner = np.linalg.norm(
            np.maximum(np.abs(lo), np.abs(hi))[scene.actuation_slices().get("UniformField", slice(0, 0))]
        )
        field_bounds.append(min(fmax, float(corner)) if corner > 0 else fmax)
    # ---------------------------------------------------------------- certificates
    reasons_t: list[str | None] = [
        certify_infeasible(scene, tg, fb) for tg, fb in zip(tlist, field_bounds, strict=True)
    ]
    solves = torch.zeros(n_t, dtype=torch.long)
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
            )
            for r, i in enumerate(live):
                solves[i] += sub.solve_counts[r]  # type: ignore[index]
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
    track = SolverOptions(method="direct", tol=options.track_tol, max_iter=options.track_max_iter)
    iterations = torch.zeros(n_t, dtype=torch.long)
    elapsed = torch.zeros(n_t, dtype=torch.float64)
    best_pair = [-1] * n_t
    target_done = torch.tensor([r is not None for r in reasons_t])
    for i in range(n_t):
        if target_done[i]:
            elapsed[i] = time.perf_counter() - t_start
    pair_reason: list[str] = [""] * n_p
    verified_rows: dict[Any, Any] = {}
    setup_time = 0.0
    final_u = torch.zeros(n_p, scene.actuation_dim, dtype=torch.float64)
    n_first = options.first_wave if options.first_wave > 0 else options.n_starts
    if surrogate is None and starts is None:
        n_first = max(n_first, options.n_starts)  # cold starts are not ranked: run them together
    waves = [(0, n_first), (n_first, 1 << 30)]
    runner = _reduced if formulation == "reduced" else _full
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
        spec = _cat_specs([specs[pair_target[p]] for p in gid])
        fs = _cat_sets([sets[pair_target[p]] for p in gid])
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
        solves.index_add_(0, ptw, fresh.long())
        x0 = fs.to_x(u0)
        terms0 = objective_terms(scene.pose(theta0).tangents, spec)
        if bool((spec.count >= 0).any()):
            spec.roles = _count_roles(terms0, spec)
        if lo_k == 0:
            setup_time = time.perf_counter() - t_start
        final_u[sel] = runner(
            scene,
            tlist,
            spec,
            fs,
            x0,
            theta0,
            ptw,
            options,
            solver_options,
            track,
            iterations,
            solves,
            elapsed,
            best_pair,
            target_done,
            pair_reason,
            verified_rows,
            t_start,
            gid,
            default_eq,
        )
    for i in range(n_t):  # verified but uncentred starts of targets the optimiser could not improve
        fb = verified_rows.get(("fallback", i))
        if fb is not None and not bool(target_done[i]):
            ver, r, p = fb
            target_done[i] = True
            best_pair[i] = p
            verified_rows[p] = (ver, r)
            pair_reason[p] = "verified"
            elapsed[i] = time.perf_counter() - t_start
    return _assemble(
        scene,
        tlist,
        specs,
        reasons_t,
        pair_target,
        pair_start,
        pair_reason,
        verified_rows,
        best_pair,
        iterations,
        solves,
        elapsed,
        start_set,
        setup_time,
        formulation,
        solver_options,
        t_start,
        final_u,
    )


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
        eq = (
            scene.solve(u0[idx], options=solver_options)
            if solver_options is not None
            else scene.solve(u0[idx])
        )
        theta[idx] = eq.theta
        for r, p in enumerate(idx.tolist()):
            default[p] = eq[r : r + 1]
    fresh = torch.ones(n_p, dtype=torch.bool)
    if start_set.solved is not None:
        for p, (t, k) in enumerate(zip(pair_target, pair_start, strict=True)):
            rows = start_set.solved[t]
            fresh[p] = not (rows is not None and k < len(rows))
    return theta, default, fresh


def _presettle(
    scene,
    tlist,
    spec,
    theta0,
    pt,
    options,
    default_eq,
    best_pair,
    target_done,
    elapsed,
    verified_rows,
    pair_reason,
    t_start,
    gid,
) -> None:
    """Check the unmoved default-rule starts (no solve): centred ones settle their target, verified
    uncentred ones are kept as ``verified_rows[("fallback", target)]``."""
    terms_pre = objective_terms(scene.pose(theta0).tangents, spec)
    loose = feasible_mask(terms_pre, spec, 1.0)
    strict = feasible_mask(terms_pre, spec, options.centre)
    rows = [p for p in loose.nonzero()[:, 0].tolist() if p in default_eq and not bool(target_done[pt[p]])]
    if not rows:
        return
    ver = check(
        Equilibrium.concatenate([default_eq[p] for p in rows]),
        [tlist[int(pt[p])] for p in rows],
        spec.select(torch.as_tensor(rows)),
        tracked=theta0[rows],
        branch_tol=options.branch_tol,
    )
    settle = [r for r, p in enumerate(rows) if bool(ver.ok[r]) and bool(strict[p])]
    for r, p in enumerate(rows):
        if bool(ver.ok[r]) and not bool(strict[p]):
            verified_rows.setdefault(("fallback", int(pt[p])), (ver, r, gid[p]))
    if settle:
        sub = torch.as_tensor(settle)
        part = Verification(
            ver.equilibrium[sub],
            ver.ok[sub],
            [ver.reasons[r] for r in settle],
            ver.local_margin[sub],
            ver.objective[sub],
            _select_morse(ver.morse, sub),
            ver.branch_differs[sub],
        )
        _settle_verified(
            part,
            torch.as_tensor([rows[r] for r in settle]),
            pt,
            best_pair,
            target_done,
            elapsed,
            verified_rows,
            pair_reason,
            t_start,
            gid,
        )


def _select_morse(m: morse.MorseResult, index: Tensor) -> morse.MorseResult:
    return morse.MorseResult(
        **{n: getattr(m, n)[index] for n in ("count", "direction", "critical", "margin", "ambiguous")}
    )


def _settle_verified(
    ver,
    rows: Tensor,
    pt: Tensor,
    best_pair: list[int],
    target_done: Tensor,
    elapsed: Tensor,
    verified_rows: dict[int, Any],
    pair_reason: list[str],
    t_start: float,
    gid: list[int],
) -> list[int]:
    """Record verified pairs (``rows`` local, ``gid`` their global ids); returns the failed rows."""
    failed = []
    for r, p in enumerate(rows.tolist()):
        tgi = int(pt[p])
        pair_reason[gid[p]] = ver.reasons[r]
        if bool(ver.ok[r]):
            if not bool(target_done[tgi]):
                target_done[tgi] = True
                best_pair[tgi] = gid[p]
                verified_rows[gid[p]] = (ver, r)
                elapsed[tgi] = time.perf_counter() - t_start
        else:
            failed.append(r)
    return failed


def _reduced(
    scene,
    tlist,
    spec,
    fs,
    x0,
    theta0,
    pt,
    options,
    solver_options,
    track,
    iterations,
    solves,
    elapsed,
    best_pair,
    target_done,
    pair_reason,
    verified_rows,
    t_start,
    gid,
    default_eq,
) -> Tensor:
    n_p = x0.shape[0]
    n_u = x0.shape[1]
    # starts solved by the default rule that already meet the target settle without any derivative;
    # verified ones that are not centred become the target's fallback while the optimiser centres them
    if options.stop == "feasible" and default_eq:
        _presettle(
            scene,
            tlist,
            spec,
            theta0,
            pt,
            options,
            default_eq,
            best_pair,
            target_done,
            elapsed,
            verified_rows,
            pair_reason,
            t_start,
            gid,
        )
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
    )
    active = torch.isfinite(state.grad).all(-1)
    for p in (~active).nonzero()[:, 0].tolist():
        if bool(target_done[pt[p]]):
            continue
        pair_reason[gid[p]] = "start equilibrium not stable"
    for p in (~active).nonzero()[:, 0].tolist():
        pair_reason[gid[p]] = "start equilibrium not stable"
    reanchors = torch.zeros(n_p, dtype=torch.long)
    fallback = torch.zeros(n_p, dtype=torch.bool)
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
            eq_fresh = (
                scene.solve(uf, options=solver_options) if solver_options is not None else scene.solve(uf)
            )
            solves.index_add_(0, pt[fi], torch.ones(len(fresh), dtype=torch.long))
        idx = torch.as_tensor(known + fresh, dtype=torch.long)
        eq_all = Equilibrium.concatenate(([eq_known] if known else []) + ([eq_fresh] if fresh else []))
        ver = check(
            eq_all,
            [tlist[int(pt[p])] for p in idx.tolist()],
            spec.select(idx),
            tracked=state.theta[idx],
            branch_tol=options.branch_tol,
        )
        failed = _settle_verified(
            ver, idx, pt, best_pair, target_done, elapsed, verified_rows, pair_reason, t_start, gid
        )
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
            state.sens[pi] = sn
            state.jac[pi] = jc
            state.lm[pi] = options.lm_init
            fallback[pi] = False
            state.theta[pi] = th
            state.J[pi] = j
            state.grad[pi] = g
            for k in state.terms:
                state.terms[k][pi] = tm[k]
            state.curved[pi] = False
            state.hinv[pi] = torch.eye(n_u, dtype=torch.float64)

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
        sub = PairState(
            x=state.x[act],
            theta=state.theta[act],
            J=state.J[act],
            grad=state.grad[act],
            hinv=state.hinv[act],
            curved=state.curved[act],
            terms={k: v[act] for k, v in state.terms.items()},
            sens=state.sens[act],
            jac=state.jac[act],
            lm=state.lm[act],
            fallback=fallback[act],
        )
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
        state.x[act], state.theta[act], state.J[act], state.grad[act] = sub.x, sub.theta, sub.J, sub.grad
        state.hinv[act], state.curved[act], state.sens[act] = sub.hinv, sub.curved, sub.sens
        state.jac[act], state.lm[act] = sub.jac, sub.lm
        if sub.fallback is not None:
            fallback[act] = sub.fallback
        for k in state.terms:
            state.terms[k][act] = sub.terms[k]
        pair_iter[act] += 1
        iterations.index_add_(0, pt[act], torch.ones(act.numel(), dtype=torch.long))
        solves.index_add_(0, pt[act], info["solves"])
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
                f"t={time.perf_counter() - t_start:.2f}s; pair0 J={float(sub.J[0]):.3e} "
                f"x={sub.x[0].tolist()} lm={float(sub.lm[0]):.1e} dx={float(info['dx'][0]):.2e}",
                flush=True,
            )
    for p in (active & ~target_done[pt]).nonzero()[:, 0].tolist():
        if not pair_reason[gid[p]]:
            pair_reason[gid[p]] = "max iterations"
    return fs.to_u(state.x)


def _full(
    scene,
    tlist,
    spec,
    fs,
    x0,
    theta0,
    pt,
    options,
    solver_options,
    track,
    iterations,
    solves,
    elapsed,
    best_pair,
    target_done,
    pair_reason,
    verified_rows,
    t_start,
    gid,
    default_eq,
) -> Tensor:
    n_p = x0.shape[0]
    for p in range(n_p):
        tgi = int(pt[p])
        if bool(target_done[tgi]):
            continue
        sp = spec.select(torch.tensor([p]))
        fsp = fs.select(torch.tensor([p]))
        terms = objective_terms(scene.pose(theta0[p : p + 1]).tangents, sp)
        if options.stop == "feasible" and p in default_eq and bool(feasible_mask(terms, sp, 1.0)[0]):
            _presettle(
                scene,
                tlist,
                sp,
                theta0[p : p + 1],
                pt[p : p + 1],
                options,
                {0: default_eq[p]},
                best_pair,
                target_done,
                elapsed,
                verified_rows,
                pair_reason,
                t_start,
                [gid[p]],
            )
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
            solves[tgi] += res.evaluations
            # polish: exact equilibrium at the returned actuation from the returned state
            eq = scene.solve(fsp.to_u(x[None]), theta0=th[None], options=track)
            th = eq.theta[0]
            if not bool(eq.converged[0] & eq.stable[0]):
                pair_reason[gid[p]] = f"full-space result not a stable equilibrium ({res.message})"
        iterations[tgi] += nit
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
            solves[tgi] += 1
        reason_before = pair_reason[gid[p]]
        _settle_verified(
            ver,
            torch.tensor([p]),
            pt,
            best_pair,
            target_done,
            elapsed,
            verified_rows,
            pair_reason,
            t_start,
            gid,
        )
        if reason_before and not bool(ver.ok[0]):
            pair_reason[gid[p]] = f"{ver.reasons[0]} ({reason_before})"
        x0[p] = x
        theta0[p] = th
    return fs.to_u(x0)


def _assemble(
    scene,
    tlist,
    specs,
    reasons_t,
    pair_target,
    pair_start,
    pair_reason,
    verified_rows,
    best_pair,
    iterations,
    solves,
    elapsed,
    start_set,
    setup_time,
    formulation,
    solver_options,
    t_start,
    final_u,
) -> InverseResult:
    n_t = len(tlist)
    u_out = torch.full((n_t, scene.actuation_dim), float("nan"), dtype=torch.float64)
    start = torch.full((n_t,), -1, dtype=torch.long)
    status = torch.zeros(n_t, dtype=torch.uint8)
    reasons: list[str] = [""] * n_t
    priority = {
        "branch differs": InverseStatus.BRANCH_DIFFERS,
        "unstable": InverseStatus.UNSTABLE,
        "not critical": InverseStatus.NOT_CRITICAL,
        "margin too small": InverseStatus.NOT_CRITICAL,
        "count differs": InverseStatus.NOT_CRITICAL,
        "verification solve failed": InverseStatus.UNSTABLE,
    }
    for i in range(n_t):
        if reasons_t[i] is not None:
            status[i] = int(InverseStatus.INFEASIBLE)
            reasons[i] = reasons_t[i]  # type: ignore[assignment]
            u_out[i] = start_set.u[i][0]
            continue
        pairs = [p for p, t in enumerate(pair_target) if t == i]
        if best_pair[i] >= 0:
            p = best_pair[i]
            ver, r = verified_rows[p]
            u_out[i] = ver.equilibrium.actuation[r]
            start[i] = pair_start[p]
            status[i] = int(InverseStatus.SUCCESS)
            reasons[i] = "verified"
            continue
        # failure: pick the most telling reason
        codes = []
        for p in pairs:
            text = pair_reason[p]
            code = InverseStatus.MAX_ITER if "max iterations" in text else InverseStatus.NOT_CRITICAL
            for key, c in priority.items():
                if text.startswith(key):
                    code = c
                    break
            codes.append(code)
        order = [
            InverseStatus.BRANCH_DIFFERS,
            InverseStatus.UNSTABLE,
            InverseStatus.NOT_CRITICAL,
            InverseStatus.MAX_ITER,
        ]
        pick = min(range(len(pairs)), key=lambda q: order.index(codes[q])) if pairs else -1
        if pick >= 0:
            status[i] = int(codes[pick])
            texts = sorted({pair_reason[p] or "unknown" for p in pairs})
            reasons[i] = "; ".join(f"{t}" for t in texts)
            start[i] = pair_start[pairs[pick]]
        else:
            status[i] = int(InverseStatus.MAX_ITER)
            reasons[i] = "no start"
        elapsed[i] = time.perf_counter() - t_start if elapsed[i] == 0 else elapsed[i]
    fail = [i for i in range(n_t) if best_pair[i] < 0]
    for i in fail:
        if reasons_t[i] is not None:
            continue
        pairs = [p for p, t in enumerate(pair_target) if t == i]
        k = int(start[i])
        match = [p for p in pairs if pair_start[p] == k]
        u_out[i] = final_u[match[0]] if match else start_set.u[i][max(k, 0)]
    eqs: list[Any] = [None] * n_t
    mr: list[Any] = [None] * n_t
    obj = torch.zeros(n_t, dtype=torch.float64)
    lmar = torch.zeros(n_t, dtype=torch.float64)
    for i in range(n_t):
        if best_pair[i] >= 0:
            ver, r = verified_rows[best_pair[i]]
            eqs[i] = ver.equilibrium[r : r + 1]
            mr[i] = (ver.morse, r)
            obj[i], lmar[i] = ver.objective[r], ver.local_margin[r]
    if fail:
        idx = torch.as_tensor(fail)
        ver = verify(
            scene, u_out[idx], [tlist[i] for i in fail], _cat_specs([specs[i] for i in fail]), solver_options
        )
        for r, i in enumerate(fail):
            eqs[i] = ver.equilibrium[r : r + 1]
            mr[i] = (ver.morse, r)
            obj[i], lmar[i] = ver.objective[r], ver.local_margin[r]
    equilibrium = Equilibrium.concatenate(eqs)
    labels = morse.MorseResult(
        **{
            name: torch.stack([getattr(m, name)[r] for m, r in mr])
            for name in ("count", "direction", "critical", "margin", "ambiguous")
        }
    )
    ok = status == int(InverseStatus.SUCCESS)
    return InverseResult(
        targets=tlist,
        u=u_out,
        success=ok,
        status=status,
        reasons=reasons,
        objective=obj,
        local_margin=lmar,
        equilibrium=equilibrium,
        morse=labels,
        start=start,
        start_labels=start_set.labels,
        iterations=iterations,
        solves=solves,
        elapsed=elapsed,
        setup_time=setup_time,
        formulation=formulation,
        actuation_names=scene.actuation_names,
    )
