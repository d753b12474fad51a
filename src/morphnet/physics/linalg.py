"""Small batched linear algebra whose results do not depend on the batch composition.

Matrix–vector products of tiny matrices are written elementwise (a batch of one would otherwise take a
different BLAS kernel), and Cholesky solves go through :func:`morphnet.physics.hessian.aligned` padding
(LAPACK's batched kernels round differently with each matrix's memory alignment) on one thread
(:func:`morphnet.physics.hessian.one_thread`: results independent of ``torch.set_num_threads``).
"""

from __future__ import annotations

import torch
from torch import Tensor

from morphnet.physics.hessian import aligned, one_thread

__all__ = ["mm", "mv", "spd_solve"]


def mv(matrix: Tensor, vector: Tensor) -> Tensor:
    """``(B, n, m) · (B, m) → (B, n)``."""
    return (matrix * vector[:, None, :]).sum(-1)


def mm(a: Tensor, b: Tensor) -> Tensor:
    """``(B, n, k) · (B, k, m) → (B, n, m)``."""
    return (a[:, :, :, None] * b[:, None, :, :]).sum(2)


def spd_solve(matrix: Tensor, rhs: Tensor) -> tuple[Tensor, Tensor]:
    """Solve ``M x = rhs`` for symmetric positive-definite ``M (B, n, n)``, ``rhs (B, n)`` or
    ``(B, n, r)``; returns ``x`` (NaN where ``M`` is not positive definite) and the flags ``(B,)``."""
    n = matrix.shape[-1]
    padded = aligned(matrix)
    b = rhs if rhs.ndim == 3 else rhs[..., None]
    full = b.new_zeros(b.shape[0], padded.shape[-1], b.shape[2])
    full[:, :n] = b
    with one_thread():
        chol, info = torch.linalg.cholesky_ex(padded)
        x = torch.cholesky_solve(full, chol)[:, :n]
    pd = info == 0
    x = torch.where(pd[:, None, None], x, torch.full_like(x, float("nan")))
    return (x if rhs.ndim == 3 else x[..., 0]), pd
