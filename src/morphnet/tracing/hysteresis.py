"""Hysteresis: where the morphology depends on the actuation's history.

* :func:`hysteresis_map`: over an actuation grid ``(n_y, n_x, n_u)`` every row is swept up and down with
  :func:`morphnet.tracing.trace.trace` (a closed row, e.g. the field angle from −180° to 180° at fixed |B|, is
  swept ``turns`` times each way so that the last pass is on the periodic cycle). Where the states of
  the last up and down passes differ the robot is multistable; where their Morse classes differ two
  stable morphology classes coexist (the hysteresis region). The folds met by the sweeps are the
  region's boundary.
* :func:`hysteresis_flags`: per actuation sample, whether another stable class than the default rule's
  exists on a swept path through it: the field rotated one turn up and then one turn down about the
  sample (field scenes), or the straight paths from the lower and the upper corner of the actuation box
  (other scenes; infinite bounds keep the sample's value).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch import Tensor

from morphnet.tracing.paths import line, rotated, sweep_rows
from morphnet.tracing.trace import Event, Trace, TraceOptions, trace

if TYPE_CHECKING:
    from morphnet.physics.scene import Scene

__all__ = ["HysteresisMap", "hysteresis_flags", "hysteresis_map"]


@dataclass
class HysteresisMap:
    """Up and down sweeps over a grid ``(n_y, n_x)`` of actuations.

    Attributes:
        actuation: the grid ``(n_y, n_x, n_u)`` (SI).
        theta_up, theta_down: states of the last up and down passes ``(n_y, n_x, N, d)``.
        counts_up, counts_down: Morse counts per strategy ``(n_y, n_x)``.
        multistable: the two states differ (by more than ``branch_tol`` rad at some joint) ``(n_y, n_x)``.
        coexist: per strategy, the two classes differ ``(n_y, n_x)``: the hysteresis region.
        folds: every snap-through of the last up and down passes as ``(row, column, direction)``: the
            fractional grid column where it happened and ``+1`` (up) or ``−1`` (down) ``(E, 3)``.
        closed: the rows are closed loops (swept ``turns`` times each way).
        trace: the traces of the rows.
    """

    actuation: Tensor
    theta_up: Tensor
    theta_down: Tensor
    counts_up: dict[str, Tensor]
    counts_down: dict[str, Tensor]
    multistable: Tensor
    coexist: dict[str, Tensor]
    folds: Tensor
    closed: bool
    trace: Trace


def hysteresis_map(
    scene: Scene,
    grid: Tensor | np.ndarray,
    strategies: Sequence[str] = ("initial",),
    *,
    turns: int = 2,
    branch_tol: float = 1e-6,
    options: TraceOptions | None = None,
    **overrides: Any,
) -> HysteresisMap:
    """Sweep every row of ``grid (n_y, n_x, n_u)`` up and down and compare the passes.

    Args:
        scene: the scene.
        grid: actuations (SI); rows are the sweeps (e.g. the field angle at fixed |B|).
        strategies: Morse strategies whose classes are compared.
        turns: passes each way of a closed row (the first settles onto the periodic cycle).
        branch_tol: largest joint difference (rad) of one equilibrium.
        options, overrides: :class:`~morphnet.tracing.trace.TraceOptions`.
    """
    paths, up_end, closed = sweep_rows(grid, turns)
    n_x = int(np.shape(grid)[1])
    tr = trace(scene, paths, options=options, **overrides)
    up = slice(up_end - (n_x - 1), up_end + 1)
    theta_up = tr.theta[:, up]
    theta_down = tr.theta[:, -n_x:].flip(1)
    counts_up: dict[str, Tensor] = {}
    counts_down: dict[str, Tensor] = {}
    coexist: dict[str, Tensor] = {}
    for s in strategies:
        counts = tr.labels(s).count
        counts_up[s] = counts[:, up]
        counts_down[s] = counts[:, -n_x:].flip(1)
        coexist[s] = counts_up[s] != counts_down[s]
    diff = (theta_up - theta_down).abs().amax((-1, -2))
    ev = tr.events
    p = ev.global_parameter()
    up0, t_total = up_end - (n_x - 1), paths.shape[1] - 1
    on_up = (p > up0) & (p <= up_end)
    on_down = p > t_total - (n_x - 1)
    column = torch.where(on_up, p - up0, t_total - p)
    direction = torch.where(on_up, torch.ones_like(p), -torch.ones_like(p))
    folds = torch.stack([ev.path.to(p.dtype), column, direction], -1)
    keep = (ev.kind != int(Event.PITCHFORK)) & (on_up | on_down)
    return HysteresisMap(
        actuation=torch.as_tensor(np.asarray(grid, dtype=float)),
        theta_up=theta_up,
        theta_down=theta_down,
        counts_up=counts_up,
        counts_down=counts_down,
        multistable=diff > branch_tol,
        coexist=coexist,
        folds=folds[keep],
        closed=closed,
        trace=tr,
    )


def hysteresis_flags(
    scene: Scene,
    u: Tensor | np.ndarray,
    strategies: Sequence[str] = ("initial",),
    *,
    steps: int = 72,
    labels: Mapping[str, Any] | None = None,
    options: TraceOptions | None = None,
    **overrides: Any,
) -> dict[str, Tensor]:
    """Whether each actuation ``u (B, n_u)`` lies in a hysteresis region: a swept path through it ends on
    another stable class than the default rule's (per strategy, ``(B,)`` bool).

    Field scenes: the field is rotated one turn up and then one turn down about each sample in ``steps``
    steps per turn, starting from the default-rule equilibrium. Other scenes: straight paths of ``steps``
    steps from the lower and from the upper corner of the actuation box (each from its default-rule
    equilibrium) to the sample. ``labels``: keyword arguments of :func:`morphnet.morphology.morse.describe`.
    """
    ut = torch.as_tensor(np.asarray(u, dtype=float) if not isinstance(u, Tensor) else u).to(torch.float64)
    ut = ut.reshape(-1, scene.actuation_dim)
    if "UniformField" in scene.actuation_slices():
        angles = torch.linspace(0.0, 2 * np.pi, int(steps) + 1, dtype=torch.float64)
        paths = rotated(scene, ut, torch.cat([angles, angles.flip(0)[1:]]))
        tr = trace(scene, paths, options=options, **overrides)
        ends = [0, int(steps), 2 * int(steps)]
        reference, others = tr, [(tr, ends[1]), (tr, ends[2])]
    else:
        lower, upper = (torch.as_tensor(b, dtype=torch.float64) for b in scene.bounds)
        low = torch.where(torch.isfinite(lower), lower, ut)
        high = torch.where(torch.isfinite(upper), upper, ut)
        tr_up = trace(scene, line(low, ut, steps), options=options, **overrides)
        tr_down = trace(scene, line(high, ut, steps), options=options, **overrides)
        reference = trace(scene, ut[:, None, :], options=options, **overrides)
        ends = [0]
        others = [(tr_up, -1), (tr_down, -1)]
    kw = dict(labels or {})
    flags: dict[str, Tensor] = {}
    for s in strategies:
        base = reference.labels(s, **kw).count[:, ends[0]]
        flag = torch.zeros_like(base, dtype=torch.bool)
        for tr_k, k in others:
            flag |= tr_k.labels(s, **kw).count[:, k] != base
        flags[s] = flag
    return flags
