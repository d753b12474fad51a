"""The fused planar dynamics kernel (:mod:`morphnet.dynamics.fused`) against the torch reference path: its
inertial force and mass matrix against :mod:`morphnet.dynamics.inertia` on every shipped planar scene and on
variants (tendons, a rigid segment, gravity, an EPM with gravity); its Newton matrix against central
differences of its residual; trajectories against ``backend="torch"`` (≤ 1e-10 rad) under a step, a
rotating field, an EPM path and a tendon ramp; 2–3 Newton iterations per step on a fast motion; backend
selection and the fallback without numba."""

from __future__ import annotations

import math
import warnings
from typing import Any

import numpy as np
import pytest
import torch

from morphnet.cli.simulate import InertiaConfig, with_inertia
from morphnet.dynamics import fused
from morphnet.dynamics.actuation import Profile, RotatingField, ramp, step
from morphnet.dynamics.inertia import generators, inertial_force
from morphnet.dynamics.simulate import Damping, SimulationOptions, _Stepper, simulate
from morphnet.physics import fused as statics
from morphnet.physics.config import list_scenes
from morphnet.physics.hessian import SemiseparableHessian
from morphnet.physics.loads import DipoleField, Gravity, Tendon, TipForce, UniformField
from morphnet.physics.robot import Magnet, Robot
from morphnet.physics.scene import Scene

pytestmark = pytest.mark.skipif(not statics.available(), reason="numba is not installed")

L, D, E, RHO = 0.05, 2e-3, 1e6, 1100.0
PLANAR = [name for name in list_scenes() if Scene.from_config(name).planar]


def _variants() -> dict[str, Scene]:
    def robot(**kw: Any) -> Robot:
        return Robot(L, 10, youngs_modulus=E, outer_diameter=D, density=RHO, planar=True, **kw)

    m = 1.8e-3
    magnets = [Magnet(L / 3, (0, 0, m), mass=1e-5), Magnet(2 * L / 3, (0, 0, -m), length=4e-3, mass=1e-5)]
    tendons = [Tendon(8e-4, psi=0.0, max_tension=0.05), Tendon(8e-4, psi=np.pi, s_end=0.03, max_tension=0.05)]
    return {
        "tendons_tip": Scene(robot(), [], [*tendons, TipForce(0.005)], name="tendons_tip"),
        "rigid_gravity": Scene(
            robot(), [*magnets, Magnet(L, (m, 0, 0), mass=1e-5)],
            [UniformField(0.05), Gravity((-9.81, 0, 0))],
            name="rigid_gravity",
        ),
        "epm_gravity": Scene(
            robot(layout="gauss"),
            [Magnet(L, (0, 0, 7e-3), mass=1e-5)],
            [DipoleField(max_moment=100.0, position_bounds=((-0.15, 0.12), (0.15, 0.2))), Gravity()],
            name="epm_gravity",
        ),
    }  # fmt: skip


VARIANTS = _variants()


def _scene(name: str, n: int = 10) -> Scene:
    if name in VARIANTS:
        return VARIANTS[name]
    return Scene.from_config(with_inertia(name, InertiaConfig())).with_robot(n_joints=n)


def _omega1(scene: Scene) -> float:
    r = scene.robot
    return 3.516 * math.sqrt(r.nominal_EI / (r.density * r.area * r.length**4))


def _actuation(scene: Scene, b: int, seed: int = 0) -> torch.Tensor:
    """Actuations inside the scene's box (fields up to half the bound)."""
    g = np.random.default_rng(seed)
    lower, upper = scene.bounds
    if scene.field_max is not None:
        u = g.uniform(-1, 1, (b, scene.actuation_dim))
        return torch.as_tensor(0.5 * scene.field_max * u / np.linalg.norm(u, axis=1, keepdims=True))
    return torch.as_tensor(lower + g.uniform(0.3, 0.7, (b, scene.actuation_dim)) * (upper - lower))


@pytest.mark.parametrize("name", PLANAR + list(VARIANTS))
def test_inertial_force_and_mass_matrix_match_the_torch_forms(name: str) -> None:
    sc = _scene(name)
    st = _Stepper(sc, None, SimulationOptions(), Damping(retardation=1e-3, drag=2e-3))  # type: ignore[arg-type]
    g = torch.Generator().manual_seed(1)
    shape = (3, sc.n_joints, 1)
    th = 0.4 * torch.randn(shape, generator=g, dtype=torch.float64)
    rate, acc = (s * torch.randn(shape, generator=g, dtype=torch.float64) for s in (30.0, 3e3))
    force, mass = fused.inertia_fused(sc, st.elements, th, rate, acc)
    pose = st.chain.pose(th)
    ref = inertial_force(st.chain, pose, st.el, rate, acc, True)
    assert np.allclose(force, ref.numpy(), rtol=1e-12, atol=1e-12 * float(ref.abs().max()))
    ones = torch.ones(3, 1, dtype=torch.float64)
    el = st.el
    diag, left, right = generators(
        st.chain, pose, el, ones * el["mass"], ones * el["transverse"], ones * el["axial"]
    )
    dense = SemiseparableHessian(diag, left, right).dense().numpy()
    assert np.allclose(mass, dense, rtol=0, atol=1e-12 * np.abs(dense).max())


@pytest.mark.parametrize("name", ["mag3_planar", "epm_planar", "tendons_tip"])
def test_newton_matrix_is_the_derivative_of_the_residual(name: str) -> None:
    """``4M/h² + (2/h)(C + ∂c/∂θ̇) + H + ∂(Mθ̈ + c + C_f θ̇)/∂θ`` against central differences of ``2R``, at a
    fast state (joint rates of 30 rad/s, where the gyroscopic terms are of the order of the mass terms)."""
    sc = _scene(name, 8)
    st = _Stepper(sc, None, SimulationOptions(), Damping(retardation=2e-3, drag=2e-3))  # type: ignore[arg-type]
    g = torch.Generator().manual_seed(0)
    shape = (2, sc.n_joints, 1)
    th = 0.3 * torch.randn(shape, generator=g, dtype=torch.float64)
    rate = 30.0 * torch.randn(shape, generator=g, dtype=torch.float64)
    h = 2e-3
    x = th + h * rate + 1e-3 * torch.randn(shape, generator=g, dtype=torch.float64)
    ui = sc.internal_actuation(_actuation(sc, 2))
    kv = st.kv.numpy()
    _, jac = fused.system_fused(sc, st.elements, kv, th, rate, x, ui, h)
    fd = np.zeros_like(jac)
    eps = 1e-6
    for j in range(sc.n_joints):
        dx = torch.zeros_like(x)
        dx[:, j] = eps
        hi = fused.system_fused(sc, st.elements, kv, th, rate, x + dx, ui, h)[0]
        lo = fused.system_fused(sc, st.elements, kv, th, rate, x - dx, ui, h)[0]
        fd[:, :, j] = (hi - lo) / eps
    assert np.abs(jac - fd).max() < 1e-7 * np.abs(jac).max()
    # the gyroscopic and configuration terms make it far from symmetric
    assert np.abs(np.triu(jac - jac.transpose(0, 2, 1), 1)).max() > 1e-3 * np.abs(jac).max()
    if statics.dense_form(sc):
        return
    # the O(N) elimination of the structured form against a dense solve, and its pivots against LU's
    rhs = np.random.default_rng(1).standard_normal((2, sc.n_joints))
    solved, pivots = fused.structured_solve_fused(sc, st.elements, kv, th, rate, x, ui, h, rhs)
    assert np.abs(solved - np.linalg.solve(jac, rhs[..., None])[..., 0]).max() < 1e-12 * np.abs(solved).max()
    lu = jac.copy()
    for c in range(sc.n_joints):  # Gaussian elimination without pivoting
        lu[:, c + 1 :, :] -= lu[:, c + 1 :, c : c + 1] / lu[:, c : c + 1, c : c + 1] * lu[:, c : c + 1, :]
    assert np.allclose(pivots, np.diagonal(lu, axis1=1, axis2=2), rtol=1e-9)


def _profile(sc: Scene, kind: str, w1: float) -> Profile:
    u = _actuation(sc, 2, seed=3)
    if kind == "step":
        return step(torch.zeros_like(u), u, 0.0)
    if kind == "rotate":
        return RotatingField(sc, u, frequency=[0.25 * w1 / (2 * math.pi), 0.5 * w1 / (2 * math.pi)])
    lower, upper = sc.bounds
    start = torch.as_tensor(0.5 * (lower + upper) if kind == "epm" else np.zeros(sc.actuation_dim))
    return ramp(start, u, 0.0, 8 * 2 * math.pi / w1 / 20)


@pytest.mark.parametrize(
    ("name", "kind"),
    [
        ("mag3_planar", "step"),
        ("mag3_planar_gravity", "rotate"),
        ("tip_magnet_planar", "rotate"),
        ("epm_planar", "epm"),
        ("epm_gravity", "epm"),
        ("tendons_tip", "ramp"),
        ("rigid_gravity", "step"),
    ],
)
def test_fused_trajectories_equal_the_torch_path(name: str, kind: str) -> None:
    sc = _scene(name)
    w1 = _omega1(sc)
    dt = 2 * math.pi / w1 / 20
    prof = _profile(sc, kind, w1)
    damp = Damping.from_ratio(0.05, w1 / (2 * math.pi), drag=1e-3)
    runs = {
        be: simulate(
            sc, prof, SimulationOptions(dt=dt, duration=16 * dt, save_every=4, tol=1e-12, backend=be), damp
        )
        for be in ("fused", "torch")
    }  # fmt: skip
    a, b = runs["fused"], runs["torch"]
    assert float((a.theta - b.theta).abs().max()) < 1e-10
    assert float((a.rate - b.rate).abs().max()) < 1e-10 / dt  # θ̇_{n+1} = 2(θ_{n+1} − θ_n)/h − θ̇_n
    scale = float(b.energy.abs().max())
    for f in ("kinetic", "elastic", "potential"):
        assert float((getattr(a, f) - getattr(b, f)).abs().max()) < 1e-9 * scale
    assert torch.equal(a.status, b.status) and torch.equal(a.counts["initial"], b.counts["initial"])
    assert torch.equal(a.actuation, b.actuation) and torch.equal(a.times, b.times)
    assert float(b.kinetic[:, -1].min()) > 0


def test_a_fast_rotating_field_takes_two_to_three_newton_iterations_per_step() -> None:
    """mag3_planar in a field of 60 mT turning at 2 and 4 first-mode frequencies, lightly damped, 80 steps per
    turn of the faster field: full Newton on the exact matrix takes 2–3 iterations per step, and so, on
    average, does the default chord iteration (the matrix of the first iteration kept); the torch path's
    matrix (no derivatives of M and c) takes more than one iteration more."""
    sc = _scene("mag3_planar", 20)
    w1 = _omega1(sc)
    f = w1 / (2 * math.pi)
    prof = RotatingField(sc, [0.0, 0.06], frequency=[2 * f, 4 * f])
    dt = 1 / (4 * f) / 80

    def run(**kw: object) -> torch.Tensor:
        opts = SimulationOptions(dt=dt, duration=80 * dt, **kw)  # type: ignore[arg-type]
        mo = simulate(sc, prof, opts, Damping.from_ratio(0.05, f))
        assert float(mo.rate.abs().max()) > 20  # rad/s
        return mo.iterations[:, 1:].double()

    newton = run(backend="fused", refresh=1)
    assert 2.0 <= float(newton.mean()) <= 3.0 and int(newton.max()) <= 3
    chord = run(backend="fused")
    assert float(chord.mean()) <= 3.0
    assert float(run(backend="torch").mean()) > float(chord.mean()) + 1


def test_backend_selection_and_bad_backend() -> None:
    with pytest.raises(ValueError, match="backend"):
        SimulationOptions(backend="gpu")
    spatial = Scene.from_config(with_inertia("mag3_spatial", InertiaConfig())).with_robot(n_joints=4)
    with pytest.raises(ValueError, match="spatial scene"):  # tests/test_dynamics_fused_spatial.py has its own
        fused.selected(spatial, SimulationOptions(backend="fused"))
    planar = _scene("mag3_planar")
    opts = SimulationOptions()
    assert fused.selected(planar, opts) and not fused.selected(spatial, opts)
    assert not fused.selected(planar, SimulationOptions(dtype=torch.float32))
    assert fused.selected(planar.with_robot(n_joints=4 * fused.JOINTS_MAX), opts)  # O(N): any size
    epm = _scene("epm_planar")
    assert fused.selected(epm, opts)
    assert not fused.selected(epm.with_robot(n_joints=fused.JOINTS_MAX + 1), opts)


def test_missing_numba_falls_back_with_one_warning(monkeypatch: pytest.MonkeyPatch) -> None:
    sc = _scene("mag3_planar", 6)
    prof = step([0.0, 0.0], [0.02, 0.02], 0.0)
    monkeypatch.setattr(statics, "_numba", None)
    monkeypatch.setitem(statics._WARNED, "numba", False)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        mo = simulate(sc, prof, SimulationOptions(dt=1e-3, duration=4e-3))
        ref = simulate(sc, prof, SimulationOptions(dt=1e-3, duration=4e-3, backend="torch"))
    assert len(caught) == 1 and "numba" in str(caught[0].message)
    assert torch.equal(mo.theta, ref.theta)
