"""The spatial fused (numba) solver against the torch reference path on every spatial shipped scene and on
variants covering each spatial load it takes (uniform field, tip force, gravity, parallel tendons, EPM), the
Gauss layout, a rigid segment and a pre-curvature with torsion: the kernel's energy, gradient and Hessian
at random states against ``Scene.evaluate``; equilibria (≤ 1e-10 rad), status, iterations and λ_min
against ``backend="torch"``; batch-composition invariance; non-finite states FAILED; backend selection."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from morphnet.bench.solver import random_fields
from morphnet.physics import fused_spatial
from morphnet.physics.config import list_scenes
from morphnet.physics.equilibrium import Status, solve
from morphnet.physics.loads import DipoleField, Gravity, Tendon, TipForce, UniformField
from morphnet.physics.robot import Magnet, Robot
from morphnet.physics.scene import Scene

pytestmark = pytest.mark.skipif(not fused_spatial.available(), reason="numba is not installed")

L, D, E = 0.05, 2e-3, 1e6
SPATIAL = [name for name in list_scenes() if not Scene.from_config(name).planar]


def _robot(**kw: object) -> Robot:
    return Robot(length=L, n_joints=10, youngs_modulus=E, outer_diameter=D, planar=False, **kw)  # type: ignore[arg-type]


def _variants() -> dict[str, Scene]:
    """Spatial scenes beyond the shipped ones: a tip force on a pre-curved, twisted robot in the Gauss
    layout; magnets (one a rigid segment) in a field with gravity; tendons on two sides plus a tip force;
    an EPM (point dipole: force and torque, the coupled Hessian terms) with gravity across the plane."""
    m = 1.8e-3
    magnets = [
        Magnet(L / 3, (0, m, 0), mass=1e-5),
        Magnet(2 * L / 3, (m, 0, 0), length=4e-3, mass=1e-5),
        Magnet(L, (0, 0, m), mass=1e-5),
    ]
    tendons = [Tendon(8e-4, psi=0.3, max_tension=0.05), Tendon(8e-4, psi=2.5, s_end=0.03, max_tension=0.05)]
    return {
        "tip_precurved_gauss": Scene(
            _robot(layout="gauss", precurvature=(5.0, 10.0, 3.0)), [], [TipForce(0.02)], name="tip_precurved"
        ),
        "rigid_gravity": Scene(
            _robot(density=1100.0),
            magnets,
            [UniformField(0.05), Gravity((-9.81, 2.0, 0))],
            name="rigid_gravity",
        ),
        "tendons_tip": Scene(_robot(), [], [*tendons, TipForce(0.005)], name="tendons_tip"),
        "epm_gravity": Scene(
            _robot(layout="gauss", density=1100.0),
            [Magnet(L, (0, 0, 7e-3), mass=1e-5)],
            [
                DipoleField(max_moment=100.0, position_bounds=((-0.15, -0.15, 0.12), (0.15, 0.15, 0.2))),
                Gravity((0, -9.81, 0)),
            ],
            name="epm_gravity",
        ),
    }


VARIANTS = _variants()


def _scene(name: str) -> Scene:
    return VARIANTS[name] if name in VARIANTS else Scene.from_config(name)


def _actuation(scene: Scene, n: int, seed: int = 0) -> np.ndarray:
    return random_fields(scene, n, np.random.default_rng(seed))


@pytest.mark.parametrize("name", SPATIAL + list(VARIANTS))
def test_numpy_load_levels_match_the_torch_levels(name: str) -> None:
    """The kernel's load levels come from numpy arrays: the same as the scene's torch levels."""
    scene = _scene(name)
    u = scene.check_actuation(_actuation(scene, 32, seed=3))
    for fixed in (False, True):
        level = scene.intensity(u.numpy(), fixed=fixed)
        assert isinstance(level, np.ndarray)
        np.testing.assert_allclose(level, scene.intensity(u, fixed=fixed).numpy(), rtol=1e-15, atol=0)


@pytest.mark.parametrize("name", SPATIAL + list(VARIANTS))
def test_kernel_derivatives_match_the_torch_forms(name: str) -> None:
    scene = _scene(name)
    assert fused_spatial.supports(scene) is None
    rng = np.random.default_rng(1)
    u = scene.check_actuation(_actuation(scene, 6, seed=2))
    theta = torch.as_tensor(rng.normal(scale=0.3, size=(6, scene.n_joints, 3)))
    theta[0] = 0.0  # the series branch of the exp map
    for lam in (0.3, 1.0):
        u_int = scene.internal_actuation(u, lam=lam, fixed=lam)
        e, g, h = scene.evaluate(theta, u_int, 2)
        assert g is not None and h is not None
        ef, gf, hf = fused_spatial.evaluate_fused(scene, theta, u_int)
        scale = float(h.dense().abs().max())
        np.testing.assert_allclose(ef, e.numpy(), rtol=1e-12, atol=1e-12 * float(e.abs().max()))
        assert np.abs(gf - g.numpy()).max() <= 1e-12 * scale
        assert np.abs(hf - h.dense().numpy()).max() <= 1e-12 * scale


@pytest.mark.parametrize("name", SPATIAL + list(VARIANTS))
def test_equilibria_status_and_eigenvalue_match_the_torch_path(name: str) -> None:
    scene = _scene(name)
    u = _actuation(scene, 32)
    ref = solve(scene, u, backend="torch")
    out = solve(scene, u, backend="fused")
    assert torch.equal(out.status, ref.status)
    assert float((out.theta - ref.theta).abs().max()) <= 1e-10
    assert float((out.min_eigenvalue - ref.min_eigenvalue).abs().max()) <= 1e-9
    assert torch.equal(out.stable, ref.stable) and torch.equal(out.converged, ref.converged)
    assert torch.equal(out.iterations, ref.iterations)
    assert torch.allclose(out.positions, ref.positions, atol=1e-11 * scene.length, rtol=0)
    assert torch.allclose(out.frames, ref.frames, atol=1e-11, rtol=0)
    assert torch.allclose(out.tangents, ref.tangents, atol=1e-11, rtol=0)
    assert torch.allclose(out.energy, ref.energy, rtol=1e-10, atol=1e-14)
    assert float(out.residual.max()) < 1e-8
    d_ref = solve(scene, u[:12], backend="torch", method="direct")
    d_out = solve(scene, u[:12], backend="fused", method="direct")
    assert torch.equal(d_out.status, d_ref.status)
    assert float((d_out.theta - d_ref.theta).abs().max()) <= 1e-10
    # out of iterations: MAX_ITER at the same state
    c_ref = solve(scene, u[:6], backend="torch", method="direct", max_iter=3)
    c_out = solve(scene, u[:6], backend="fused", method="direct", max_iter=3)
    assert torch.equal(c_out.status, c_ref.status)
    assert float((c_out.theta - c_ref.theta).abs().max()) <= 1e-10
    # warm start from a perturbed equilibrium
    th0 = ref.theta[:6] + 1e-3
    w_ref = solve(scene, u[:6], theta0=th0, backend="torch")
    w_out = solve(scene, u[:6], theta0=th0, backend="fused")
    assert torch.equal(w_out.status, w_ref.status)
    assert float((w_out.theta - w_ref.theta).abs().max()) <= 1e-10


def test_strong_fields_take_indefinite_iterations_like_the_torch_path() -> None:
    """Fields at four times the scene's bound: the ramps cross folds, so Newton meets indefinite Hessians
    (the negative-curvature step) and some increments are halved; same states, statuses and counts."""
    scene = Scene.from_config("mag3_spatial")
    u = 4.0 * _actuation(scene, 24, seed=5)
    ref = solve(scene, u, backend="torch")
    out = solve(scene, u, backend="fused")
    assert torch.equal(out.status, ref.status)
    assert float((out.theta - ref.theta).abs().max()) <= 1e-10
    assert torch.equal(out.iterations, ref.iterations)


def test_float32_fused_agrees_with_float64_at_float32_tolerance() -> None:
    scene = Scene.from_config("mag3_spatial")
    u = _actuation(scene, 16)
    ref = solve(scene, u, backend="torch")
    out = solve(scene, u, backend="fused", dtype=torch.float32)
    assert out.theta.dtype == torch.float32 and out.frames.dtype == torch.float32
    ok = ref.converged & out.converged
    assert float(ok.double().mean()) > 0.9
    assert float((out.theta.double() - ref.theta)[ok].abs().max()) < 1e-3


def test_batch_composition_never_changes_a_result() -> None:
    scene = Scene.from_config("mag3_spatial")
    u = _actuation(scene, 24)
    whole = solve(scene, u, backend="fused")
    perm = np.random.default_rng(3).permutation(24)
    shuffled = solve(scene, u[perm], backend="fused")
    alone = [solve(scene, u[i : i + 1], backend="fused") for i in (0, 11, 23)]
    for f in ("theta", "status", "iterations", "min_eigenvalue", "energy", "residual"):
        assert torch.equal(getattr(shuffled, f), getattr(whole, f)[perm])
        for i, eq in zip((0, 11, 23), alone, strict=True):
            assert torch.equal(getattr(eq, f)[0], getattr(whole, f)[i])


def test_non_finite_states_are_failed_not_nan() -> None:
    scene = Scene.from_config("mag3_spatial")
    u = _actuation(scene, 2)
    th0 = torch.zeros(2, scene.n_joints, 3, dtype=torch.float64)
    th0[0, 3, 0] = 1e300  # an infinite energy at the start
    for backend in ("torch", "fused"):
        eq = solve(scene, u, theta0=th0, backend=backend)
        assert int(eq.status[0]) == int(Status.FAILED)
        assert not bool(eq.converged[0]) and not bool(eq.stable[0])
        assert int(eq.status[1]) == int(Status.CONVERGED)


def test_backend_selection_and_the_loads_left_to_torch() -> None:
    disks = Scene(_robot(), [], [Tendon(8e-4, routing="disks", disks=4)])
    assert "disks" in str(fused_spatial.supports(disks))
    with pytest.raises(ValueError, match="backend='fused'"):
        solve(disks, np.array([[0.01]]), backend="fused")
    eq = solve(disks, np.array([[0.01]]))  # auto: the torch path
    assert bool(eq.converged.all())
    assert fused_spatial.supports(Scene.from_config("mag3_planar")) == "planar scene"
    spatial = Scene.from_config("mag3_spatial")
    u = _actuation(spatial, 4)
    auto = solve(spatial, u)  # auto: the kernel
    assert torch.equal(auto.theta, solve(spatial, u, backend="fused").theta)
