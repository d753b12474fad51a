"""The fused spatial dynamics kernel (:mod:`morphnet.dynamics.fused_spatial`) against the torch reference
path: its midpoint residual and Newton matrix against the torch forms (:mod:`morphnet.dynamics.inertia`,
:meth:`~morphnet.dynamics.simulate._Stepper.newton_matrix`); trajectories against ``backend="torch"``
(≤ 1e-10 rad) on ``mag3_spatial``, a rod under a tip force, ``tendon_spatial`` and an EPM with gravity, with
and without fluid drag; a start that overflows is flagged FAILED and frozen finite; batch composition
never changes a sample (bit-identical); the undamped midpoint rule keeps a small vibration's energy to the
Newton tolerance; backend selection."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from morphnet.bench.dynamics import MAGNET_MASS
from morphnet.cli.simulate import InertiaConfig, with_inertia
from morphnet.dynamics import fused_spatial
from morphnet.dynamics.actuation import Profile, RotatingField, ramp, step
from morphnet.dynamics.inertia import inertial_force
from morphnet.dynamics.simulate import Damping, Motion, MotionStatus, SimulationOptions, _Stepper, simulate
from morphnet.physics import fused as statics
from morphnet.physics.loads import DipoleField, Gravity, Tendon, TipForce
from morphnet.physics.robot import Magnet, Robot
from morphnet.physics.scene import Scene

pytestmark = pytest.mark.skipif(not statics.available(), reason="numba is not installed")

L, D, E, RHO = 0.05, 2e-3, 1e6, 1100.0
N = 6


def _robot(**kw: object) -> Robot:
    return Robot(L, N, youngs_modulus=E, outer_diameter=D, density=RHO, planar=False, **kw)  # type: ignore[arg-type]


def _shipped(name: str) -> Scene:
    return Scene.from_config(with_inertia(name, InertiaConfig())).with_robot(n_joints=N)


SCENES = {
    "mag3_spatial": _shipped("mag3_spatial"),
    "tendon_spatial": _shipped("tendon_spatial"),
    "rod_tip": Scene(_robot(), [], [TipForce()], name="rod_tip"),
    "epm_gravity": Scene(
        _robot(layout="gauss"),
        [Magnet(L, (0, 0, 7e-3), mass=1e-5)],
        [
            DipoleField(max_moment=100.0, position_bounds=((-0.15, -0.15, 0.12), (0.15, 0.15, 0.2))),
            Gravity((0, -9.81, 0)),
        ],
        name="epm_gravity",
    ),
}


def _omega1(scene: Scene) -> float:
    r = scene.robot
    return 3.516 * math.sqrt(r.nominal_EI / (r.density * r.area * r.length**4))


def _actuation(scene: Scene, b: int, seed: int = 0) -> torch.Tensor:
    """Actuations inside the scene's box (fields up to half the bound, tip forces up to α = 2)."""
    g = np.random.default_rng(seed)
    if scene.field_max is not None:
        u = g.uniform(-1, 1, (b, scene.actuation_dim))
        return torch.as_tensor(0.5 * scene.field_max * u / np.linalg.norm(u, axis=1, keepdims=True))
    if scene.name == "rod_tip":
        return torch.as_tensor(g.uniform(-1, 1, (b, 3)) * 2 * scene.robot.nominal_EI / L**2)
    lower, upper = scene.bounds
    return torch.as_tensor(lower + g.uniform(0.3, 0.7, (b, scene.actuation_dim)) * (upper - lower))


def _profile(scene: Scene, w1: float) -> Profile:
    u = _actuation(scene, 2, seed=3)
    if scene.name == "mag3_spatial":
        return RotatingField(scene, u, frequency=[0.25 * w1 / (2 * math.pi), 0.5 * w1 / (2 * math.pi)])
    if scene.name == "epm_gravity":
        lower, upper = scene.bounds
        return ramp(torch.as_tensor(0.5 * (lower + upper)), u, 0.0, 8 * 2 * math.pi / w1 / 20)
    if scene.name == "tendon_spatial":
        return ramp(torch.zeros(scene.actuation_dim, dtype=torch.float64), u, 0.0, 8 * 2 * math.pi / w1 / 20)
    return step(torch.zeros_like(u), u, 0.0)


def _fast_state(sc: Scene, h: float) -> tuple[torch.Tensor, ...]:
    """A fast state (joint rates of 20 rad/s, rotations of 0.3 rad) and an iterate near its step."""
    g = torch.Generator().manual_seed(1)
    shape = (2, sc.n_joints, 3)
    th = 0.3 * torch.randn(shape, generator=g, dtype=torch.float64)
    rate = 20.0 * torch.randn(shape, generator=g, dtype=torch.float64)
    x = th + h * rate + 1e-3 * torch.randn(shape, generator=g, dtype=torch.float64)
    return th, rate, x


@pytest.mark.parametrize("name", list(SCENES))
def test_residual_and_newton_matrix_match_the_torch_forms(name: str) -> None:
    """At a fast state, with Kelvin–Voigt damping and fluid drag: the residual, the exact Newton matrix and
    the structured solve with it."""
    sc = SCENES[name]
    assert fused_spatial.supports(sc) is None
    st = _Stepper(sc, None, SimulationOptions(), Damping(retardation=1e-3, drag=2e-3))  # type: ignore[arg-type]
    h = 2e-3
    th, rate, x = _fast_state(sc, h)
    ui = sc.internal_actuation(_actuation(sc, 2))
    rhs = np.random.default_rng(0).standard_normal((2, 3 * sc.n_joints))
    res, jac, sol, ok = fused_spatial.system_fused(sc, st.elements, st.kv.numpy(), th, rate, x, ui, h, rhs)
    mid, vel = 0.5 * (th + x), (x - th) / h
    pose = st.chain.pose(mid)
    _, grad, hess = sc.evaluate(mid, ui, order=2, pose=pose)
    ref = inertial_force(st.chain, pose, st.el, vel, 2 * (vel - rate) / h, True)
    ref = ref + grad + st.kv * vel.reshape(2, -1)
    assert np.abs(res - ref.numpy()).max() < 1e-12 * float(ref.abs().max())
    op = st.newton_matrix(pose, hess, vel, 2 * (vel - rate) / h, torch.full((2,), h, dtype=torch.float64))
    dense = op.dense().numpy()
    assert np.abs(jac - dense).max() < 1e-12 * np.abs(dense).max()
    x_torch, pd = op.solve(torch.from_numpy(rhs))
    exact = np.linalg.solve(dense, rhs[..., None])[..., 0]
    assert ok.all() and bool(pd.all())
    for got in (sol, x_torch.numpy()):
        assert np.abs(got - exact).max() < 1e-10 * np.abs(exact).max()


def _rigid_magnet() -> Scene:
    """A rod with a rigid 4 mm magnet segment (a rigid link) in a uniform field, with gravity."""
    from morphnet.physics.loads import UniformField

    return Scene(
        _robot(),
        [Magnet(0.7 * L, (0, 0, 2e-3), length=4e-3, mass=2e-4)],
        [UniformField(), Gravity((0, -9.81, 0))],
        name="rigid_magnet",
    )


@pytest.mark.parametrize("name", [*SCENES, "rigid_magnet"])
def test_newton_matrix_is_the_jacobian_of_the_step_residual(name: str) -> None:
    """The Newton matrix of both paths against central differences of twice the midpoint residual in
    ``θ_{n+1}``: magnets in a field, an EPM with gravity, tendons, tip forces, a rigid magnet segment; a fast
    state with Kelvin–Voigt damping and fluid drag. The error is measured against the terms the previous
    matrix ``4M/h² + (2/h)C + H`` left out (the configuration and gyroscopic derivatives)."""
    sc = _rigid_magnet() if name == "rigid_magnet" else SCENES[name]
    st = _Stepper(sc, None, SimulationOptions(), Damping(retardation=1e-3, drag=2e-3))  # type: ignore[arg-type]
    h = 2e-3
    th, rate, x = _fast_state(sc, h)
    u = _actuation(sc, 2) if name != "rigid_magnet" else torch.tensor([[0.01, 0.005, -0.01]] * 2)
    ui = sc.internal_actuation(u.double())
    _, jac, _, _ = fused_spatial.system_fused(sc, st.elements, st.kv.numpy(), th, rate, x, ui, h)

    def residual(xf: np.ndarray) -> np.ndarray:
        return fused_spatial.system_fused(
            sc, st.elements, st.kv.numpy(), th, rate, torch.from_numpy(xf).reshape(x.shape), ui, h
        )[0]

    n = 3 * sc.n_joints
    xf = x.reshape(2, n).numpy()
    eps = 1e-6
    fd = np.empty_like(jac)
    for k in range(n):
        e = np.zeros_like(xf)
        e[:, k] = eps
        fd[:, :, k] = (residual(xf + e) - residual(xf - e)) / eps  # 2 ∂R/∂x
    mid, vel = 0.5 * (th + x), (x - th) / h
    pose = st.chain.pose(mid)
    _, _, hess = sc.evaluate(mid, ui, order=2, pose=pose)
    op = st.newton_matrix(pose, hess, vel, 2 * (vel - rate) / h, torch.full((2,), h, dtype=torch.float64))
    dense = op.dense().numpy()
    old = _previous_matrix(st, pose, hess, h)
    left_out = np.abs(fd - old).max()
    assert left_out > 1e-3 * np.abs(fd).max()  # the terms matter at this state
    for got in (jac, dense):
        assert np.abs(got - fd).max() < 1e-6 * left_out


def _previous_matrix(st: _Stepper, pose: object, hess: object, h: float) -> np.ndarray:
    """``4M/h² + (2/h)(C_f + τK) + H`` dense: the mass, drag and Kelvin–Voigt generators on the loads'
    Hessian (without the derivatives of ``M``, ``c`` and ``C_f`` along the motion)."""
    from morphnet.dynamics.inertia import generators
    from morphnet.physics.hessian import SemiseparableHessian

    el, b = st.el, 2
    weight = 4 / h**2 * el["mass"] + 2 / h * el["drag"]
    spin = 4 / h**2 * el["transverse"] + 2 / h * el["spin_drag"]
    diag, g, f = generators(
        st.chain, pose, el, weight.expand(b, -1), spin.expand(b, -1), (4 / h**2 * el["axial"]).expand(b, -1)
    )
    inertia = SemiseparableHessian(diag, g, f).dense()
    return (inertia + hess.dense() + torch.diag_embed(2 / h * st.kv.expand(b, -1))).numpy()  # type: ignore[attr-defined]


@pytest.mark.parametrize("drag", [0.0, 2e-3])
@pytest.mark.parametrize("name", list(SCENES))
def test_fused_trajectories_equal_the_torch_path(name: str, drag: float) -> None:
    sc = SCENES[name]
    w1 = _omega1(sc)
    dt = 2 * math.pi / w1 / 20
    prof = _profile(sc, w1)
    damp = Damping.from_ratio(0.05, w1 / (2 * math.pi), drag=drag)
    runs = {
        be: simulate(
            sc, prof, SimulationOptions(dt=dt, duration=12 * dt, save_every=4, tol=1e-12, backend=be), damp
        )
        for be in ("fused", "torch")
    }  # fmt: skip
    a, b = runs["fused"], runs["torch"]
    assert float((a.theta - b.theta).abs().max()) < 1e-10
    assert float((a.rate - b.rate).abs().max()) < 1e-10 / dt
    scale = float(b.energy.abs().max())
    for f in ("kinetic", "elastic", "potential"):
        assert float((getattr(a, f) - getattr(b, f)).abs().max()) < 1e-9 * scale
    assert torch.equal(a.status, b.status) and torch.equal(a.iterations, b.iterations)
    assert torch.equal(a.actuation, b.actuation) and torch.equal(a.times, b.times)
    assert float(b.kinetic[:, -1].min()) > 0 and float(b.theta.abs().max()) > 0.05


def test_a_non_finite_start_is_flagged_failed_and_frozen() -> None:
    """A start rate of 1e200 rad/s overflows the first step's kinematics: the sample is flagged FAILED and
    stays at its (finite) start while the others go on; so does a NaN start."""
    sc = SCENES["rod_tip"]
    u = _actuation(sc, 3)
    rate = torch.zeros(3, N, 3, dtype=torch.float64)
    rate[1, 2, 0] = 1e200
    rest = torch.zeros_like(rate)
    dt = 2 * math.pi / _omega1(sc) / 20
    opts = SimulationOptions(dt=dt, duration=4 * dt)
    mo = simulate(sc, step(torch.zeros_like(u), u, 0.0), opts, theta0=rest, rate0=rate)
    assert mo.status[1, -1] == MotionStatus.FAILED and torch.equal(mo.theta[1, -1], rest[1])
    assert (mo.status[[0, 2], -1] == MotionStatus.OK).all() and bool(torch.isfinite(mo.theta).all())
    # a NaN start (which simulate refuses) given to the kernel directly: flagged, the others unchanged
    st = _Stepper(sc, step(torch.zeros_like(u), u, 0.0), opts, Damping())
    start = rest.clone()
    start[1, 0, 1] = math.nan
    still = torch.zeros_like(rest)
    out = fused_spatial.run_fused(sc, opts, st.elements, st.kv, st.actuation, start, still, None)
    assert out["status"][:, -1].tolist() == [MotionStatus.OK, MotionStatus.FAILED, MotionStatus.OK]
    assert out["done"][1, -1] == 0 and np.isnan(out["theta"][1]).any()
    assert np.array_equal(out["theta"][[0, 2], -1], mo.theta[[0, 2], -1].reshape(2, -1).numpy())


def test_batch_composition_never_changes_a_sample() -> None:
    sc = SCENES["epm_gravity"]
    w1 = _omega1(sc)
    u = _actuation(sc, 3, seed=5)
    lower, upper = sc.bounds
    start = torch.as_tensor(0.5 * (lower + upper))
    opts = SimulationOptions(dt=2 * math.pi / w1 / 20, duration=6 * 2 * math.pi / w1 / 20)
    damp = Damping.from_ratio(0.1, w1 / (2 * math.pi), drag=1e-3)

    def run(rows: list[int]) -> object:
        return simulate(sc, ramp(start, u[rows], 0.0, opts.duration), opts, damp)

    batch = run([0, 1, 2])
    for order in ([1], [2, 0]):
        part = run(order)
        for j, i in enumerate(order):
            for f in ("theta", "rate", "iterations", "status", "energy"):
                assert torch.equal(getattr(part, f)[j], getattr(batch, f)[i]), (order, f)


def test_undamped_small_vibration_keeps_its_energy() -> None:
    """Released from the static deflection of a small oblique tip force (α = 10⁻³, bending about two axes),
    undamped, 200 steps at 50 per first period: the midpoint rule conserves the quadratic energy of the
    linear regime to the Newton tolerance."""
    sc = Scene(_robot(), [], [TipForce()], name="rod_tip").with_robot(n_joints=10)
    w1 = _omega1(sc)
    p = 1e-3 * sc.robot.nominal_EI / L**2
    th0 = sc.solve([p, 0.6 * p, 0.0]).theta
    dt = 2 * math.pi / w1 / 50
    mo = simulate(
        sc, step([0.0] * 3, [0.0] * 3, 0.0), SimulationOptions(dt=dt, duration=200 * dt, backend="fused"),
        theta0=th0,
    )  # fmt: skip
    e = mo.energy[0]
    assert float(mo.kinetic[0].max()) > 0.5 * float(e[0])
    assert float((e - e[0]).abs().max() / e[0]) < 1e-8
    assert (mo.status == MotionStatus.OK).all()


def test_backend_selection() -> None:
    sc = SCENES["mag3_spatial"]
    opts = SimulationOptions()
    assert fused_spatial.selected(sc, opts) and fused_spatial.selected(sc.with_robot(n_joints=200), opts)
    assert not fused_spatial.selected(sc, SimulationOptions(dtype=torch.float32))
    assert not fused_spatial.selected(sc, SimulationOptions(backend="torch"))
    disks = Scene(_robot(), [], [Tendon(8e-4, routing="disks", disks=4)])
    assert not fused_spatial.selected(disks, opts)
    with pytest.raises(ValueError, match="disks"):
        simulate(disks, step([0.0], [0.01], 0.0), SimulationOptions(dt=1e-3, duration=1e-3, backend="fused"))


def test_torch_dense_newton_matrix_is_the_jacobian_of_the_step_residual() -> None:
    """A load whose Hessian is dense (tendons straight between disks, the torch path only): the torch path's
    dense exact matrix against central differences of its residual; a step solved with it converges."""
    sc = Scene(_robot(), [], [Tendon(8e-4, 0.3, routing="disks", disks=3, max_tension=0.1)], name="disks")
    assert fused_spatial.supports(sc) is not None
    u = torch.full((2, 1), 0.05, dtype=torch.float64)
    st = _Stepper(sc, step(u, u, 0.0), SimulationOptions(), Damping(retardation=1e-3, drag=2e-3))
    h = 2e-3
    th, rate, x = _fast_state(sc, h)
    ui = sc.internal_actuation(u)

    def residual(xx: torch.Tensor) -> torch.Tensor:
        mid, vel = 0.5 * (th + xx), (xx - th) / h
        pose = st.chain.pose(mid)
        _, grad, _ = sc.evaluate(mid, ui, order=1, pose=pose)
        acc = 2 * (vel - rate) / h
        return inertial_force(st.chain, pose, st.el, vel, acc, True) + grad + st.kv * vel.reshape(2, -1)

    n = 3 * sc.n_joints
    eps = 1e-6
    fd = torch.empty(2, n, n, dtype=torch.float64)
    for k in range(n):
        e = torch.zeros(2, n, dtype=torch.float64)
        e[:, k] = eps
        e = e.reshape(x.shape)
        fd[:, :, k] = (residual(x + e) - residual(x - e)) / eps
    mid, vel = 0.5 * (th + x), (x - th) / h
    pose = st.chain.pose(mid)
    _, _, hess = sc.evaluate(mid, ui, order=2, pose=pose)
    dense = st.newton_matrix(pose, hess, vel, 2 * (vel - rate) / h, torch.full((2,), h, dtype=torch.float64))
    old = torch.from_numpy(_previous_matrix(st, pose, hess, h))
    assert float((dense - fd).abs().max()) < 1e-6 * float((fd - old).abs().max())
    hs = torch.full((2,), h, dtype=torch.float64)
    start = (torch.zeros_like(th), 0.05 * rate, torch.zeros_like(th))  # a step from the straight rod, moving
    *_, ok, _it, _ = st.step(*start, torch.zeros(2, dtype=torch.float64), hs, torch.arange(2))
    assert bool(ok.all())


def test_matrix_kept_from_step_to_step_reaches_the_full_newton_steps() -> None:
    """The chord iterations with each sample's matrix kept from step to step (the default ``refresh``) end at
    the steps of full Newton (a new matrix every iteration, ``refresh = 1``) to the Newton tolerance."""
    sc = SCENES[next(iter(SCENES))]
    w1 = _omega1(sc)
    dt = 2 * math.pi / w1 / 20
    prof = _profile(sc, w1)
    runs = {
        r: simulate(
            sc, prof, SimulationOptions(dt=dt, duration=12 * dt, tol=1e-12, refresh=r, backend="fused")
        )
        for r in (1, 4)
    }
    full, kept = runs[1], runs[4]
    assert int(kept.status.max()) == 0 and int(full.status.max()) == 0
    assert float((kept.theta - full.theta).abs().max()) < 1e-9
    assert float(full.theta.abs().max()) > 0.05


def test_full_newton_takes_two_to_three_iterations_per_step_within_the_tolerance() -> None:
    """The dynamics bench's field steps (half the bound, in the x–z plane) from rest on ``mag3_spatial``
    (N = 20, Ø1×2 mm magnets), damped (ζ₁ = 0.2), 40 steps per first-mode period: full Newton on the exact
    matrix (``refresh = 1``) takes 2–3 iterations per step, its stop in the quadratic regime
    (:data:`~morphnet.dynamics.fused.QUADRATIC_RHO`) included, and each step's error below ``tol`` keeps the
    motion within ``40·tol`` of the one converged to 1e-13 rad."""
    shipped = Scene.from_config("mag3_spatial")
    robot = replace(shipped.robot, density=RHO, n_joints=20)
    magnets = [replace(m, mass=MAGNET_MASS) for m in shipped.magnets]
    sc = Scene(robot, magnets, shipped.loads, name="mag3_spatial")
    w1 = _omega1(sc)
    dt = 2 * math.pi / w1 / 40
    angle = 1.0 + math.pi * (3 - math.sqrt(5)) * torch.arange(4, dtype=torch.float64)  # golden-angle steps
    u = 0.5 * sc.field_max * torch.stack((angle.sin(), torch.zeros_like(angle), angle.cos()), 1)
    rest = torch.zeros(4, sc.n_joints, 3, dtype=torch.float64)

    def run(tol: float) -> Motion:
        opts = SimulationOptions(dt=dt, duration=40 * dt, tol=tol, refresh=1, backend="fused")
        damping = Damping.from_ratio(0.2, w1 / (2 * math.pi))
        return simulate(sc, step(torch.zeros_like(u), u, 0.0), opts, damping, theta0=rest)

    newton, converged = run(1e-9), run(1e-13)
    assert int(newton.status.max()) == 0
    assert 2.0 <= float(newton.iterations[:, 1:].double().mean()) <= 3.0
    assert float((newton.theta - converged.theta).abs().max()) < 40 * 1e-9
    assert float(newton.theta.abs().max()) > 0.2
