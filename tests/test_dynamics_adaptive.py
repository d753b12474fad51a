"""Error-controlled adaptive time steps (:attr:`SimulationOptions.adaptive`, docs/physics.md §8.3) against
references: the continuum modal solution of a tip-force step on an undamped clamped-free beam (the error
falls with the tolerance), the large-deflection elastica (Bisshopp–Drucker) as the settled state of damped
steps, and, on a damped field step through a fold of a tip-magnet rod (a fast snap, then slow settling), a
fixed-step run converged far below the errors compared (the fixed-step midpoint rule itself being held to
the continuum references in tests/test_dynamics.py): the adaptive run reaches the error of a fixed step
with fewer steps. The fused kernels take the same accepted steps as the torch path; a step that would have
to shrink below ``h_min`` fails its sample only; bad options name the field."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
import torch

from morphnet.dynamics.actuation import step
from morphnet.dynamics.simulate import Damping, Motion, MotionStatus, SimulationOptions, simulate
from morphnet.physics import fused as statics
from morphnet.physics.loads import TipForce, UniformField
from morphnet.physics.robot import Magnet, Robot
from morphnet.physics.scene import Scene
from morphnet.references.beams import cantilever_roots, cantilever_step_tip
from morphnet.tracing.paths import field

L, E, RHO = 0.05, 1.0e6, 1100.0


def rod(n: int, d: float, planar: bool = True, magnet: bool = False) -> Scene:
    robot = Robot(L, n, youngs_modulus=E, outer_diameter=d, density=RHO, planar=planar)
    if magnet:
        return Scene(robot, [Magnet(L, (0.0, 0.0, 1.8e-3), mass=1.2e-5)], [UniformField()])
    return Scene(robot, [], [TipForce()])


def omega(scene: Scene) -> float:
    r = scene.robot
    return float(cantilever_roots(1)[0]) ** 2 * math.sqrt(r.nominal_EI / (RHO * r.area * L**4))


def tip_error(mo: Motion, ref: Motion) -> float:
    return float((mo.positions[0, :, -1] - ref.positions[0, :, -1]).norm(dim=-1).max()) / L


# ------------------------------------------------------------------------------------------ references
def test_tip_force_step_error_against_the_modal_solution_falls_with_the_tolerance() -> None:
    """Undamped, from rest, one first period: the largest tip deviation from the continuum modal solution
    (in static deflections) falls with ``rtol`` towards the PRB's own discretisation error at N = 20 (4e-3:
    the fixed step of T₁/1280)."""
    sc = rod(20, 1e-3)
    w1 = omega(sc)
    period = 2 * math.pi / w1
    p = 1e-3 * sc.robot.nominal_EI / L**2
    static = p * L**3 / (3 * sc.robot.nominal_EI)
    rest = torch.zeros(1, 20, 1, dtype=torch.float64)
    errors, steps = [], []
    for rtol in (1e-2, 1e-3):
        opts = SimulationOptions(  # angles of 1e-3 rad: atol well below rtol·|θ|
            dt=period / 1000, duration=period, save_every=10, adaptive=True, rtol=rtol, atol=1e-3 * rtol
        )
        mo = simulate(sc, step([0.0, 0.0], [p, 0.0], 0.0), opts, theta0=rest)
        ref = cantilever_step_tip(mo.times.numpy(), w1, 16)
        errors.append(float(np.abs(mo.positions[0, :, -1, 0].numpy() / static - ref).max()))
        steps.append(int(mo.accepted.sum()))
        assert (mo.status == MotionStatus.OK).all()
    assert errors[0] < 0.03 and errors[1] < 0.5 * errors[0] and errors[1] < 8e-3, errors
    assert steps[0] < steps[1], steps


def test_damped_steps_settle_on_the_elastica_each_sample_at_its_own_steps() -> None:
    """α = 2 and 5 from rest, ζ = 0.7: the settled tip angle and deflection are the continuum elastica's
    (the PRB at N = 20 within 0.02° and 1e-3 L of it); the larger load takes more steps; a sample run alone
    takes the same steps and lands on the same state (the batch does not set a sample's steps)."""
    sc = rod(20, 2e-3)
    ei = sc.robot.nominal_EI
    w1 = omega(sc)
    period = 2 * math.pi / w1
    loads = torch.tensor([[2.0, 0.0], [5.0, 0.0]], dtype=torch.float64) * ei / L**2
    opts = SimulationOptions(dt=period / 40, duration=6 * period, save_every=40, adaptive=True, rtol=1e-4)
    damping = Damping.from_ratio(0.7, w1 / (2 * math.pi))
    rest = torch.zeros(2, 20, 1, dtype=torch.float64)
    mo = simulate(sc, step(torch.zeros_like(loads), loads, 0.0), opts, damping, theta0=rest)
    t_end = mo.tangents[:, -1, -1]
    angle = torch.rad2deg(torch.atan2(t_end[:, 0], t_end[:, 2]))
    deflection = mo.positions[:, -1, -1, 0] / L
    assert torch.allclose(angle, torch.tensor([44.79, 69.63], dtype=angle.dtype), atol=0.1)
    assert torch.allclose(deflection, torch.tensor([0.4935, 0.7138], dtype=angle.dtype), atol=1.5e-3)
    assert (mo.status == MotionStatus.OK).all()
    total = mo.accepted.sum(1)
    assert int(total[0]) < int(total[1]) < 6 * 40, total  # fewer than the fixed step dt of the start
    one = simulate(sc, step([0.0, 0.0], loads[1], 0.0), opts, damping, theta0=rest[1:])
    assert torch.equal(one.accepted[0], mo.accepted[1]) and torch.equal(one.rejected[0], mo.rejected[1])
    assert torch.allclose(one.theta[0], mo.theta[1], rtol=0, atol=1e-12)


def test_field_step_through_a_fold_fewer_steps_than_the_fixed_step_of_equal_error() -> None:
    """β = 1.5 turned from 160° to 200° at once (past the fold at 195.9°), ζ = 1 (the first mode critically
    damped): the tip creeps from +84° to the fold, snaps across and settles at −84°. Against a fixed step of
    T₁/1280 (its error ~1e-6 L): the adaptive run at rtol = 1e-5 has 0.8 of the tip error of the fixed
    step T₁/40 (~1.4e-4 L) with fewer steps, rejected ones included (the fixed step of its error would take
    ~1.5× as many)."""
    sc = rod(10, 2e-3, magnet=True)
    per_tesla = 1.8e-3 * L / sc.robot.nominal_EI
    w1 = omega(sc)
    period = 2 * math.pi / w1
    before, after = (
        torch.as_tensor(field(sc, 1.5 / per_tesla, math.radians(a)))[None] for a in (160.0, 200.0)
    )
    damping = Damping.from_ratio(1.0, w1 / (2 * math.pi))
    th0 = sc.solve(before).theta
    profile = step(before, after, 0.0)
    out = period / 10

    def run(k: int, **kw: object) -> Motion:
        opts = SimulationOptions(dt=out / k, duration=8 * period, save_every=k, **kw)  # type: ignore[arg-type]
        return simulate(sc, profile, opts, damping, theta0=th0)

    ref = run(128)
    fixed = run(4)
    adaptive = run(64, adaptive=True, rtol=1e-5, atol=1e-7)
    tip = ref.tangents[0, :, -1]
    turned = torch.rad2deg(torch.atan2(tip[:, 0], tip[:, 2]))
    assert float(turned[0]) > 60 and float(turned[-1]) < -60  # snapped across to the mirror state
    assert tip_error(adaptive, ref) < 0.8 * tip_error(fixed, ref)
    assert int(adaptive.accepted.sum() + adaptive.rejected.sum()) < fixed.steps
    assert tip_error(adaptive, ref) < tip_error(fixed, ref)
    assert (adaptive.status == MotionStatus.OK).all()


# ------------------------------------------------------------------------------------------ kernels
@pytest.mark.skipif(not statics.available(), reason="numba is not installed")
@pytest.mark.parametrize("planar", [True, False])
def test_fused_kernels_take_the_torch_paths_steps(planar: bool) -> None:
    """Damped field steps on a tip-magnet rod (planar and spatial kernels): the same accepted and rejected
    steps per kept time as the torch path, states equal to 1e-10 rad (Newton tolerance 1e-12)."""
    sc = rod(6, 2e-3, planar=planar, magnet=True)
    per_tesla = 1.8e-3 * L / sc.robot.nominal_EI
    w1 = omega(sc)
    period = 2 * math.pi / w1
    angles = np.radians([120.0, 170.0, 60.0])
    after = torch.as_tensor(np.stack([field(sc, 1.5 / per_tesla, a) for a in angles]))
    rest = torch.zeros(3, 6, sc.dof, dtype=torch.float64)
    runs = {}
    for backend in ("torch", "fused"):
        opts = SimulationOptions(
            dt=period / 40, duration=period, save_every=8, adaptive=True, rtol=1e-4, tol=1e-12,
            backend=backend,
        )  # fmt: skip
        runs[backend] = simulate(
            sc, step(torch.zeros_like(after), after, 0.0), opts, Damping.from_ratio(0.2, w1 / (2 * math.pi)),
            theta0=rest,
        )  # fmt: skip
    a, b = runs["torch"], runs["fused"]
    assert torch.equal(a.accepted, b.accepted) and torch.equal(a.rejected, b.rejected)
    assert float((a.theta - b.theta).abs().max()) < 1e-10
    assert int(a.rejected.sum()) > 0 and len(set(a.accepted.sum(1).tolist())) > 1


# ------------------------------------------------------------------------------------------ failures, input
@pytest.mark.parametrize("backend", ["torch", "fused"])
def test_a_step_below_h_min_fails_its_sample_only(backend: str) -> None:
    """One Newton iteration allowed: the sample at rest converges, the loaded one is halved down to
    ``h_min`` and flagged FAILED, frozen at its start; the other goes on to the end."""
    if backend == "fused" and not statics.available():
        pytest.skip("numba is not installed")
    sc = rod(10, 2e-3)
    loads = torch.tensor([[0.0, 0.0], [3.0, 0.0]], dtype=torch.float64) * sc.robot.nominal_EI / L**2
    rest = torch.zeros(2, 10, 1, dtype=torch.float64)
    opts = SimulationOptions(dt=1e-3, duration=3e-3, max_iter=1, adaptive=True, h_min=2.5e-4, backend=backend)
    mo = simulate(sc, step(torch.zeros_like(loads), loads, 0.0), opts, theta0=rest)
    assert mo.status[0].tolist() == [MotionStatus.OK] * 4
    assert int(mo.status[1, -1]) == MotionStatus.FAILED
    assert torch.equal(mo.theta[1, -1], rest[1]) and int(mo.rejected[1].sum()) == 3  # 1e-3, 5e-4, 2.5e-4
    assert torch.isfinite(mo.theta).all() and torch.isfinite(mo.energy).all()


@pytest.mark.parametrize(
    ("kw", "name"),
    [
        ({"rtol": 0.0}, "rtol"),
        ({"rtol": -1e-3}, "rtol"),
        ({"rtol": float("nan")}, "rtol"),
        ({"atol": -1.0}, "atol"),
        ({"atol": float("inf")}, "atol"),
        ({"h_min": 0.0}, "h_min"),
        ({"h_max": float("nan")}, "h_max"),
        ({"h_min": 1e-4, "h_max": 1e-5}, "h_min"),
        ({"h_min": 2e-3, "adaptive": True}, "h_min"),
        ({"adaptive": "yes"}, "adaptive"),
    ],
)
def test_bad_adaptive_options_name_the_field(kw: dict[str, object], name: str) -> None:
    with pytest.raises(ValueError, match=re.escape(name)):
        SimulationOptions(dt=1e-3, duration=1e-2, **kw)  # type: ignore[arg-type]
