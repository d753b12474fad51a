"""The fused (numba) solver against the torch reference path on every planar shipped scene and on variants
covering each planar load, both layouts, rigid segments and pre-curvature: the kernel's energy, gradient and
Hessian at random states against ``Scene.evaluate``; equilibria (≤ 1e-10 rad), status and λ_min against
``backend="torch"``; batch-composition invariance; non-finite states FAILED; backend selection."""

from __future__ import annotations

import threading
import warnings
from typing import Any

import numpy as np
import pytest
import torch

from morphnet.bench.solver import random_fields
from morphnet.physics import fused
from morphnet.physics.config import list_scenes
from morphnet.physics.equilibrium import SolverOptions, Status, solve
from morphnet.physics.loads import DipoleField, Gravity, Tendon, TipForce, UniformField
from morphnet.physics.robot import Magnet, Robot
from morphnet.physics.scene import Scene
from morphnet.util.jit import MIN_CHUNK_ROWS, _chunks, rowwise

pytestmark = pytest.mark.skipif(not fused.available(), reason="numba is not installed")

L, D, E = 0.05, 2e-3, 1e6
PLANAR = [name for name in list_scenes() if Scene.from_config(name).planar]


def _variants() -> dict[str, Scene]:
    """Planar scenes beyond the shipped ones: Gauss layout, a rigid magnet segment with gravity, a tip
    force with pre-curvature, parallel tendons on both sides plus a tip force, an EPM with gravity."""
    m = 1.8e-3
    magnets = [Magnet(L / 3, (0, 0, m), mass=1e-5), Magnet(2 * L / 3, (0, 0, -m), length=4e-3, mass=1e-5)]
    magnets.append(Magnet(L, (m, 0, 0), mass=1e-5))

    def robot(**kw: object) -> Robot:
        return Robot(length=L, n_joints=12, youngs_modulus=E, outer_diameter=D, planar=True, **kw)  # type: ignore[arg-type]

    tendons = [Tendon(8e-4, psi=0.0, max_tension=0.05), Tendon(8e-4, psi=np.pi, s_end=0.03, max_tension=0.05)]
    return {
        "gauss_mag3": Scene(robot(layout="gauss"), magnets[:2], [UniformField(0.05)], name="gauss_mag3"),
        "rigid_gravity": Scene(
            robot(density=1100.0), magnets, [UniformField(0.05), Gravity((-9.81, 0, 0))], name="rigid_gravity"
        ),
        "tip_precurved": Scene(robot(precurvature=20.0), [], [TipForce(0.02)], name="tip_precurved"),
        "tendons_tip": Scene(robot(), [], [*tendons, TipForce(0.005)], name="tendons_tip"),
        "epm_gravity": Scene(
            robot(layout="gauss", density=1100.0),
            [Magnet(L, (0, 0, 7e-3), mass=1e-5)],
            [DipoleField(max_moment=100.0, position_bounds=((-0.15, 0.12), (0.15, 0.2))), Gravity()],
            name="epm_gravity",
        ),
    }


VARIANTS = _variants()


def _scene(name: str) -> Scene:
    return VARIANTS[name] if name in VARIANTS else Scene.from_config(name)


def _actuation(scene: Scene, n: int, seed: int = 0) -> np.ndarray:
    return random_fields(scene, n, np.random.default_rng(seed))


@pytest.mark.parametrize("name", PLANAR + list(VARIANTS))
def test_kernel_derivatives_match_the_torch_forms(name: str) -> None:
    scene = _scene(name)
    assert fused.supports(scene) is None
    rng = np.random.default_rng(1)
    u = scene.check_actuation(_actuation(scene, 6, seed=2))
    theta = torch.as_tensor(rng.normal(scale=0.3, size=(6, scene.n_joints, 1)))
    for lam in (0.3, 1.0):
        u_int = scene.internal_actuation(u, lam=lam, fixed=lam)
        e, g, h = scene.evaluate(theta, u_int, 2)
        assert g is not None and h is not None
        ef, gf, hf = fused.evaluate_fused(scene, theta, u_int)
        scale = float(h.dense().abs().max())
        np.testing.assert_allclose(ef, e.numpy(), rtol=1e-12, atol=1e-12 * float(e.abs().max()))
        assert np.abs(gf - g.numpy()).max() <= 1e-12 * scale
        assert np.abs(hf - h.dense().numpy()).max() <= 1e-12 * scale


@pytest.mark.parametrize("name", PLANAR + list(VARIANTS))
def test_ramp_matrices_and_numpy_load_levels_match_the_torch_forms(name: str) -> None:
    """The kernel reads the ramps as matrices and the load levels from numpy arrays: both exactly as the
    scene's own torch calls."""
    scene = _scene(name)
    model = fused._model(scene)
    u = scene.check_actuation(_actuation(scene, 32, seed=3))
    for lam in (0.0, 0.37, 1.0):
        ref = scene.internal_actuation(u, lam=lam, fixed=0.0).numpy()
        assert np.array_equal(u.numpy() @ (model.ramp_start + lam * model.ramp_slope), ref)
    for fixed in (False, True):
        level = scene.intensity(u.numpy(), fixed=fixed)
        assert isinstance(level, np.ndarray)
        np.testing.assert_allclose(level, scene.intensity(u, fixed=fixed).numpy(), rtol=1e-15, atol=0)


def test_dipole_load_level_is_the_field_and_gradient_norms_on_the_straight_robot() -> None:
    """The EPM level's closed forms of |B| and ‖G‖_F against the dipole field functions."""
    from morphnet.physics.loads.field import dipole_field, dipole_field_gradient

    scene = Scene.from_config("epm_planar")
    (load,) = (slot.load for slot in scene._slots)
    u = scene.check_actuation(_actuation(scene, 64, seed=4))
    pos = torch.stack([u[:, 0], torch.zeros_like(u[:, 0]), u[:, 1]], -1)
    src = torch.stack([u[:, 2], torch.zeros_like(u[:, 2]), u[:, 3]], -1)
    expected = torch.zeros(len(u), dtype=torch.float64)
    for magnet in load.ctx.magnets:
        r = torch.tensor([0.0, 0.0, magnet.s], dtype=torch.float64) - pos
        b = torch.linalg.vector_norm(dipole_field(r, src), dim=-1)
        g = torch.linalg.matrix_norm(dipole_field_gradient(r, src))
        expected += float(np.linalg.norm(magnet.moment)) * (b * magnet.s + g * magnet.s**2)
    expected /= scene.energy_scale * scene.length
    np.testing.assert_allclose(load.intensity(u).numpy(), expected.numpy(), rtol=1e-13)


@pytest.mark.parametrize("name", PLANAR + list(VARIANTS))
def test_equilibria_status_and_eigenvalue_match_the_torch_path(name: str) -> None:
    scene = _scene(name)
    u = _actuation(scene, 48)
    ref = solve(scene, u, backend="torch")
    out = solve(scene, u, backend="fused")
    assert torch.equal(out.status, ref.status)
    assert float((out.theta - ref.theta).abs().max()) <= 1e-10
    assert float((out.min_eigenvalue - ref.min_eigenvalue).abs().max()) <= 1e-9
    assert torch.equal(out.stable, ref.stable) and torch.equal(out.converged, ref.converged)
    assert torch.equal(out.iterations, ref.iterations)
    assert torch.allclose(out.positions, ref.positions, atol=1e-11 * scene.length, rtol=0)
    assert torch.allclose(out.energy, ref.energy, rtol=1e-10, atol=1e-14)
    assert float(out.residual.max()) < 1e-8
    for method in ("direct",):
        d_ref = solve(scene, u[:16], backend="torch", method=method)
        d_out = solve(scene, u[:16], backend="fused", method=method)
        assert torch.equal(d_out.status, d_ref.status)
        assert float((d_out.theta - d_ref.theta).abs().max()) <= 1e-10
    # warm start from a perturbed equilibrium
    th0 = ref.theta[:8] + 1e-3
    w_ref = solve(scene, u[:8], theta0=th0, backend="torch")
    w_out = solve(scene, u[:8], theta0=th0, backend="fused")
    assert torch.equal(w_out.status, w_ref.status)
    assert float((w_out.theta - w_ref.theta).abs().max()) <= 1e-10


def test_float32_fused_agrees_with_float64_at_float32_tolerance() -> None:
    scene = Scene.from_config("mag3_planar")
    u = _actuation(scene, 32)
    ref = solve(scene, u, backend="torch")
    out = solve(scene, u, backend="fused", dtype=torch.float32)
    assert out.theta.dtype == torch.float32
    ok = ref.converged & out.converged
    assert float(ok.double().mean()) > 0.9
    assert float((out.theta.double() - ref.theta)[ok].abs().max()) < 1e-3


@pytest.mark.parametrize("name", ["mag3_planar", "epm_planar"])
def test_batch_composition_never_changes_a_result(name: str) -> None:
    scene = Scene.from_config(name)
    u = _actuation(scene, 40)
    whole = solve(scene, u, backend="fused")
    perm = np.random.default_rng(3).permutation(40)
    shuffled = solve(scene, u[perm], backend="fused")
    alone = [solve(scene, u[i : i + 1], backend="fused") for i in (0, 17, 39)]
    for f in ("theta", "status", "iterations", "min_eigenvalue", "energy", "residual"):
        assert torch.equal(getattr(shuffled, f), getattr(whole, f)[perm])
        for i, eq in zip((0, 17, 39), alone, strict=True):
            assert torch.equal(getattr(eq, f)[0], getattr(whole, f)[i])


def test_chain_eigenvalue_matches_a_dense_eigensolver() -> None:
    """The kernel's ``λ_min(K^{-1/2} H K^{-1/2})`` of the chain form (Laguerre's iteration) against
    ``numpy.linalg.eigvalsh`` of the dense matrix: random stiffnesses over six decades, loads on every link
    or on a few (exactly zero ``σ``: the eigenvalue 1 of multiplicity ``N − r``), none, stable and not."""
    rng = np.random.default_rng(7)
    for trial in range(600):
        n = int(rng.integers(1, 40))
        k = rng.uniform(0.2, 5.0, n) * (10.0 ** rng.uniform(-3, 3) if trial % 3 == 0 else 1.0)
        sigma = rng.normal(0.0, rng.choice([0.01, 1.0, 10.0]), n)
        if trial % 2 == 0:
            sigma[rng.random(n) < 0.8] = 0.0
        if trial % 11 == 0:
            sigma[:] = 0.0
        s = np.cumsum(sigma[::-1])[::-1].copy()
        hess = np.diag(k) + s[np.maximum.outer(np.arange(n), np.arange(n))]
        inv = 1.0 / np.sqrt(k)
        ref = np.linalg.eigvalsh(hess * inv[:, None] * inv[None, :])[0]
        lam = fused._chain_min(s, k)
        assert abs(lam - ref) <= 1e-10 * max(1.0, abs(ref)), (trial, n, lam, ref)


def test_chain_solve_matches_a_dense_solve_over_the_range_of_the_minors() -> None:
    """The chain form's ``(H + μK) x = b`` (the LDLᵀ carried by the tridiagonal's leading minors, rescaled
    by powers of two) against ``numpy.linalg.solve`` of the dense matrix, and its definiteness against
    ``eigvalsh``: up to 400 joints with stiffnesses from 1e-4 to 1e4, whose minors would leave float64's
    range unscaled (1e±1600), shifts, and indefinite matrices."""
    rng = np.random.default_rng(11)
    for trial in range(300):
        n = int(rng.integers(1, 400)) if trial % 4 else 400
        k = rng.uniform(0.5, 2.0, n) * 10.0 ** rng.choice([-4.0, 0.0, 4.0])
        sigma = rng.normal(0.0, 0.3, n) * np.mean(k) * rng.choice([0.01, 1.0, 10.0])
        s = np.cumsum(sigma[::-1])[::-1].copy()
        shift = float(rng.choice([0.0, 0.0, 1e-3, 0.5]))
        hess = np.diag(k * (1.0 + shift)) + s[np.maximum.outer(np.arange(n), np.arange(n))]
        rhs = rng.normal(size=n)
        x, tmp = np.empty(n), np.empty((n, n + 4))
        pd = fused._solve_shifted(rhs, shift, k, False, s, np.empty((n, n)), x, tmp)
        assert pd == (np.linalg.eigvalsh(hess)[0] > 0), (trial, n)
        if pd:
            ref = np.linalg.solve(hess, rhs)
            assert np.allclose(x, ref, rtol=1e-8, atol=1e-10 * np.abs(ref).max()), (trial, n)


def test_kernel_caches_share_one_package_wide_stamp() -> None:
    """numba validates a cache against the function's own file; the kernels call each other across modules,
    so their caches carry one stamp of every kernel module's source (a change to the statics kernel must
    recompile the dynamics kernel that calls it)."""
    from morphnet.dynamics import fused as dynamics_fused
    from morphnet.util.jit import _kernel_stamp

    for kernel in (fused._evaluate, fused._solve_batch.kernel, dynamics_fused._run, dynamics_fused._factor):
        locator = kernel._cache._impl._locator
        assert type(locator).__name__.startswith("Stamped")
        assert locator.get_source_stamp() == _kernel_stamp()


def test_non_finite_states_are_failed_not_nan() -> None:
    # an EPM exactly at the tip magnet: the field is infinite at the straight state
    robot = Robot(length=L, n_joints=10, youngs_modulus=E, outer_diameter=D, planar=True)
    scene = Scene(robot, [Magnet(L, (0, 0, 7e-3))], [DipoleField(max_moment=100.0)])
    u = np.array([[0.0, L, 0.0, 50.0], [0.0, 0.12, 0.0, 50.0]])
    for backend in ("torch", "fused"):
        eq = solve(scene, u, backend=backend)
        assert int(eq.status[0]) == int(Status.FAILED)
        assert not bool(eq.converged[0]) and not bool(eq.stable[0])
        assert int(eq.status[1]) == int(Status.CONVERGED)


def test_backend_selection() -> None:
    with pytest.raises(ValueError, match="backend"):
        SolverOptions(backend="cuda-graph")
    spatial = Scene(  # spatial tendons between disks: neither kernel covers them
        Robot(length=L, n_joints=10, youngs_modulus=E, outer_diameter=D, planar=False),
        [],
        [Tendon(8e-4, routing="disks", disks=4)],
    )
    assert fused.supports(spatial) is not None
    with pytest.raises(ValueError, match="backend='fused'"):
        solve(spatial, np.array([[0.01]]), backend="fused")
    disks = Scene(
        Robot(length=L, n_joints=10, youngs_modulus=E, outer_diameter=D, planar=True),
        [],
        [Tendon(8e-4, routing="disks", disks=4)],
    )
    assert "disks" in str(fused.supports(disks))
    eq = solve(disks, np.array([[0.01]]))  # auto: the torch path
    assert bool(eq.converged.all())


def test_missing_numba_falls_back_with_one_warning(monkeypatch: pytest.MonkeyPatch) -> None:
    scene = Scene.from_config("mag3_planar")
    u = _actuation(scene, 4)
    ref = solve(scene, u, backend="torch")
    monkeypatch.setattr(fused, "_numba", None)
    monkeypatch.setitem(fused._WARNED, "numba", False)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        a = solve(scene, u)
        b = solve(scene, u, backend="fused")
    assert len(caught) == 1 and "numba" in str(caught[0].message)
    assert "\n" not in str(caught[0].message)
    for eq in (a, b):
        assert torch.equal(eq.theta, ref.theta)


def test_returned_kinematics_match_the_torch_pose() -> None:
    scene = Scene.from_config("mag3_planar_gravity")
    eq = solve(scene, _actuation(scene, 16), backend="fused")
    pose = scene.pose(eq.theta)
    assert torch.allclose(eq.frames, pose.frames, atol=1e-14, rtol=0)
    assert torch.allclose(eq.tangents, pose.tangents, atol=1e-14, rtol=0)
    assert torch.allclose(eq.positions, pose.points * scene.length, atol=1e-14 * scene.length, rtol=0)


@pytest.mark.parametrize("name", ["mag3_planar", "epm_planar", "mag3_planar_gravity"])
def test_warm_newton_and_lowest_eigenvalue_match_the_torch_forms(name: str) -> None:
    from morphnet.physics.equilibrium import newton
    from morphnet.tracing.trace import _lowest

    scene = Scene.from_config(name)
    u = _actuation(scene, 24)
    eq = solve(scene, u, backend="torch")
    u_int = scene.internal_actuation(torch.as_tensor(u))
    start = eq.theta + 0.05 * torch.randn(eq.theta.shape, generator=torch.Generator().manual_seed(1))
    start[3] = float("nan")  # a non-finite start: FAILED, not NaN-converged
    tol = torch.full((24,), 1e-10)
    tol[::2] = 1e-6
    ref = newton(scene, start, u_int, tol, 40, SolverOptions(method="direct", backend="torch"))
    out = newton(scene, start, u_int, tol, 40, SolverOptions(method="direct"))
    assert torch.equal(out.failed, ref.failed) and bool(out.failed[3])
    assert torch.equal(out.converged, ref.converged) and torch.equal(out.iterations, ref.iterations)
    ok = ~ref.failed
    assert float((out.theta - ref.theta)[ok].abs().max()) <= 1e-10
    inv_sk = scene.tensors(torch.float64, "cpu").stiffness.rsqrt()
    lam_ref, e_ref = _lowest(scene, ref.theta, u_int, inv_sk)
    lam, e = _lowest(scene, ref.theta, u_int, inv_sk, kernel=True)
    assert torch.equal(torch.isnan(lam), torch.isnan(lam_ref)) and bool(torch.isnan(lam[3]))
    assert torch.allclose(lam[ok], lam_ref[ok], rtol=1e-9, atol=1e-12)
    assert torch.allclose(e[ok], e_ref[ok], rtol=1e-12, atol=1e-14)


def test_trace_through_the_kernel_equals_the_torch_trace() -> None:
    scene = Scene.from_config("mag3_planar")
    angle = torch.linspace(0, 2 * np.pi, 49)
    field = torch.tensor([0.02, 0.06])[:, None]
    path = torch.stack((field * torch.cos(angle), field * torch.sin(angle)), -1)
    ref = scene.trace(path, backend="torch")
    out = scene.trace(path, backend="auto")
    assert torch.equal(out.status, ref.status)
    assert float((out.theta - ref.theta).abs().max()) <= 1e-10
    assert len(out.events) == len(ref.events) > 0
    assert torch.equal(out.events.kind, ref.events.kind)
    assert float((out.events.global_parameter() - ref.events.global_parameter()).abs().max()) <= 1e-9


EQUILIBRIUM_FIELDS = ("theta", "frames", "positions", "tangents", "energy", "residual", "iterations")
EQUILIBRIUM_FIELDS += ("converged", "stable", "min_eigenvalue", "status")


def _with_threads(threads: int, fn: Any, *args: Any, **kwargs: Any) -> Any:
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        return fn(*args, **kwargs)
    finally:
        torch.set_num_threads(before)


@pytest.mark.parametrize("name", ["mag3_planar", "mag3_spatial"])
def test_kernel_threads_split_the_batch_bit_for_bit(name: str) -> None:
    """The batch kernels run contiguous chunks on the kernel threads (torch's thread count): every output
    of the solve equals the one-thread call's exactly, for 2 and 3 chunks."""
    scene = Scene.from_config(name)
    u = _actuation(scene, 3 * MIN_CHUNK_ROWS)
    one = _with_threads(1, solve, scene, u, backend="fused")
    for threads in (2, 3):
        assert len(_chunks(len(u), threads)) == threads
        many = _with_threads(threads, solve, scene, u, backend="fused")
        for f in EQUILIBRIUM_FIELDS:
            a, b = getattr(one, f), getattr(many, f)
            assert torch.equal(a, b) or (a.is_floating_point() and torch.equal(a.isnan(), b.isnan())), f


def test_rowwise_driver_cuts_large_batches_only() -> None:
    """A batch under two chunks' rows runs in the calling thread alone; a larger one on every thread, each
    chunk a contiguous row range with the shared arguments whole."""
    seen: list[tuple[int, int, int, int]] = []

    @rowwise("x", "out")
    def kernel(x: np.ndarray, shared: np.ndarray, out: np.ndarray) -> None:
        seen.append((threading.get_ident(), int(x[0]), len(x), len(shared)))
        out[:] = x + shared.sum()

    for n, threads, calls in ((2 * MIN_CHUNK_ROWS - 1, 2, 1), (2 * MIN_CHUNK_ROWS, 2, 2), (4000, 1, 1)):
        seen.clear()
        x, out = np.arange(n, dtype=float), np.empty(n)
        _with_threads(threads, kernel, x, np.ones(3), out)
        assert np.array_equal(out, x + 3) and len(seen) == calls
        assert sorted(s[1] for s in seen) == [c.start for c in _chunks(n, threads)]
        assert all(s[3] == 3 for s in seen)
        assert (seen[0][0] == threading.get_ident()) and len({s[0] for s in seen}) == calls
