"""State estimation from measured centrelines (morphnet.sensing.fit) against known equilibria: exact recovery
from noise-free points (also of the distal half only, and of an unknown tip force), calibrated covariances
with noise, flagged unidentifiable actuations, input errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from morphnet import sensing
from morphnet.morphology import morse
from morphnet.morphology.measurements import synthetic
from morphnet.physics.feasible import random_actuations
from morphnet.physics.scene import Scene

DT = torch.float64


def known(scene_name: str, n: int, seed: int) -> tuple[Scene, torch.Tensor, object]:
    scene = Scene.from_config(scene_name)
    u = torch.as_tensor(random_actuations(*scene.bounds, scene.field_max, n, np.random.default_rng(seed)))
    return scene, u, scene.solve(u)


def whitened(res: sensing.FitResult, truth: torch.Tensor) -> torch.Tensor:
    """Errors along the identifiable eigen-directions of the information matrix, in standard deviations."""
    lam, vec = torch.linalg.eigh(res.information)
    good = lam > 1e-10 * lam.amax(-1, keepdim=True)
    z = (vec.transpose(1, 2) @ (res.params - truth)[..., None])[..., 0] * lam.clamp_min(0).sqrt()
    return z[good]


@pytest.mark.parametrize(
    ("scene_name", "coverage"), [("mag3_planar", 1.0), ("mag3_planar", 0.5), ("mag3_spatial", 1.0)]
)
def test_noise_free_points_recover_the_actuation(scene_name: str, coverage: float) -> None:
    scene, u, eq = known(scene_name, 12, seed=1)
    m = synthetic(eq.positions, 30, 0.0, torch.Generator().manual_seed(2), coverage=coverage)
    res = sensing.fit(scene, m.points, 1e-6 * scene.length)
    assert bool(res.converged.all())
    assert float((res.u - u).abs().max()) < 1e-6 * scene.field_max
    assert float((res.tip - eq.positions[:, -1]).norm(dim=-1).max()) < 1e-8 * scene.length
    assert float(res.rms.max()) < 1e-9 * scene.length
    assert torch.allclose(res.arclength, m.arclength, atol=1e-8 * scene.length)  # correspondence found
    for s in ("initial", "distal", "max"):
        assert torch.equal(res.labels[s].count, morse.describe(eq.tangents, s).count)


def test_gauss_layout_with_zero_length_links_is_fitted() -> None:

    base, u, _ = known("mag3_planar", 8, seed=5)
    scene = base.with_robot(layout="gauss")
    eq = scene.solve(u)
    m = synthetic(eq.positions, 30, 0.0, torch.Generator().manual_seed(6))
    res = sensing.fit(scene, m.points, 1e-6 * scene.length)
    assert bool(res.converged.all()) and bool(torch.isfinite(res.chi2).all())
    assert float((res.u - u).abs().max()) < 1e-6 * scene.field_max
    assert torch.allclose(res.arclength, m.arclength, atol=1e-8 * scene.length)


def test_covariance_is_calibrated() -> None:
    scene, u, eq = known("mag3_planar", 160, seed=3)
    sigma = 0.005 * scene.length
    m = synthetic(eq.positions, 40, sigma, torch.Generator().manual_seed(4))
    res = sensing.fit(scene, m.points, sigma)
    # (a weak field leaves the robot straight, where an axial field component exerts no torque)
    assert float(res.identifiable.double().mean()) > 0.97 and float(res.converged.double().mean()) > 0.98
    z = whitened(res, u)
    assert 0.60 < float((z.abs() < 1).double().mean()) < 0.76  # 68 %
    assert 0.90 < float((z.abs() < 2).double().mean()) < 0.99  # 95 %
    assert 0.9 < float((res.chi2 / res.dof).median()) < 1.1
    assert 0.01 < float((res.p_value < 0.05).double().mean()) < 0.12
    tip_err = res.tip - eq.positions[:, -1]
    lam, vec = torch.linalg.eigh(res.tip_covariance)
    zt = (vec.transpose(1, 2) @ tip_err[..., None])[..., 0] / lam.clamp_min(1e-30).sqrt()
    zt = zt[lam > 1e-12 * lam.amax(-1, keepdim=True)]
    assert 0.58 < float((zt.abs() < 1).double().mean()) < 0.78


def test_unknown_tip_force_is_estimated() -> None:
    scene = Scene.from_config("mag3_planar")
    loaded = sensing.with_tip_force(scene)
    rng = np.random.default_rng(5)
    u = torch.as_tensor(random_actuations(*scene.bounds, scene.field_max, 10, rng))
    force = torch.as_tensor(rng.normal(size=(10, 2)) * 0.5 * scene.ei_ref / scene.length**2)
    truth = torch.cat([u, force], 1)
    eq = loaded.solve(truth)
    m = synthetic(eq.positions, 30, 0.0, torch.Generator().manual_seed(6))
    res = sensing.fit(scene, m.points, 1e-6 * scene.length, tip_force=True, starts=3)
    assert res.names == ("B_x", "B_z", "F_x", "F_z") and res.force is not None
    ok = res.identifiable & res.converged
    assert int(ok.sum()) >= 8
    assert float((res.force - force)[ok].abs().max()) < 1e-5 * scene.ei_ref / scene.length**2
    assert float(res.rms[res.converged].max()) < 1e-8 * scene.length
    with pytest.raises(ValueError, match="already has a tip force"):
        sensing.with_tip_force(loaded)


def test_unidentifiable_tensions_are_flagged() -> None:
    """Three tendons at 120° bend the robot by their resultant moment: equal extra tension is invisible."""
    scene, _, eq = known("tendon_spatial", 8, seed=7)
    sigma = 0.002 * scene.length
    m = synthetic(eq.positions, 30, sigma, torch.Generator().manual_seed(8))
    res = sensing.fit(scene, m.points, sigma)
    assert not res.identifiable.any() and bool(torch.isinf(res.std).all())
    assert bool(torch.isfinite(res.covariance).all()) and bool(torch.isfinite(res.tip_covariance).all())
    tip_std = torch.diagonal(res.tip_covariance, dim1=1, dim2=2).sqrt()
    assert (
        float(tip_std.max()) < sigma and float((res.tip - eq.positions[:, -1]).norm(dim=-1).max()) < 4 * sigma
    )


def test_batch_independence() -> None:
    scene, _, eq = known("mag3_planar", 6, seed=9)
    sigma = 0.003 * scene.length
    m = synthetic(eq.positions, 25, sigma, torch.Generator().manual_seed(10))
    whole = sensing.fit(scene, m.points, sigma)
    alone = sensing.fit(scene, m.points[2:3], sigma)
    assert torch.allclose(alone.u[0], whole.u[2], rtol=0, atol=1e-9 * scene.field_max)


@pytest.mark.parametrize(
    ("points", "sigma", "kwargs", "match"),
    [
        (torch.zeros(2, 5), 0.001, {}, r"points must have shape \(B, K, 3\)"),
        (torch.full((1, 4, 3), float("nan")), 0.001, {}, r"points: non-finite value at sample 0, point 0"),
        (None, 0.0, {}, r"sigma must be positive"),
        (None, torch.ones(3), {}, r"sigma must be positive"),
        (None, 0.001, {"mask": torch.tensor([[True, False, False, False]])}, r"mask: sample 0 has 1 valid"),
        (None, 0.001, {"starts": 0}, r"starts must be >= 1"),
    ],
)
def test_bad_input_names_the_field(points, sigma, kwargs, match) -> None:
    scene = Scene.from_config("tip_magnet_planar")
    pts = torch.rand(1, 4, 3, dtype=DT) * 0.01 if points is None else points
    with pytest.raises(ValueError, match=match):
        sensing.fit(scene, pts, sigma, **kwargs)
    with pytest.raises(ValueError, match=r"fit\.bogus: unknown key"):
        sensing.FitOptions.from_mapping({"bogus": 1})
    assert math.isfinite(sensing.FitOptions.from_mapping({"starts": 1}).ftol)
