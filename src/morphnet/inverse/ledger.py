"""Per-target bookkeeping of one :func:`morphnet.inverse.solve` call, shared by the runners.

A *pair* is one (target, start). The ledger records, per target, whether it is settled (a verified
pair), by which pair, the iterations, equilibrium solves and wall time spent, and per pair the reason
it stopped; the runners (:mod:`~morphnet.inverse.run_reduced`, :mod:`~morphnet.inverse.run_full`) only
move pairs and report verifications here.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import Tensor

from morphnet.inverse.options import InverseOptions
from morphnet.inverse.problem import feasible_mask
from morphnet.inverse.target import ObjectiveSpec, Target, objective_terms
from morphnet.inverse.verify import Verification, check
from morphnet.morphology import morse
from morphnet.physics.equilibrium import Equilibrium
from morphnet.physics.scene import Scene

__all__ = ["Ledger", "select_morse", "select_verification"]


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
