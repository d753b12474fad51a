"""The compiled fit of planar scenes (morphnet.sensing.fused) against the torch path it replaces and against
references: equal fits (actuation, force, statuses, labels, covariances) with noise, masks and per-point
σ, with and without a fitted tip force; exact recovery from noise-free points; results independent of the
batch; the kernel's tip Jacobian against finite differences of solved equilibria; its admissible-set
projections against :class:`~morphnet.physics.feasible.FeasibleSet`."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from morphnet import sensing
from morphnet.morphology.measurements import synthetic
from morphnet.physics.feasible import FeasibleSet, random_actuations
from morphnet.physics.scene import Scene
from morphnet.sensing import fused
from tests.test_fused import VARIANTS

pytestmark = pytest.mark.skipif(not fused.available(), reason="numba unavailable")

CASES = [
    ("mag3_planar", False),
    ("mag3_planar_gravity", False),
    ("tip_magnet_planar", False),
    ("mag3_planar", True),
]
# beyond the shipped scenes (tests/test_fused.py): parallel tendons (tensions bounded below by 0) with a tip
# force, a rigid magnet segment with gravity, a pre-curved rod under a tip force (no field ball)
MORE = [("tendons_tip", False), ("rigid_gravity", True), ("tip_precurved", False)]


def scene_of(name: str) -> Scene:
    return VARIANTS[name] if name in VARIANTS else Scene.from_config(name)


def measured(scene_name: str, n: int, seed: int, noise: float, tip_force: bool = False):
    """Known equilibria (with a random tip force when asked) and their synthetic measurement."""
    scene = scene_of(scene_name)
    rng = np.random.default_rng(seed)
    u = torch.as_tensor(random_actuations(*scene.bounds, scene.field_max, n, rng))
    truth = u
    if tip_force:
        force = torch.as_tensor(rng.normal(size=(n, 2)) * 0.5 * scene.ei_ref / scene.length**2)
        truth = torch.cat([u, force], 1)
        eq = sensing.with_tip_force(scene).solve(truth)
    else:
        eq = scene.solve(u)
    m = synthetic(eq.positions, 30, noise * scene.length, torch.Generator().manual_seed(seed + 1))
    return scene, truth, eq, m


def gap(a: torch.Tensor, b: torch.Tensor) -> float:
    """Largest absolute difference (0 for empty tensors)."""
    return float((a - b).abs().max()) if a.numel() else 0.0


@pytest.mark.parametrize(("scene_name", "tip_force"), CASES + MORE)
def test_fused_fit_equals_the_torch_fit(scene_name: str, tip_force: bool) -> None:
    scene, _, _, m = measured(scene_name, 12, seed=3, noise=0.005, tip_force=tip_force)
    gen = torch.Generator().manual_seed(4)
    sigma = 0.005 * scene.length * (0.5 + torch.rand(m.points.shape[:2], generator=gen, dtype=torch.float64))
    # per-point σ, a fifth of the points masked
    mask = torch.rand(m.points.shape[:2], generator=gen) > 0.2
    points = torch.where(mask[..., None], m.points, torch.nan)  # masked points may hold anything
    kw = {"mask": mask, "tip_force": tip_force, "starts": 3 if tip_force else 2}
    assert sensing.uses_kernel(scene, sensing.FitOptions(tip_force=tip_force))
    ref = sensing.fit(scene, points, sigma, backend="torch", **kw)
    res = sensing.fit(scene, points, sigma, backend="fused", **kw)
    assert torch.equal(res.status, ref.status)
    for s in ref.labels:
        assert torch.equal(res.labels[s].count, ref.labels[s].count)
    # the parameters where they are identifiable; elsewhere (a single tip magnet feels only the field across
    # it) round-off moves a fit along the unidentifiable direction, and the fitted shape is what must agree
    ok = ref.identifiable
    assert torch.equal(res.identifiable, ok) and torch.equal(res.dof, ref.dof)
    scale = torch.as_tensor(FeasibleSet.scene_scale(scene))  # the actuation's range
    assert gap(res.u[ok] / scale, ref.u[ok] / scale) < 1e-8
    if tip_force:
        assert res.force is not None and ref.force is not None
        assert gap(res.force[ok], ref.force[ok]) < 1e-8 * scene.ei_ref / scene.length**2
    for name in ("covariance", "tip_covariance"):
        a, b = getattr(res, name)[ok], getattr(ref, name)[ok]
        assert torch.allclose(a, b, rtol=1e-6, atol=1e-9 * gap(b, 0 * b)), name
    assert torch.equal(res.at_bound, ref.at_bound)
    assert torch.allclose(res.chi2, ref.chi2, rtol=1e-9, atol=0)
    assert torch.allclose(res.tip, ref.tip, rtol=0, atol=1e-9 * scene.length)
    assert torch.equal(torch.isnan(res.arclength), ~mask)
    assert torch.allclose(res.arclength[mask], ref.arclength[mask], rtol=0, atol=1e-9 * scene.length)


@pytest.mark.parametrize(("scene_name", "tip_force"), CASES)
def test_fused_fit_recovers_noise_free_actuations(scene_name: str, tip_force: bool) -> None:
    scene, truth, eq, m = measured(scene_name, 10, seed=5, noise=0.0, tip_force=tip_force)
    res = sensing.fit(scene, m.points, 1e-6 * scene.length, backend="fused", tip_force=tip_force, starts=3)
    ok = res.converged & res.identifiable
    if scene_name == "tip_magnet_planar":  # the tip magnet feels only the field's component across it
        assert bool(res.converged.all())
        t = eq.tangents[:, -1]
        across = (
            res.u[:, 0] * t[:, 2] - res.u[:, 1] * t[:, 0] - (truth[:, 0] * t[:, 2] - truth[:, 1] * t[:, 0])
        )
        assert float(across.abs().max()) < 1e-6 * scene.field_max
        ok = res.converged
    else:
        assert int(ok.sum()) >= 8  # (a fitted tip force: flat valleys stop some fits at the budget)
        assert gap(res.u[ok], truth[ok, :2]) < 1e-6 * scene.field_max
    if tip_force:
        assert res.force is not None
        assert float((res.force - truth[:, 2:])[ok].abs().max()) < 1e-5 * scene.ei_ref / scene.length**2
    assert float((res.tip - eq.positions[:, -1])[ok].norm(dim=-1).max()) < 1e-8 * scene.length
    assert float(res.rms[ok].max()) < 1e-9 * scene.length
    assert torch.allclose(res.arclength[ok], m.arclength[ok], atol=1e-8 * scene.length)


def test_fused_fit_does_not_depend_on_the_batch() -> None:
    scene, _, _, m = measured("mag3_planar", 9, seed=7, noise=0.003)
    sigma = 0.003 * scene.length
    whole = sensing.fit(scene, m.points, sigma, backend="fused")
    pick = torch.tensor([7, 2, 4])
    part = sensing.fit(scene, m.points[pick], sigma, backend="fused")
    for name in ("params", "chi2", "status", "iterations", "covariance", "arclength"):
        assert torch.equal(getattr(part, name), getattr(whole, name)[pick]), name


def test_kernel_tip_jacobian_matches_finite_differences() -> None:
    """``d tip/dx`` of the kernel's linearisation (IFT sensitivities through the chain) against central
    differences of solved equilibria."""
    scene = sensing.with_tip_force(Scene.from_config("mag3_planar_gravity"))
    _, fs = sensing._setup(Scene.from_config("mag3_planar_gravity"), sensing.FitOptions(tip_force=True))
    kernel = fused.FusedFit.build(scene, fs, sensing._TRACK)
    rng = np.random.default_rng(11)
    x = torch.as_tensor(np.c_[rng.uniform(-0.6, 0.6, (4, 2)), rng.normal(size=(4, 2)) * 0.3])
    eq = scene.solve(fs.to_u(x))
    assert bool(eq.stable.all())
    q = eq.positions[:, ::3].contiguous()
    lin = fused.linearise(kernel, x, eq.theta, q, torch.ones(q.shape[:2], dtype=torch.float64))
    h = 1e-6
    for j in range(x.shape[1]):
        step = torch.zeros_like(x)
        step[:, j] = h
        up = scene.solve(fs.to_u(x + step), theta0=eq.theta, method="direct").positions[:, -1]
        down = scene.solve(fs.to_u(x - step), theta0=eq.theta, method="direct").positions[:, -1]
        fd = (up - down) / (2 * h)
        assert torch.allclose(lin.tip[:, :, j], fd, rtol=0, atol=1e-7 * scene.length)
    assert float(lin.chi2.abs().max()) < 1e-20  # the nodes lie on the centreline


def test_admissible_set_kernels_match_the_feasible_set() -> None:
    scene = Scene.from_config("mag3_planar")
    _, fs = sensing._setup(scene, sensing.FitOptions(tip_force=True))
    kernel = fused.FusedFit.build(sensing.with_tip_force(scene), fs, sensing._TRACK)
    rng = np.random.default_rng(2)
    y = torch.as_tensor(rng.normal(size=(200, 4)) * 0.9)
    y[:50, :2] = y[:50, :2] / y[:50, :2].norm(dim=1, keepdim=True)  # on the ball
    g = torch.as_tensor(rng.normal(size=(200, 4)))
    sets = fs.select(torch.zeros(200, dtype=torch.long))
    projected = sets.project(y)
    free = sets.free_projector(projected, g)
    b0, b1 = kernel.ball
    for i in range(200):
        out = np.empty(4)
        fused._project_set(y[i].numpy(), kernel.lower, kernel.upper, kernel.radius, b0, b1, out)
        assert np.allclose(out, projected[i].numpy(), rtol=0, atol=1e-14)
        proj = np.empty((4, 4))
        fused._free_projector(projected[i].numpy(), g[i].numpy(), kernel.lower, kernel.upper, kernel.radius,
                              b0, b1, proj)  # fmt: skip
        assert np.allclose(proj, free[i].numpy(), rtol=0, atol=1e-14)


def test_backend_option() -> None:
    with pytest.raises(ValueError, match="backend must be one of"):
        sensing.FitOptions(backend="numba")
    assert sensing.FitOptions.from_mapping({"backend": "torch"}).backend == "torch"
    epm = Scene.from_config("epm_planar")
    assert not sensing.uses_kernel(epm) and not sensing.uses_kernel(Scene.from_config("mag3_spatial"))
    assert not sensing.uses_kernel(Scene.from_config("mag3_planar"), sensing.FitOptions(backend="torch"))
    scene = Scene.from_config("mag3_planar")
    other = sensing.initial_pool(scene.with_robot(n_joints=12))
    with pytest.raises(ValueError, match="pool: built for 12 joints, the robot has 20"):
        sensing.fit(scene, torch.zeros(1, 8, 3, dtype=torch.float64), 1e-3, pool=other)
    with pytest.raises(ValueError, match="backend='fused' does not cover this fit: a point-dipole"):
        sensing.fit(epm, torch.zeros(1, 8, 3, dtype=torch.float64), 1e-3, backend="fused")


def test_missing_numba_falls_back_to_the_torch_fit(monkeypatch: pytest.MonkeyPatch) -> None:
    from morphnet.physics import fused as statics

    scene, _, _, m = measured("mag3_planar", 3, seed=13, noise=0.003)
    ref = sensing.fit(scene, m.points, 0.003 * scene.length, backend="torch")
    monkeypatch.setattr(statics, "_numba", None)
    monkeypatch.setitem(statics._WARNED, "numba", True)  # (its one warning is tested with the solver)
    assert not sensing.uses_kernel(scene)
    res = sensing.fit(scene, m.points, 0.003 * scene.length)
    assert torch.allclose(res.u, ref.u, rtol=0, atol=1e-9 * scene.field_max)
    assert torch.equal(res.status, ref.status)
