"""Independent verification of inverse solutions and the infeasibility certificate.

Verification re-solves every returned actuation from scratch with the scene's default branch rule
(``scene.solve(u)``: continuation from the rest state) and accepts it only if that equilibrium is
converged and stable and the Morse labeller, along the target direction, reports

* joint targets: every target joint critical with local margin ``min(asin|v·t_{i-1}|, asin|v·t_i|)``
  at least the target's ``margin``;
* count targets: the target count with the labeller's (global) margin at least ``margin``.

Certificate (uniform-field scenes without other loads and with a straight rest shape): at an
equilibrium ``K θ_j = J_r(θ_j)ᵀ R_jᵀ M_j`` with ``M_j = Σ_{magnets distal to j} m × B`` and
``‖J_r‖ ≤ 1``, so ``|θ_j| ≤ Σ_{distal} |m| B_max / min(K_j)``; the angle between ``t_k`` and the base
tangent is at most ``Φ_k = Σ_{j ≤ k} |θ_j|``. A sign change at joint ``i`` with margin ``m`` needs a
link ``k ≤ i`` whose angle from the plane ``v^⊥`` is at least ``m`` on the side opposite to ``t_0``, so
``Φ_i ≥ |γ − π/2| + m`` with ``γ = ∠(v, t_0)``; and, along any direction, the links on both sides of
a critical joint ``i`` are at least ``m`` from ``v^⊥`` on opposite sides, so ``|θ_i| ≥ 2m``. When either
fails for some target joint the target is infeasible within the bounds (for every equilibrium, not only
the default branch).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor

from morphnet.inverse.target import ObjectiveSpec, Target, local_margin, objective_terms
from morphnet.morphology import morse
from morphnet.physics.equilibrium import Equilibrium, SolverOptions, Status
from morphnet.physics.scene import Scene

__all__ = ["Verification", "certify_infeasible", "check", "random_targets", "verify"]


@dataclass
class Verification:
    """Per-sample outcome of :func:`verify`."""

    equilibrium: Equilibrium
    ok: Tensor  # (B,) bool
    reasons: list[str]
    local_margin: Tensor  # (B,) signed (rad); count targets: the labeller's global margin
    objective: Tensor  # (B,) J of the verified shape
    morse: morse.MorseResult
    branch_differs: Tensor  # (B,) bool (False where no tracked state was given)


def labeller_direction(targets: list[Target], t: Tensor) -> morse.MorseResult:
    """Morse descriptor of tangents ``t (B, K, 3)`` along each row's target direction."""
    b = t.shape[0]
    distal = torch.tensor([tg.direction == "distal" for tg in targets], dtype=torch.bool)
    v = torch.stack([_fixed_vector(tg, t) for tg in targets]) if b else t.new_zeros(0, 3)
    res = morse.describe(t, v)
    if bool(distal.any()):
        idx = distal.nonzero()[:, 0]
        rd = morse.describe(t[idx], "distal")
        for name in ("count", "direction", "critical", "margin", "ambiguous"):
            getattr(res, name)[idx] = getattr(rd, name)
    return res


def _fixed_vector(target: Target, t: Tensor) -> Tensor:
    if isinstance(target.direction, str):
        return torch.tensor([0.0, 0.0, 1.0], dtype=t.dtype)  # initial (distal rows are overwritten)
    v = np.asarray(target.direction, dtype=float).reshape(-1)
    if v.size == 2:
        v = np.array([v[0], 0.0, v[1]])
    return torch.as_tensor(v / np.linalg.norm(v), dtype=t.dtype)


def verify(
    scene: Scene,
    u: Tensor,
    targets: list[Target],
    spec: ObjectiveSpec,
    options: SolverOptions | None = None,
    tracked: Tensor | None = None,
    branch_tol: float = 1e-6,
) -> Verification:
    """Re-solve ``u (B, n_u)`` by the default rule and check each row's target.

    Args:
        scene: the scene.
        u: actuations (SI).
        targets: one target per row.
        spec: objective rows (roles give the joints of count targets' optimisation; only used for J).
        options: solver options of the default rule (``method`` must stay ``"continuation"``).
        tracked: the optimiser's equilibria ``(B, N, d)``, to tell "branch differs" from "not critical".
        branch_tol: largest joint difference (rad) still counted as the same equilibrium.
    """
    eq = scene.solve(u, options=options)
    return check(eq, targets, spec, tracked, branch_tol)


def _wanted_count(target: Target) -> int:
    """The desired count of a count target (``Target.__post_init__`` requires it when ``joint`` is None)."""
    assert target.count is not None, "not a count target"
    return int(target.count)


def check(
    eq: Equilibrium,
    targets: list[Target],
    spec: ObjectiveSpec,
    tracked: Tensor | None = None,
    branch_tol: float = 1e-6,
) -> Verification:
    """The acceptance test of :func:`verify` on default-rule equilibria ``eq`` that are already solved."""
    t = eq.tangents
    result = labeller_direction(targets, t)
    terms = objective_terms(t, spec)
    roles = torch.zeros_like(spec.roles)
    for r, tg in enumerate(targets):
        for j in tg.joints:
            roles[r, j - 1] = 1.0
    lm = local_margin(terms["s"], roles)
    count_rows = torch.tensor([tg.joint is None for tg in targets], dtype=torch.bool)
    lm = torch.where(count_rows, result.margin.to(lm.dtype), lm)  # count targets: the labeller's margin
    ok_shape = torch.zeros(len(targets), dtype=torch.bool)
    for r, tg in enumerate(targets):
        if tg.joint is not None:
            crit = all(bool(result.critical[r, j - 1]) for j in tg.joints)
            ok_shape[r] = crit and float(lm[r]) >= tg.margin
        else:
            ok_shape[r] = int(result.count[r]) == _wanted_count(tg) and float(result.margin[r]) >= tg.margin
    differs = torch.zeros(len(targets), dtype=torch.bool)
    if tracked is not None:
        diff = (eq.theta - tracked.to(eq.theta.dtype)).reshape(len(targets), -1).abs().amax(-1)
        differs = ~(diff <= branch_tol)
    ok = eq.converged & eq.stable & ok_shape
    reasons = []
    for r, tg in enumerate(targets):
        if bool(ok[r]):
            reasons.append("verified")
        elif not bool(eq.converged[r]) and int(eq.status[r]) != int(Status.UNSTABLE):
            reasons.append(f"verification solve failed ({Status(int(eq.status[r])).name.lower()})")
        elif not bool(eq.stable[r]) or int(eq.status[r]) == int(Status.UNSTABLE):
            reasons.append("unstable")
        elif bool(differs[r]):
            reasons.append("branch differs")
        elif tg.joint is not None:
            reasons.append("not critical" if float(lm[r]) <= 0 else "margin too small")
        else:
            reasons.append(
                "count differs" if int(result.count[r]) != _wanted_count(tg) else "margin too small"
            )
    return Verification(eq, ok, reasons, lm, terms["J"], result, differs)


def _uniform_field_only(scene: Scene) -> bool:
    from morphnet.physics.loads.field import UniformField

    loads = list(scene.loads)
    return (
        len(loads) > 0
        and all(isinstance(load, UniformField) for load in loads)
        and bool(np.all(scene.discretisation.rest_angles == 0))
    )


def turning_bound(scene: Scene, field_max: float) -> np.ndarray | None:
    """``Φ_k`` (rad) for links ``k = 0..N`` at ``|B| ≤ field_max``, or None where no bound applies."""
    if not _uniform_field_only(scene) or not math.isfinite(field_max):
        return None
    n = scene.n_joints
    moments = np.array([np.linalg.norm(m.moment) for m in scene.magnets])
    links = np.asarray(scene.magnet_links)
    k_min = scene.discretisation.stiffness.min(axis=1)  # (N,)
    theta_max = np.array([moments[links >= j].sum() * field_max / k_min[j - 1] for j in range(1, n + 1)])
    return np.concatenate([[0.0], np.cumsum(theta_max)])


def certify_infeasible(scene: Scene, target: Target, field_max: float) -> str | None:
    """A reason string when the turning bound proves the target infeasible, else None."""
    phi = turning_bound(scene, field_max)
    if phi is None:
        return None
    kink = np.diff(phi)  # |θ_j| bound: the angle between t_{j-1} and t_j, ≥ 2·margin at a critical joint j
    for j in target.joints if target.joint is not None else []:
        if j <= scene.n_joints and kink[j - 1] < 2 * target.margin:
            return (
                f"infeasible within bounds (certified: joint {j} bends at most {kink[j - 1]:.4g} rad at "
                f"|B| <= {field_max:.4g} T, a local margin of {target.margin:.4g} rad needs "
                f"{2 * target.margin:.4g})"
            )
    if isinstance(target.direction, str) and target.direction != "initial":
        return None
    if isinstance(target.direction, str):
        gamma = 0.0
    else:
        v = np.asarray(target.direction, dtype=float).reshape(-1)
        if v.size == 2:
            v = np.array([v[0], 0.0, v[1]])
        gamma = math.acos(max(-1.0, min(1.0, v[2] / np.linalg.norm(v))))
    need = abs(gamma - math.pi / 2) + target.margin
    joints = target.joints if target.joint is not None else ([scene.n_joints] if target.count else [])
    for j in joints:
        if j > scene.n_joints:
            continue
        if phi[j] < need:
            return (
                f"infeasible within bounds (certified: links 0..{j} turn at most {phi[j]:.4g} rad at "
                f"|B| <= {field_max:.4g} T, a sign change at joint {j} needs {need:.4g} rad)"
            )
    return None


def random_targets(
    scene: Scene,
    n: int,
    seed: int = 0,
    direction: str | Sequence[float] = "initial",
    margin: float = 1e-3,
    min_margin: float | None = None,
    options: SolverOptions | None = None,
) -> tuple[list[Target], np.ndarray]:
    """Random feasible joint targets: solve random admissible actuations forward (default rule), keep
    stable ones with a critical joint along ``direction`` whose local margin is at least ``min_margin``
    (default ``2 × margin``), and pick one such joint at random.

    ``direction="random"`` draws a uniform random direction per target (in the x–z plane for planar
    scenes), so that every target is a different problem; with a fixed direction there are at most N
    distinct targets (a target is a joint and a direction).

    Returns:
        the targets and the generating actuations ``(n, n_u)`` (a witness of feasibility each).
    """
    from morphnet.physics.feasible import random_actuations

    rng = np.random.default_rng(seed)
    lo, hi = scene.bounds
    need = 2.0 * margin if min_margin is None else min_margin
    targets: list[Target] = []
    witnesses: list[np.ndarray] = []
    rounds = 0
    while len(targets) < n and rounds < 50:
        rounds += 1
        u = random_actuations(lo, hi, scene.field_max, max(2 * (n - len(targets)), 16), rng)
        eq = scene.solve(u, options=options)
        if isinstance(direction, str) and direction == "random":
            if scene.planar:
                ang = rng.uniform(0, 2 * math.pi, size=len(u))
                vecs = np.stack([np.sin(ang), np.zeros_like(ang), np.cos(ang)], 1)
            else:
                vecs = rng.normal(size=(len(u), 3))
                vecs /= np.linalg.norm(vecs, axis=1, keepdims=True)
            dirs: list[Any] = [v.tolist() for v in vecs]
        else:
            dirs = [direction] * len(u)
        res = labeller_direction([Target(joint=1, direction=d, margin=margin) for d in dirs], eq.tangents)
        s = torch.einsum("bkd,bd->bk", eq.tangents, res.direction)
        if isinstance(direction, str) and direction == "distal":
            s[:, -1] = 0.0
        near = torch.asin(torch.minimum(s[:, :-1].abs(), s[:, 1:].abs()).clamp(max=1.0))
        good = res.critical & (near >= need) & (eq.converged & eq.stable)[:, None]
        for b in range(len(u)):
            joints = good[b].nonzero()[:, 0]
            if joints.numel() == 0 or len(targets) >= n:
                continue
            j = int(joints[rng.integers(joints.numel())]) + 1
            targets.append(Target(joint=j, direction=dirs[b], margin=margin, name=f"rand{len(targets)}"))
            witnesses.append(u[b])
    if len(targets) < n:
        raise RuntimeError(f"found only {len(targets)} feasible random targets")
    return targets, np.stack(witnesses)
