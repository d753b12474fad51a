"""SO(3) helpers against closed forms and finite differences."""

import torch

from morphnet.physics.so3 import exp_map, exp_trace_derivatives, planar_rotation, right_jacobian, skew

torch.manual_seed(0)


def _vectors(n: int = 64) -> torch.Tensor:
    w = torch.randn(n, 3, dtype=torch.float64)
    scales = torch.logspace(-9, 0.8, n, dtype=torch.float64)  # through the series/closed-form switch
    return w / w.norm(dim=-1, keepdim=True) * scales[:, None]


def test_exp_map_is_rotation_and_matches_matrix_exponential():
    w = _vectors()
    r = exp_map(w)
    eye = torch.eye(3, dtype=torch.float64)
    assert torch.allclose(r @ r.transpose(-1, -2), eye.expand_as(r), atol=1e-14)
    assert torch.allclose(torch.linalg.det(r), torch.ones(len(w), dtype=torch.float64), atol=1e-14)
    assert torch.allclose(r, torch.linalg.matrix_exp(skew(w)), atol=1e-14)


def test_right_jacobian_first_order_identity():
    w = _vectors(32)
    d = torch.randn_like(w) * 1e-7
    lhs = exp_map(w + d)
    rhs = exp_map(w) @ exp_map((right_jacobian(w) @ d[..., None])[..., 0])
    assert (lhs - rhs).abs().max() < 1e-13


def test_trace_derivatives_against_finite_differences():
    w = _vectors(48)
    a = torch.randn(len(w), 3, 3, dtype=torch.float64)
    grad, hess = exp_trace_derivatives(w, a)

    def f(x: torch.Tensor) -> torch.Tensor:
        return (exp_map(x) * a.transpose(-1, -2)).sum((-1, -2))

    eps = 1e-6
    for k in range(3):
        e = torch.zeros(3, dtype=torch.float64)
        e[k] = eps
        fd = (f(w + e) - f(w - e)) / (2 * eps)
        assert torch.allclose(grad[:, k], fd, atol=1e-8)
        gp, _ = exp_trace_derivatives(w + e, a)
        gm, _ = exp_trace_derivatives(w - e, a)
        assert torch.allclose(hess[:, :, k], (gp - gm) / (2 * eps), atol=1e-7)
    assert torch.allclose(hess, hess.transpose(-1, -2), atol=1e-14)


def test_planar_rotation_is_exp_about_y():
    phi = torch.linspace(-7, 7, 29, dtype=torch.float64)
    w = torch.stack((torch.zeros_like(phi), phi, torch.zeros_like(phi)), -1)
    assert torch.allclose(planar_rotation(phi), exp_map(w), atol=1e-14)
    # +z rotates toward +x for positive angles
    assert planar_rotation(torch.tensor(0.1, dtype=torch.float64))[0, 2] > 0
