"""Hessian representations used by the Newton solver: dense, and the structured planar chain.

The Newton step needs ``(H + μ K)⁻¹ g`` with a positive-definiteness verdict, ``vᵀ H v`` and, rarely
(indefinite samples, final eigenvalue), the dense matrix. A planar scene whose loads do not couple
elements (uniform field, tip force, gravity) has ``H = K + Lᵀ diag(σ) L`` with ``L`` the lower
triangular matrix of ones (``H_ij = K_i δ_ij + s_{max(i, j)}``, ``σ_k = s_k − s_{k+1}``); with
``z = L x`` the system becomes symmetric tridiagonal,
``(L⁻ᵀ K L⁻¹ + diag σ) z = L⁻ᵀ b``, solved in O(N) by an LDLᵀ sweep whose pivots decide
positive-definiteness (``H`` and the tridiagonal matrix are congruent).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import Tensor

__all__ = ["ChainHessian", "DenseHessian", "HessianOperator", "aligned", "eigh", "eigvalsh"]

_ALIGN = 4
"""LAPACK's batched kernels round differently depending on each matrix's memory alignment (seen for
``eigh``/``eigvalsh``/``cholesky_solve`` with n = 7, 21, 63): matrices are padded to a multiple of 4
rows so that every matrix of a batch starts 64-byte aligned and results never depend on the batch."""


def aligned(matrix: Tensor, fill: Tensor | float = 1.0) -> Tensor:
    """Pad ``(B, n, n)`` to ``(B, m, m)``, ``m = ⌈n/4⌉·4``, with a decoupled diagonal ``fill (B,)``."""
    n = matrix.shape[-1]
    m = -(-n // _ALIGN) * _ALIGN
    if m == n:
        return matrix
    out = matrix.new_zeros(matrix.shape[0], m, m)
    out[:, :n, :n] = matrix
    idx = torch.arange(n, m, device=matrix.device)
    out[:, idx, idx] = torch.as_tensor(fill, dtype=matrix.dtype, device=matrix.device).reshape(-1, 1)
    return out


def _above_spectrum(matrix: Tensor) -> Tensor:
    """A value above every eigenvalue (Gershgorin), per matrix ``(B,)``."""
    return matrix.abs().sum(-1).amax(-1) + 1.0


def eigh(matrix: Tensor) -> tuple[Tensor, Tensor]:
    """Batch-independent ``torch.linalg.eigh`` of ``(B, n, n)``: eigenvalues ``(B, n)`` ascending, vectors."""
    n = matrix.shape[-1]
    lam, vec = torch.linalg.eigh(aligned(matrix, _above_spectrum(matrix)))
    return lam[:, :n], vec[:, :n, :n]


def eigvalsh(matrix: Tensor) -> Tensor:
    """Batch-independent ``torch.linalg.eigvalsh`` of ``(B, n, n)``, ascending ``(B, n)``."""
    n = matrix.shape[-1]
    return torch.linalg.eigvalsh(aligned(matrix, _above_spectrum(matrix)))[:, :n]


class HessianOperator:
    """Interface of a batch of symmetric Hessians ``(B, n, n)``."""

    def solve_shifted(self, rhs: Tensor, shift: Tensor, k: Tensor) -> tuple[Tensor, Tensor]:
        """Solve ``(H + shift_b diag(k)) x = rhs``; returns ``(x (B, n), positive_definite (B,))``."""
        raise NotImplementedError

    def quadratic(self, v: Tensor) -> Tensor:
        """``vᵀ H v`` per sample ``(B,)``."""
        raise NotImplementedError

    def dense(self) -> Tensor:
        """The matrices ``(B, n, n)``."""
        raise NotImplementedError

    def select(self, index: Tensor) -> HessianOperator:
        """The samples ``index``."""
        raise NotImplementedError

    def isfinite(self) -> Tensor:
        """Per-sample finiteness ``(B,)``."""
        raise NotImplementedError


class DenseHessian(HessianOperator):
    """Dense matrices, Cholesky-factored."""

    def __init__(self, matrix: Tensor) -> None:
        self.matrix = matrix

    def solve_shifted(self, rhs: Tensor, shift: Tensor, k: Tensor) -> tuple[Tensor, Tensor]:
        n = rhs.shape[-1]
        shifted = aligned(self.matrix + torch.diag_embed(shift[:, None] * k))
        chol, info = torch.linalg.cholesky_ex(shifted)
        padded = rhs.new_zeros(rhs.shape[0], shifted.shape[-1], 1)
        padded[:, :n, 0] = rhs
        return torch.cholesky_solve(padded, chol)[:, :n, 0], info == 0

    def quadratic(self, v: Tensor) -> Tensor:
        # elementwise, not ``matrix @ v``: a batch of one would take a different BLAS kernel (gemv) and
        # change the last bits, making results depend on the batch composition
        return (v * (self.matrix * v[:, None, :]).sum(-1)).sum(-1)

    def dense(self) -> Tensor:
        return self.matrix

    def select(self, index: Tensor) -> DenseHessian:
        return DenseHessian(self.matrix[index])

    def isfinite(self) -> Tensor:
        return torch.isfinite(self.matrix.sum((-1, -2)))  # a NaN or an inf anywhere spoils the sum


class ChainHessian(HessianOperator):
    """``H = diag(k + c) + Lᵀ diag(σ) L`` for a planar chain without coupled loads.

    Args:
        k: joint stiffness ``(n,)``.
        s: ``s_j`` of the geometric term, ``H_ij = (k_i + c_i) δ_ij + s_{max(i, j)}``, ``(B, n)``.
        local: per-sample diagonal ``c`` of local loads ``(B, n)`` (None: zero).
    """

    def __init__(self, k: Tensor, s: Tensor, local: Tensor | None = None) -> None:
        self.k = k
        self.s = s
        self.local = local

    @property
    def diagonal(self) -> Tensor:
        """``k + c``, ``(n,)`` or ``(B, n)``."""
        return self.k if self.local is None else self.k + self.local

    @property
    def sigma(self) -> Tensor:
        return self.s - torch.cat((self.s[:, 1:], torch.zeros_like(self.s[:, :1])), dim=1)

    def solve_shifted(self, rhs: Tensor, shift: Tensor, k: Tensor) -> tuple[Tensor, Tensor]:
        stiff = self.diagonal + shift[:, None] * k[None, :]  # (B, n)
        nxt = torch.cat((stiff[:, 1:], torch.zeros_like(stiff[:, :1])), dim=1)
        diag = stiff + nxt + self.sigma
        off = -nxt[:, :-1]  # coupling of z_i and z_{i+1}
        c = rhs - torch.cat((rhs[:, 1:], torch.zeros_like(rhs[:, :1])), dim=1)  # L⁻ᵀ b
        piv, zt = _tridiagonal_ldlt(diag, off, c)
        pd = (piv > 0).all(-1)
        x = zt - torch.cat((torch.zeros_like(zt[:, :1]), zt[:, :-1]), dim=1)  # L⁻¹ z
        return x, pd

    def quadratic(self, v: Tensor) -> Tensor:
        z = v.cumsum(1)
        return (self.diagonal * v * v).sum(-1) + (self.sigma * z * z).sum(-1)

    def dense(self) -> Tensor:
        n = self.s.shape[1]
        idx = torch.arange(n, device=self.s.device)
        return self.s[:, torch.maximum(idx[:, None], idx[None, :])] + torch.diag_embed(
            self.diagonal.expand_as(self.s)
        )

    def select(self, index: Tensor) -> ChainHessian:
        return ChainHessian(self.k, self.s[index], None if self.local is None else self.local[index])

    def isfinite(self) -> Tensor:
        finite = torch.isfinite(self.s).all(-1)
        return finite if self.local is None else finite & torch.isfinite(self.local).all(-1)


def _tridiagonal_ldlt(diag: Tensor, off: Tensor, rhs: Tensor) -> tuple[Tensor, Tensor]:
    """Pivots ``(B, n)`` of the LDLᵀ factorisation of the symmetric tridiagonal matrices with diagonal
    ``diag (B, n)`` and off-diagonal ``off (B, n-1)``, and the solution ``(B, n)`` for ``rhs (B, n)``.

    The recurrences run along the chain on joint-major copies (one contiguous row of B values per joint);
    on the CPU in numpy, whose per-call overhead is a fraction of torch's (the elementwise IEEE operations,
    and so the results, are the same).
    """
    cpu = diag.device.type == "cpu"
    d, o, c = (x.t().contiguous() for x in (diag, off, rhs))
    if not cpu:
        piv_t, z_t = _ldlt_recurrences(torch, d, o, c)
        return piv_t.t(), z_t.t()
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):  # like torch: inf/NaN, no warning
        piv, z = _ldlt_recurrences(np, d.numpy(), o.numpy(), c.numpy())
    return torch.from_numpy(piv).t(), torch.from_numpy(z).t()


def _ldlt_recurrences(lib: Any, d: Any, o: Any, c: Any) -> tuple[Any, Any]:
    """The forward (pivots, L⁻¹c) and backward sweeps on joint-major ``(n, B)`` arrays of ``lib``."""
    n = d.shape[0]
    piv, y, ratio, z = lib.empty_like(d), lib.empty_like(c), lib.empty_like(o), lib.empty_like(c)
    piv[0], y[0] = d[0], c[0]
    for i in range(1, n):
        ratio[i - 1] = o[i - 1] / piv[i - 1]
        piv[i] = d[i] - ratio[i - 1] * o[i - 1]
        y[i] = c[i] - ratio[i - 1] * y[i - 1]
    z[n - 1] = y[n - 1] / piv[n - 1]
    for i in range(n - 2, -1, -1):
        z[i] = y[i] / piv[i] - ratio[i] * z[i + 1]
    return piv, z
