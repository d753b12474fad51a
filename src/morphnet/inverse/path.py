"""Path-aware morphology control: is an inverse solution reached from a given start state?

:func:`check_path` traces the straight actuation path from the start ``(u0, θ0)`` to each returned ``u``
(:func:`morphnet.tracing.trace.trace`) and checks the state it ends on with the labeller (the acceptance test
of :func:`morphnet.inverse.verify.check`); :func:`apply_path` turns the outcome into each target's status:
verified when the path ends on the target morphology without a snap-through, ``JUMP`` (with where along
the path) when it gets there only through one, otherwise the reason of the end state.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import torch
from torch import Tensor

from morphnet.inverse.options import InverseStatus
from morphnet.inverse.result import InverseResult
from morphnet.inverse.target import ObjectiveSpec, Target
from morphnet.inverse.verify import check
from morphnet.morphology import morse
from morphnet.physics.equilibrium import Equilibrium, SolverOptions
from morphnet.physics.scene import Scene
from morphnet.tracing.paths import line
from morphnet.tracing.trace import Event, Trace, trace

__all__ = ["PathCheck", "apply_path", "check_path"]


@dataclass
class PathCheck:
    """Per-target outcome of the straight path from the start state (first axis = target).

    Attributes:
        reached: the state at the end of the path meets the target ``(T,)``.
        jumped: a snap-through happened on the way ``(T,)``.
        jump_parameter: where the first one happened, as a fraction of the path (0 at the start, 1 at
            ``u``), NaN where none ``(T,)``.
        jump_actuation: the actuation there ``(T, n_u)`` (SI; NaN where none).
        reasons: the end state's verification reason per target.
        equilibrium: the end states (polished by a direct solve at ``u``).
        morse: the labeller's result on them along each target's direction.
        objective, local_margin: ``J`` and the local margin of the end states ``(T,)``.
        trace: the traced paths.
    """

    reached: Tensor
    jumped: Tensor
    jump_parameter: Tensor
    jump_actuation: Tensor
    reasons: list[str]
    equilibrium: Equilibrium
    morse: morse.MorseResult
    objective: Tensor
    local_margin: Tensor
    trace: Trace


def check_path(
    scene: Scene,
    u0: Tensor,
    theta0: Tensor,
    u: Tensor,
    targets: list[Target],
    spec: ObjectiveSpec,
    steps: int,
    solver_options: SolverOptions | None = None,
) -> PathCheck:
    """Trace ``u0 → u[i]`` in ``steps`` steps from ``theta0`` and verify the end state of each target.

    Args:
        scene: the scene.
        u0: start actuation ``(n_u,)`` (SI); ``theta0`` its equilibrium ``(N, d)``.
        u: the actuations to reach ``(T, n_u)``.
        targets, spec: one target and objective row per actuation.
        steps: path samples after the start.
        solver_options: options of the polish solve of the end states.
    """
    paths = line(u0.reshape(1, -1).expand(u.shape[0], -1), u, steps)
    tr = trace(scene, paths, theta0=theta0)
    end = scene.solve(
        u, theta0=tr.theta[:, -1], options=replace(solver_options or SolverOptions(), method="direct")
    )
    ver = check(end, targets, spec)
    ev = tr.events
    snaps = ev.kind != int(Event.PITCHFORK)
    n = u.shape[0]
    jump_parameter = torch.full((n,), float("nan"), dtype=torch.float64)
    jump_actuation = torch.full((n, u.shape[1]), float("nan"), dtype=torch.float64)
    for e in reversed(snaps.nonzero()[:, 0].tolist()):  # events are sorted: the first one is kept
        p = int(ev.path[e])
        jump_parameter[p] = float(ev.global_parameter()[e]) / steps
        jump_actuation[p] = ev.actuation[e].to(torch.float64)
    jumped = tr.jumped.any(1) | torch.isfinite(jump_parameter)
    return PathCheck(
        ver.ok,
        jumped,
        jump_parameter,
        jump_actuation,
        ver.reasons,
        end,
        ver.morse,
        ver.objective,
        ver.local_margin,
        tr,
    )


def apply_path(result: InverseResult, path: PathCheck) -> InverseResult:
    """The result with every target's status decided by its path from the start state (infeasible targets
    stay infeasible)."""
    status = result.status.clone()
    reasons = list(result.reasons)
    for i in range(len(result)):
        if int(status[i]) == int(InverseStatus.INFEASIBLE):
            continue
        where = float(path.jump_parameter[i])
        u_text = ", ".join(
            f"{n}={v:+.4g}"
            for n, v in zip(result.actuation_names, path.jump_actuation[i].tolist(), strict=False)
        )
        if bool(path.reached[i]) and not bool(path.jumped[i]):
            status[i] = int(InverseStatus.SUCCESS)
            reasons[i] = "verified: reached from the start without a snap-through"
        elif bool(path.reached[i]):
            status[i] = int(InverseStatus.JUMP)
            reasons[i] = (
                f"reached from the start only through a snap-through at {where:.4f} of the path ({u_text})"
            )
        elif bool(path.jumped[i]):
            status[i] = int(InverseStatus.BRANCH_DIFFERS)
            reasons[i] = f"the path from the start snaps at {where:.4f} ({u_text}), ends {path.reasons[i]}"
        else:
            status[i] = int(InverseStatus.BRANCH_DIFFERS)
            reasons[i] = f"the path from the start ends on another shape ({path.reasons[i]})"
    return replace(
        result,
        status=status,
        success=status == int(InverseStatus.SUCCESS),
        reasons=reasons,
        equilibrium=path.equilibrium,
        morse=path.morse,
        objective=path.objective,
        local_margin=path.local_margin,
        path=path,
    )
