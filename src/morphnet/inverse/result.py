"""Per-target bookkeeping of one :func:`morphnet.inverse.solve` call, shared by the runners, and its result.

A *pair* is one (target, start). The ledger records, per target, whether it is settled (a verified
pair), by which pair, the iterations, equilibrium solves and wall time spent, and per pair the reason
it stopped; the runners (:func:`~morphnet.inverse.reduced.run_reduced`,
:func:`~morphnet.inverse.full_space.run_full`) only move the pairs of a :class:`Wave` and report
verifications here.

The result (:class:`InverseResult`) is assembled from the ledger when the solve ends (:func:`assemble`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import torch
from torch import Tensor

from morphnet.inverse.options import InverseOptions, InverseStatus
from morphnet.inverse.problem import cat_specs, feasible_mask
from morphnet.inverse.target import ObjectiveSpec, Target, objective_terms
from morphnet.inverse.verify import Verification, check, verify
from morphnet.inverse.warmstart import Starts
from morphnet.morphology import morse
from morphnet.physics.equilibrium import Equilibrium, SolverOptions
from morphnet.physics.feasible import FeasibleSet
from morphnet.physics.scene import Scene

__all__ = ["InverseResult", "Ledger", "Wave", "assemble", "select_morse", "select_verification"]


def select_morse(m: morse.MorseResult, index: Tensor) -> morse.MorseResult:
    """Rows ``index`` of a labeller result."""
    return morse.MorseResult(
        **{n: getattr(m, n)[index] for n in ("count", "direction", "critical", "margin", "ambiguous")}
    )


def select_verification(ver: Verification, rows: list[int]) -> Verification:
    """Rows ``rows`` of a verification."""
    sub = torch.as_tensor(rows, dtype=torch.long)
    return Verification(
        ver.equilibrium[sub],
        ver.ok[sub],
        [ver.reasons[r] for r in rows],
        ver.local_margin[sub],
        ver.objective[sub],
        select_morse(ver.morse, sub),
        ver.branch_differs[sub],
    )


@dataclass
class Ledger:
    """Per-target state (first axis = target) and per-pair stop reasons.

    Attributes:
        targets: the targets.
        t_start: ``time.perf_counter()`` at the call.
        iterations, solves: optimiser iterations and equilibrium solves per target.
        elapsed: wall time until the target was settled.
        target_done: settled (verified) or certified infeasible.
        best_pair: the pair that settled the target (−1: none).
        pair_reason: why each pair stopped (global pair index).
        verified: global pair → ``(Verification, row)``; ``("fallback", target)`` → ``(Verification,
            row, pair)`` for a verified start that did not pass the centring test.
    """

    targets: list[Target]
    t_start: float
    iterations: Tensor
    solves: Tensor
    elapsed: Tensor
    target_done: Tensor
    best_pair: list[int]
    pair_reason: list[str] = field(default_factory=list)
    verified: dict[Any, Any] = field(default_factory=dict)

    @classmethod
    def start(cls, targets: list[Target], done: list[bool], t_start: float) -> Ledger:
        n = len(targets)
        book = cls(
            targets,
            t_start,
            torch.zeros(n, dtype=torch.long),
            torch.zeros(n, dtype=torch.long),
            torch.zeros(n, dtype=torch.float64),
            torch.tensor(done, dtype=torch.bool),
            [-1] * n,
        )
        for i in range(n):
            if done[i]:
                book.elapsed[i] = time.perf_counter() - t_start
        return book

    def settle(self, ver: Verification, rows: Tensor, pt: Tensor, gid: list[int]) -> list[int]:
        """Record verified pairs (``rows`` local to a wave, ``pt`` their targets, ``gid`` their global
        ids); a target is settled by its first verified pair. Returns the rows that failed."""
        failed = []
        for r, p in enumerate(rows.tolist()):
            tgi = int(pt[p])
            self.pair_reason[gid[p]] = ver.reasons[r]
            if bool(ver.ok[r]):
                if not bool(self.target_done[tgi]):
                    self.target_done[tgi] = True
                    self.best_pair[tgi] = gid[p]
                    self.verified[gid[p]] = (ver, r)
                    self.elapsed[tgi] = time.perf_counter() - self.t_start
            else:
                failed.append(r)
        return failed

    def presettle(
        self,
        scene: Scene,
        spec: ObjectiveSpec,
        theta0: Tensor,
        pt: Tensor,
        options: InverseOptions,
        default_eq: dict[int, Equilibrium],
        gid: list[int],
    ) -> None:
        """Check the unmoved default-rule starts (no solve): centred ones settle their target, verified
        uncentred ones are kept as ``verified[("fallback", target)]``."""
        terms_pre = objective_terms(scene.pose(theta0).tangents, spec)
        loose = feasible_mask(terms_pre, spec, 1.0)
        strict = feasible_mask(terms_pre, spec, options.centre)
        rows = [
            p for p in loose.nonzero()[:, 0].tolist() if p in default_eq and not bool(self.target_done[pt[p]])
        ]
        if not rows:
            return
        ver = check(
            Equilibrium.concatenate([default_eq[p] for p in rows]),
            [self.targets[int(pt[p])] for p in rows],
            spec.select(torch.as_tensor(rows)),
            tracked=theta0[rows],
            branch_tol=options.branch_tol,
        )
        settle = [r for r, p in enumerate(rows) if bool(ver.ok[r]) and bool(strict[p])]
        for r, p in enumerate(rows):
            if bool(ver.ok[r]) and not bool(strict[p]):
                self.verified.setdefault(("fallback", int(pt[p])), (ver, r, gid[p]))
        if settle:
            self.settle(select_verification(ver, settle), torch.as_tensor([rows[r] for r in settle]), pt, gid)

    def use_fallbacks(self) -> None:
        """Settle the open targets that have a verified (uncentred) start."""
        for i in range(len(self.targets)):
            fb = self.verified.get(("fallback", i))
            if fb is not None and not bool(self.target_done[i]):
                ver, r, p = fb
                self.target_done[i] = True
                self.best_pair[i] = p
                self.verified[p] = (ver, r)
                self.pair_reason[p] = "verified"
                self.elapsed[i] = time.perf_counter() - self.t_start


if TYPE_CHECKING:
    from morphnet.inverse.path import PathCheck

__all__ = ["InverseResult", "assemble"]


@dataclass
class Wave:
    """One wave of pairs handed to a runner (row ``p`` = the wave's ``p``-th pair); the runners move
    ``x0``, ``theta0`` and ``default_eq`` in place."""

    pt: Tensor
    """``(P,)`` the pairs' targets."""
    gid: list[int]
    """The pairs' global ids (indices into the ledger's ``pair_reason``)."""
    spec: ObjectiveSpec
    """The pairs' objective rows."""
    fs: FeasibleSet
    """The pairs' feasible sets (scaled ↔ SI actuations)."""
    x0: Tensor
    """``(P, n_u)`` scaled starts."""
    theta0: Tensor
    """``(P, N, d)`` equilibria at the starts."""
    default_eq: dict[int, Equilibrium]
    """Row → the default-rule equilibrium of an unmoved pair."""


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
        path: with a start state, the check of the straight path from it (the status, ``equilibrium`` and
            ``morse`` are then those of the path's end state).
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
    path: PathCheck | None = None

    def __len__(self) -> int:
        return len(self.targets)

    def status_name(self, index: int) -> str:
        """The :class:`InverseStatus` of target ``index`` in lower case (``success``, ``unstable``, …)."""
        return InverseStatus(int(self.status[index])).name.lower()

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
                    "status": self.status_name(i),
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


def assemble(
    scene: Scene,
    book: Ledger,
    specs: list[ObjectiveSpec],
    reasons_t: list[str | None],
    pair_target: list[int],
    pair_start: list[int],
    start_set: Starts,
    setup_time: float,
    formulation: str,
    solver_options: SolverOptions | None,
    final_u: Tensor,
) -> InverseResult:
    """The result of a call: verified targets from their settling pair; failed ones get the most
    telling pair reason, the final actuation of that pair and its default-rule equilibrium."""
    tlist, pair_reason, best_pair = book.targets, book.pair_reason, book.best_pair
    verified_rows = book.verified
    elapsed, t_start = book.elapsed, book.t_start
    n_t = len(tlist)
    u_out = torch.full((n_t, scene.actuation_dim), float("nan"), dtype=torch.float64)
    start = torch.full((n_t,), -1, dtype=torch.long)
    status = torch.zeros(n_t, dtype=torch.uint8)
    reasons: list[str] = [""] * n_t
    priority = {
        "branch differs": InverseStatus.BRANCH_DIFFERS,
        "unstable": InverseStatus.UNSTABLE,
        "not critical": InverseStatus.NOT_CRITICAL,
        "margin too small": InverseStatus.MARGIN_TOO_SMALL,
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
            code = InverseStatus.MAX_ITER if text.startswith("max iterations") else InverseStatus.NOT_CRITICAL
            if "< required" in text.split(";")[-1]:  # the last stop: critical (or count met), margin short
                code = InverseStatus.MARGIN_TOO_SMALL
            for key, c in priority.items():
                if text.startswith(key):
                    code = c
                    break
            codes.append(code)
        order = [
            InverseStatus.BRANCH_DIFFERS,
            InverseStatus.UNSTABLE,
            InverseStatus.MARGIN_TOO_SMALL,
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
            scene, u_out[idx], [tlist[i] for i in fail], cat_specs([specs[i] for i in fail]), solver_options
        )
        for r, i in enumerate(fail):
            eqs[i] = ver.equilibrium[r : r + 1]
            mr[i] = (ver.morse, r)
            obj[i], lmar[i] = ver.objective[r], ver.local_margin[r]
    equilibrium = Equilibrium.concatenate(eqs)

    def stacked(name: str) -> Tensor:
        return torch.stack([getattr(m, name)[r] for m, r in mr])

    labels = morse.MorseResult(
        count=stacked("count"),
        direction=stacked("direction"),
        critical=stacked("critical"),
        margin=stacked("margin"),
        ambiguous=stacked("ambiguous"),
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
        iterations=book.iterations,
        solves=book.solves,
        elapsed=elapsed,
        setup_time=setup_time,
        formulation=formulation,
        actuation_names=scene.actuation_names,
    )
