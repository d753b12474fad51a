"""The point-dipole field, its gradient and the force ∇(m·B) against finite differences and magpylib."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from morphnet.physics.loads.field import dipole_field, dipole_field_gradient, dipole_force_hessian

magpylib = pytest.importorskip("magpylib")


def _points(rng: np.random.Generator, n: int = 50) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    r = torch.as_tensor(rng.normal(size=(n, 3)) * 0.1)
    src = torch.as_tensor(rng.normal(size=(n, 3)) * 100.0)
    m = torch.as_tensor(rng.normal(size=(n, 3)) * 1e-3)
    return r, src, m


def test_field_matches_magpylib(rng: np.random.Generator) -> None:
    r, src, _ = _points(rng)
    ours = dipole_field(r, src).numpy()
    for k in range(len(r)):
        ref = magpylib.misc.Dipole(moment=src[k].numpy(), position=(0, 0, 0)).getB(r[k].numpy())
        # magpylib uses the CODATA value of μ0 (1.25663706212e-6), we use 4π·1e-7: 5.5e-10 apart
        assert np.abs(ours[k] - ref).max() <= 1e-9 * np.abs(ref).max()
    # on-axis value of a Ø50×50 mm N52 EPM (112.5 A·m²) at 10 cm
    b = dipole_field(torch.tensor([[0.0, 0.0, 0.1]], dtype=torch.float64), torch.tensor([[0.0, 0.0, 112.5]]))
    assert float(b[0, 2]) == pytest.approx(0.0225, rel=1e-12)


def test_gradient_force_and_force_hessian_by_finite_differences(rng: np.random.Generator) -> None:
    r, src, m = _points(rng)
    grad = dipole_field_gradient(r, src)
    hess = dipole_force_hessian(r, m, src)
    eps = 1e-7
    for k in range(3):
        e = torch.zeros(3, dtype=torch.float64)
        e[k] = eps
        fd_b = (dipole_field(r + e, src) - dipole_field(r - e, src)) / (2 * eps)
        assert torch.allclose(grad[..., k], fd_b, rtol=1e-6, atol=1e-9 * float(grad.abs().max()))
        force = lambda x: (dipole_field_gradient(x, src) @ m[..., None])[..., 0]  # noqa: E731 - ∇(m·B)
        fd_f = (force(r + e) - force(r - e)) / (2 * eps)
        assert torch.allclose(hess[..., k], fd_f, rtol=1e-6, atol=1e-9 * float(hess.abs().max()))
    energy = lambda x: (m * dipole_field(x, src)).sum(-1)  # noqa: E731
    fd_energy = torch.stack(
        [
            (
                energy(r + eps * torch.eye(3, dtype=torch.float64)[k])
                - energy(r - eps * torch.eye(3, dtype=torch.float64)[k])
            )
            / (2 * eps)
            for k in range(3)
        ],
        -1,
    )
    force = (grad @ m[..., None])[..., 0]
    assert torch.allclose(force, fd_energy, rtol=1e-6, atol=1e-9 * float(force.abs().max()))


def test_physical_fields_are_divergence_and_curl_free(rng: np.random.Generator) -> None:
    r, src, _ = _points(rng)
    g = dipole_field_gradient(r, src)
    scale = g.abs().amax((-1, -2))
    assert (g.diagonal(dim1=-2, dim2=-1).sum(-1).abs() / scale).max() < 1e-12  # div B = 0
    assert ((g - g.transpose(-1, -2)).abs().amax((-1, -2)) / scale).max() < 1e-12  # curl B = 0
