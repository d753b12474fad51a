"""The structured chain Hessians (planar tridiagonal, semiseparable) against dense matrices: solves, positive
definiteness, quadratic forms, smallest scaled eigenvalues; the numpy (CPU) and torch (GPU) sweeps."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from morphnet.physics.hessian import ChainHessian, SemiseparableHessian, _ldlt_recurrences


@pytest.mark.parametrize("n", [1, 2, 20, 400])
def test_chain_solve_matches_dense(n: int) -> None:
    g = torch.Generator().manual_seed(n)
    k = torch.rand(n, generator=g, dtype=torch.float64) + 0.5
    s = torch.randn(7, n, generator=g, dtype=torch.float64) * 0.2
    rhs = torch.randn(7, n, generator=g, dtype=torch.float64)
    shift = torch.rand(7, generator=g, dtype=torch.float64)
    h = ChainHessian(k, s)
    x, pd = h.solve_shifted(rhs, shift, k)
    dense = h.dense() + torch.diag_embed(shift[:, None] * k)
    expected = torch.linalg.solve(dense, rhs)
    torch.testing.assert_close(x, expected, rtol=1e-9, atol=1e-9)
    assert torch.equal(pd, torch.linalg.eigvalsh(dense).min(-1).values > 0)


def test_numpy_and_torch_sweeps_are_bit_identical() -> None:
    g = torch.Generator().manual_seed(0)
    d, o, c = (torch.randn(*shape, generator=g, dtype=torch.float64) for shape in ((30, 5), (29, 5), (30, 5)))
    piv_t, z_t = _ldlt_recurrences(torch, d, o, c)
    piv_n, z_n = _ldlt_recurrences(np, d.numpy(), o.numpy(), c.numpy())
    assert torch.equal(piv_t, torch.from_numpy(piv_n))
    assert torch.equal(z_t, torch.from_numpy(z_n))


def _brute_force(diag: torch.Tensor, left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
    """The matrix ``D + Σ_{i<j} G_iᵀ F_j`` (mirrored) assembled block by block."""
    b, n, d, _ = diag.shape
    out = torch.zeros(b, n * d, n * d, dtype=diag.dtype)
    for i in range(n):
        out[:, i * d : (i + 1) * d, i * d : (i + 1) * d] = diag[:, i]
        for j in range(i + 1, n):
            blk = left[:, i].transpose(-1, -2) @ right[:, j]
            out[:, i * d : (i + 1) * d, j * d : (j + 1) * d] = blk
            out[:, j * d : (j + 1) * d, i * d : (i + 1) * d] = blk.transpose(-1, -2)
    return out


@pytest.mark.parametrize(("n", "d", "r"), [(1, 3, 3), (7, 3, 3), (7, 3, 6), (9, 1, 6), (5, 1, 1), (70, 3, 6)])
def test_semiseparable_solve_quadratic_and_verdict_match_dense(n: int, d: int, r: int) -> None:
    g = torch.Generator().manual_seed(n * 10 + d + r)
    b = 8
    left = torch.randn(b, n, r, d, generator=g, dtype=torch.float64)
    right = torch.randn(b, n, r, d, generator=g, dtype=torch.float64) * (0.3 / n**0.5)
    a = torch.randn(b, n, d, d, generator=g, dtype=torch.float64)
    diag = a @ a.transpose(-1, -2) + 3 * torch.eye(d, dtype=torch.float64)
    h = SemiseparableHessian(diag, left, right)
    full = _brute_force(diag, left, right)
    torch.testing.assert_close(h.dense(), full, rtol=0, atol=1e-12)
    k = torch.rand(n * d, generator=g, dtype=torch.float64) + 0.5
    shift = torch.linspace(-0.5, 4.0, b, dtype=torch.float64)
    rhs = torch.randn(b, n * d, generator=g, dtype=torch.float64)
    x, pd = h.solve_shifted(rhs, shift, k)
    shifted = full + torch.diag_embed(shift[:, None] * k)
    assert torch.equal(pd, torch.linalg.eigvalsh(shifted)[:, 0] > 0)  # Sylvester: the pivots decide
    assert bool(pd.any())
    torch.testing.assert_close(x[pd], torch.linalg.solve(shifted[pd], rhs[pd]), rtol=1e-9, atol=1e-9)
    v = torch.randn(b, n * d, generator=g, dtype=torch.float64)
    torch.testing.assert_close(
        h.quadratic(v), torch.einsum("bi,bij,bj->b", v, full, v), rtol=1e-12, atol=1e-9
    )
    inv = k.rsqrt()
    expected = torch.linalg.eigvalsh(full * inv[:, None] * inv[None, :])[:, 0]
    torch.testing.assert_close(
        h.scaled_min_eigenvalue(k), expected, rtol=0, atol=1e-11
    )  # n·d = 210: the certified bracket by sweeps
    if n * d > 192:  # that bracket never mixes samples: each one alone gives the same bits
        alone = torch.cat([h.select(torch.tensor([i])).scaled_min_eigenvalue(k) for i in range(b)])
        assert torch.equal(alone, h.scaled_min_eigenvalue(k))


def test_semiseparable_min_eigenvalue_of_indefinite_and_clustered_spectra() -> None:
    """Negative, clustered and repeated smallest eigenvalues: the bracket stays certified (λ_min to 1e-11)."""
    g = torch.Generator().manual_seed(5)
    n, d, b = 70, 3, 6
    q = torch.linalg.qr(torch.randn(b, n * d, n * d, generator=g, dtype=torch.float64))[0]
    spectrum = torch.linspace(1.0, 5.0, n * d, dtype=torch.float64).repeat(b, 1)
    spectrum[:, 0] = torch.tensor([-2.0, 1e-9, 0.999999, 1.0, 1.0, -1e-3], dtype=torch.float64)
    full = q @ torch.diag_embed(spectrum) @ q.transpose(-1, -2)
    # exact semiseparable form of any symmetric matrix: r = n·d generators (G_i = rows, F_j = columns)
    blocks = full.reshape(b, n, d, n, d)
    diag = torch.stack([blocks[:, i, :, i, :] for i in range(n)], 1)
    eye = torch.eye(n * d, dtype=torch.float64).reshape(n, d, n * d).transpose(1, 2)
    left = eye[None].expand(b, -1, -1, -1).contiguous()  # G_i = [e rows of joint i]ᵀ
    right = full.reshape(b, n * d, n, d).transpose(1, 2).contiguous()  # F_j = the columns of joint j
    h = SemiseparableHessian(diag, left, right)
    torch.testing.assert_close(h.dense(), full, rtol=0, atol=1e-12)
    k = torch.ones(n * d, dtype=torch.float64)
    torch.testing.assert_close(h.scaled_min_eigenvalue(k), spectrum[:, 0], rtol=0, atol=1e-11)


def test_planar_sturm_bisection_matches_eigvalsh() -> None:
    g = torch.Generator().manual_seed(3)
    n = 25
    k = torch.rand(n, generator=g, dtype=torch.float64) * 10 + 0.1  # a stiffness spread of 100
    scale = torch.logspace(-3, 0.5, 16, dtype=torch.float64)[:, None]
    s = torch.randn(16, n, generator=g, dtype=torch.float64) * scale  # definite and indefinite
    h = ChainHessian(k, s)
    inv = k.rsqrt()
    expected = torch.linalg.eigvalsh(h.dense() * inv[:, None] * inv[None, :])[:, 0]
    assert bool((expected < 0).any()) and bool((expected > 0).any())
    torch.testing.assert_close(h.scaled_min_eigenvalue(k), expected, rtol=0, atol=1e-11)
    f32 = ChainHessian(k.float(), s.float()).scaled_min_eigenvalue(k.float())
    assert f32.dtype == torch.float32
    torch.testing.assert_close(f32.double(), expected, rtol=0, atol=1e-4)
