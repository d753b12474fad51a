"""Targets resolved against a scene: objective rows, admissible sets, the feasibility test."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import fields
from typing import Any

import numpy as np
import torch
from torch import Tensor

from morphnet.inverse.target import ObjectiveSpec, Target, local_margin
from morphnet.physics.feasible import FeasibleSet
from morphnet.physics.scene import Scene

__all__ = [
    "as_targets",
    "cat_sets",
    "cat_specs",
    "count_roles",
    "direction_vector",
    "feasible_mask",
    "global_margin",
    "shortfall",
    "spec_rows",
    "target_bounds",
]


def as_targets(targets: Any) -> list[Target]:
    if isinstance(targets, Target | Mapping):
        targets = [targets]
    out = []
    for t in targets:
        out.append(t if isinstance(t, Target) else Target.from_mapping(t))
    return out


def direction_vector(scene: Scene, target: Target) -> Tensor:
    if isinstance(target.direction, str):
        return torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    v = np.asarray(target.direction, dtype=float).reshape(-1)
    if v.size == 2:
        if not scene.planar:
            raise ValueError(f"target {target.describe()}: a 2-vector direction needs a planar scene")
        v = np.array([v[0], 0.0, v[1]])
    return torch.as_tensor(v / np.linalg.norm(v), dtype=torch.float64)


def target_bounds(scene: Scene, target: Target) -> tuple[np.ndarray, np.ndarray, float]:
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


def spec_rows(scene: Scene, targets: list[Target]) -> list[ObjectiveSpec]:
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
                v=direction_vector(scene, tg)[None],
                distal=torch.tensor([tg.direction == "distal"]),
                roles=roles,
                alpha=torch.tensor([float(tg.alpha)], dtype=torch.float64),
                epsilon=torch.tensor([float(tg.epsilon)], dtype=torch.float64),
                margin=torch.tensor([float(tg.margin)], dtype=torch.float64),
                count=torch.tensor([-1 if tg.count is None else int(tg.count)]),
            )
        )
    return rows


def cat_specs(rows: list[ObjectiveSpec]) -> ObjectiveSpec:
    cat: dict[str, Any] = {
        f.name: torch.cat([getattr(r, f.name) for r in rows])
        for f in fields(ObjectiveSpec)
        if f.name != "extra"
    }
    return ObjectiveSpec(**cat)


def cat_sets(sets: list[FeasibleSet]) -> FeasibleSet:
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
    ok_count = (cnt == spec.count) & (global_margin(s, spec) >= spec.margin * (1 + 1e-9))
    return torch.where(joint_rows, ok_joint, ok_count)


def global_margin(s: Tensor, spec: ObjectiveSpec) -> Tensor:
    """The labeller's margin ``min_k asin|v·t_k|`` ``(P,)`` of projections ``s (P, K)`` (the tip link
    left out where the direction is ⟂ the tip)."""
    big = torch.full_like(s, 2.0)
    s_abs = torch.where(spec.distal[:, None] & (torch.arange(s.shape[1]) == s.shape[1] - 1), big, s.abs())
    return torch.asin(s_abs.amin(-1).clamp(max=1.0))


def shortfall(terms: dict[str, Tensor], spec: ObjectiveSpec) -> list[str]:
    """Why each tracked shape misses its target, in words (``""`` where it meets joints and margin):
    joint rows name the target joints without a sign change or the local margin against the required
    one; count rows the count reached or the global margin."""
    s = terms["s"]
    lm = local_margin(s, spec.roles)
    cnt = ((s[:, :-1] * s[:, 1:]) < 0).sum(-1)
    gm = global_margin(s, spec)
    out = []
    for r in range(s.shape[0]):
        need = float(spec.margin[r])
        if int(spec.count[r]) < 0:
            joints = (spec.roles[r] > 0).nonzero()[:, 0]
            flat = [int(j) + 1 for j in joints if float(s[r, j] * s[r, j + 1]) >= 0]
            if flat:
                out.append(f"joint {', '.join(map(str, flat))} not critical")
            elif float(lm[r]) < need * (1 + 1e-9):
                out.append(f"critical with local margin {float(lm[r]):.4g} rad < required {need:.4g}")
            else:
                out.append("")
        elif int(cnt[r]) != int(spec.count[r]):
            out.append(f"count {int(cnt[r])}, not {int(spec.count[r])}")
        elif float(gm[r]) < need * (1 + 1e-9):
            out.append(f"count {int(cnt[r])} with margin {float(gm[r]):.4g} rad < required {need:.4g}")
        else:
            out.append("")
    return out


def count_roles(terms: dict[str, Tensor], spec: ObjectiveSpec) -> Tensor:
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
