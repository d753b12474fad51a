"""Hessian representations used by the Newton solver: dense, and the structured chains.

The Newton step needs ``(H + μ K)⁻¹ g`` with a positive-definiteness verdict, ``vᵀ H v`` and, rarely
(indefinite samples, final eigenvalue), the dense matrix. A planar scene whose loads do not couple
elements (uniform field, tip force, gravity) has ``H = K + Lᵀ diag(σ) L`` with ``L`` the lower
triangular matrix of ones (``H_ij = K_i δ_ij + s_{max(i, j)}``, ``σ_k = s_k − s_{k+1}``); with
``z = L x`` the system becomes symmetric tridiagonal,
``(L⁻ᵀ K L⁻¹ + diag σ) z = L⁻ᵀ b``, solved in O(N) by an LDLᵀ sweep whose pivots decide
positive-definiteness (``H`` and the tridiagonal matrix are congruent).

Every other chain (spatial, or with loads whose gradients depend on the configuration) has a Hessian
``H = blockdiag(D_i) + Σ_{i<j} (G_iᵀ F_j at block (i, j) and its transpose)`` with small generators
(:class:`SemiseparableHessian`): the couplings of joints ``i < j`` factor through the loads distal of
``j``. It is solved in O(N) by eliminating the joints from the tip to the base (the static analogue of the
articulated-body algorithm); the pivots are the Schur complements of that order, so ``H`` is positive
definite exactly when every pivot is (Sylvester's law of inertia).

LAPACK calls (``eigh``, ``eigvalsh``, Cholesky) run on one thread (:func:`one_thread`): MKL's multi-threaded
eigensolver rounds differently with the thread count, which made ``theta`` and ``residual`` of an
indefinite sample depend on ``torch.set_num_threads``. Everything else the solver does is elementwise or
a reduction over a small trailing dimension, computed in the same order on any number of threads.
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Iterator
from typing import Any

import numpy as np
import torch
from torch import Tensor

__all__ = [
    "ChainHessian",
    "DenseHessian",
    "HessianOperator",
    "SemiseparableHessian",
    "UnsymmetricSemiseparable",
    "aligned",
    "eigh",
    "eigvalsh",
    "one_thread",
    "scalar_semiseparable_solve",
]

DENSE_EIGEN_MAX = 192
"""Largest number of unknowns whose scaled smallest eigenvalue is computed densely (``eigvalsh``, O(n³));
larger semiseparable Hessians shrink a certified bracket by O(N) sweeps (shift-and-invert iteration)."""
_EIGEN_ROUNDS = 24
"""Rounds of the shift-and-invert bracket (two sweeps each) before plain bisection takes over."""
_EIGEN_RTOL = 1e-13
"""Relative width (of ``max(1, |λ|)``) at which the bracket of ``λ_min`` is closed."""

_ALIGN = 4
"""LAPACK's batched kernels round differently depending on each matrix's memory alignment (seen for
``eigh``/``eigvalsh``/``cholesky_solve`` with n = 7, 21, 63): matrices are padded to a multiple of 4
rows so that every matrix of a batch starts 64-byte aligned and results never depend on the batch."""


_THREADS_LOCK = threading.Lock()
_THREADS_STATE = {"depth": 0, "saved": 1}


@contextlib.contextmanager
def one_thread() -> Iterator[None]:
    """Run the enclosed LAPACK calls on one intra-op thread, then restore the thread count.

    Multi-threaded MKL ``syevd`` (``torch.linalg.eigh``/``eigvalsh``) returns other last bits with another
    thread count; on one thread the results are the same whatever ``torch.set_num_threads`` says. The
    matrices are small (a few hundred rows at most), so the threads bought little. Re-entrant."""
    with _THREADS_LOCK:
        if _THREADS_STATE["depth"] == 0:
            _THREADS_STATE["saved"] = torch.get_num_threads()
            if _THREADS_STATE["saved"] != 1:
                torch.set_num_threads(1)
        _THREADS_STATE["depth"] += 1
    try:
        yield
    finally:
        with _THREADS_LOCK:
            _THREADS_STATE["depth"] -= 1
            if _THREADS_STATE["depth"] == 0 and _THREADS_STATE["saved"] != 1:
                torch.set_num_threads(_THREADS_STATE["saved"])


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
    padded = aligned(matrix, _above_spectrum(matrix))
    with one_thread():
        lam, vec = torch.linalg.eigh(padded)
    return lam[:, :n], vec[:, :n, :n]


def eigvalsh(matrix: Tensor) -> Tensor:
    """Batch-independent ``torch.linalg.eigvalsh`` of ``(B, n, n)``, ascending ``(B, n)``."""
    n = matrix.shape[-1]
    padded = aligned(matrix, _above_spectrum(matrix))
    with one_thread():
        return torch.linalg.eigvalsh(padded)[:, :n]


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

    def scaled_min_eigenvalue(self, k: Tensor) -> Tensor:
        """``λ_min(K^{-1/2} H K^{-1/2})`` per sample ``(B,)`` for ``K = diag(k)``; finite Hessians only."""
        inv = k.rsqrt()
        return eigvalsh(self.dense() * inv[:, None] * inv[None, :])[:, 0]


class DenseHessian(HessianOperator):
    """Dense matrices, Cholesky-factored."""

    def __init__(self, matrix: Tensor) -> None:
        self.matrix = matrix

    def solve_shifted(self, rhs: Tensor, shift: Tensor, k: Tensor) -> tuple[Tensor, Tensor]:
        n = rhs.shape[-1]
        shifted = aligned(self.matrix + torch.diag_embed(shift[:, None] * k))
        padded = rhs.new_zeros(rhs.shape[0], shifted.shape[-1], 1)
        padded[:, :n, 0] = rhs
        with one_thread():
            chol, info = torch.linalg.cholesky_ex(shifted)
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

    def scaled_min_eigenvalue(self, k: Tensor) -> Tensor:
        """Bisection on Sturm counts: ``H − λK`` is congruent (``z = L x``) to the tridiagonal
        ``(1 − λ) A + diag(σ)`` with ``A = L⁻ᵀ diag(k) L⁻¹``, whose negative LDLᵀ pivots count the eigenvalues
        below ``λ``. The bracket: ``1 − Σ_m |σ_m| Σ_{i≤m} 1/k_i ≤ λ_min ≤ min_i H_ii/k_i``; 60 halvings
        resolve it to rounding."""
        if self.local is not None:  # the local loads' diagonal is part of H, not of the scaling K
            return super().scaled_min_eigenvalue(k)
        # the recurrences divide by pivots that cancel across stiffness contrasts: float64 whatever the
        # Hessian's precision (its float32 entries are exact in float64)
        dtype = self.s.dtype
        sigma, k = self.sigma.double(), k.double()
        nxt = torch.cat((k[1:], k.new_zeros(1)))
        lo = 1.0 - (sigma.abs() * (1.0 / k).cumsum(0)).sum(-1)
        hi = (1.0 + self.s.double() / k).amin(-1)
        a_diag, a_off = (k + nxt), -nxt[:-1]
        cpu = sigma.device.type == "cpu"
        sigma_t = sigma.t().contiguous()
        if cpu:
            with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
                out = _sturm_bisection(
                    np, sigma_t.numpy(), lo.numpy(), hi.numpy(), a_diag.numpy(), a_off.numpy()
                )
            return torch.from_numpy(out).to(dtype)
        return _sturm_bisection(torch, sigma_t, lo, hi, a_diag, a_off).to(dtype)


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


def _sturm_bisection(lib: Any, sigma: Any, lo: Any, hi: Any, a_diag: Any, a_off: Any, steps: int = 60) -> Any:
    """Smallest generalised eigenvalue ``(B,)`` of the pencil ``(A + diag σ, A)`` on joint-major ``σ (n, B)``
    with the bracket ``lo, hi (B,)``, for the tridiagonal ``A`` (``a_diag (n,)``, ``a_off (n−1,)``)."""
    n = sigma.shape[0]
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        scale = 1.0 - mid
        piv = scale * a_diag[0] + sigma[0]
        below = piv < 0
        for i in range(1, n):
            off = scale * a_off[i - 1]
            piv = scale * a_diag[i] + sigma[i] - off * off / piv
            below = below | (piv < 0)
        hi = lib.where(below, mid, hi)
        lo = lib.where(below, lo, mid)
    return 0.5 * (lo + hi)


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


class SemiseparableHessian(HessianOperator):
    """``H = blockdiag(D) + Σ_{i<j} G_iᵀ F_j`` (blocks ``(i, j)``, mirrored below the diagonal) of a chain.

    Args:
        diag: diagonal blocks ``D_i`` ``(B, N, d, d)`` (symmetric).
        left: generators ``G_i`` ``(B, N, r, d)`` of the rows.
        right: generators ``F_j`` ``(B, N, r, d)`` of the columns.
    """

    def __init__(self, diag: Tensor, left: Tensor, right: Tensor) -> None:
        self.diag = diag
        self.left = left
        self.right = right

    def solve_shifted(self, rhs: Tensor, shift: Tensor, k: Tensor) -> tuple[Tensor, Tensor]:
        b, n, d, _ = self.diag.shape
        eye = torch.eye(d, dtype=rhs.dtype, device=rhs.device)
        diag = self.diag + (shift[:, None, None] * k.reshape(1, n, d))[..., None] * eye  # D_i + μ diag(k_i)
        arrays = [x.transpose(0, 1).contiguous() for x in (diag, self.left, self.right, rhs.reshape(b, n, d))]
        return _run_sweep(_semiseparable_sweep, arrays)

    def quadratic(self, v: Tensor) -> Tensor:
        b, n, d, _ = self.diag.shape
        vb = v.reshape(b, n, d)
        own = (vb[..., :, None] * self.diag * vb[..., None, :]).sum((-1, -2, -3))
        fv = (self.right * vb[:, :, None, :]).sum(-1)  # F_j v_j, (B, N, r)
        gv = (self.left * vb[:, :, None, :]).sum(-1)  # G_i v_i
        distal = fv.flip(1).cumsum(1).flip(1) - fv  # Σ_{j > i} F_j v_j
        return own + 2 * (gv * distal).sum((-1, -2))

    def dense(self) -> Tensor:
        b, n, d, _ = self.diag.shape
        # G_iᵀ F_j for every pair: (B, N, 1, d, r, 1) × (B, 1, N, 1, r, d) summed over r
        blocks = (self.left.transpose(-1, -2)[:, :, None, :, :, None] * self.right[:, None, :, None]).sum(-2)
        upper = torch.triu(torch.ones(n, n, dtype=torch.bool, device=self.diag.device), diagonal=1)
        blocks = blocks * upper[None, :, :, None, None].to(blocks.dtype)  # (B, N, N, d, d), i < j
        full = blocks + blocks.permute(0, 2, 1, 4, 3)
        idx = torch.arange(n, device=self.diag.device)
        full[:, idx, idx] = self.diag
        return full.permute(0, 1, 3, 2, 4).reshape(b, n * d, n * d)

    def select(self, index: Tensor) -> SemiseparableHessian:
        return SemiseparableHessian(self.diag[index], self.left[index], self.right[index])

    def scaled_min_eigenvalue(self, k: Tensor) -> Tensor:
        """Dense up to :data:`DENSE_EIGEN_MAX` unknowns; beyond, a bracket ``lo < λ_min ≤ hi`` shrunk by
        O(N) sweeps: ``lo`` is certified by the positive definiteness of ``H − lo K`` (all pivots of the
        elimination), ``hi`` is the Rayleigh quotient of a shift-and-invert iterate ``(H − lo K)⁻¹ K x``.
        Each round tests a point just below ``hi`` (a fraction ``γ`` of the bracket, smaller after every
        success), so a converged iterate closes the bracket in a few rounds; bisection finishes what is
        left after :data:`_EIGEN_ROUNDS`."""
        b, n, d, _ = self.diag.shape
        if n * d <= DENSE_EIGEN_MAX:
            return super().scaled_min_eigenvalue(k)
        kb = k.reshape(n, d)
        kf = k.reshape(1, n * d)
        hi = (self.diag.diagonal(dim1=-2, dim2=-1) / kb).amin((-1, -2))  # Rayleigh quotients of e_i
        rhs = self.diag.new_zeros(b, n * d)
        width = torch.ones_like(hi)
        lo = hi - width
        for _ in range(64):  # widen until H − lo K is positive definite
            pd = self.solve_shifted(rhs, -lo, k)[1]
            if bool(pd.all()):
                break
            width = torch.where(pd, width, 4 * width)
            lo = torch.where(pd, lo, hi - width)

        def closed() -> Tensor:
            return hi - lo <= _EIGEN_RTOL * torch.clamp(hi.abs(), min=1.0)

        x = (1.0 / kf.sqrt()).expand(b, -1)
        gamma = torch.full_like(hi, 0.5)
        for _ in range(_EIGEN_ROUNDS):
            open_ = ~closed()
            if not bool(open_.any()):
                break
            y = self.solve_shifted(kf * x, -lo, k)[0]
            y = y / (kf * y * y).sum(-1, keepdim=True).sqrt()
            rho = self.quadratic(y)  # K-normalised: the Rayleigh quotient, an upper bound of λ_min
            ok = open_ & torch.isfinite(rho)
            hi = torch.where(ok, torch.minimum(hi, rho), hi)
            x = torch.where(ok[:, None], y, x)
            trial = hi - gamma * (hi - lo)
            below = self.solve_shifted(rhs, -trial, k)[1]  # λ_min > trial
            lo = torch.where(open_ & below, trial, lo)
            hi = torch.where(open_ & ~below, trial, hi)
            gamma = torch.where(below, torch.clamp(gamma * 1e-3, min=1e-9), torch.clamp(gamma * 30, max=0.5))
        for _ in range(60):
            open_ = ~closed()
            if not bool(open_.any()):
                break
            mid = 0.5 * (lo + hi)
            pd = self.solve_shifted(rhs, -mid, k)[1]
            lo, hi = torch.where(open_ & pd, mid, lo), torch.where(open_ & ~pd, mid, hi)
        return 0.5 * (lo + hi)

    def isfinite(self) -> Tensor:
        return (
            torch.isfinite(self.diag.sum((-1, -2, -3)))
            & torch.isfinite(self.left.sum((-1, -2, -3)))
            & torch.isfinite(self.right.sum((-1, -2, -3)))
        )


def _small_spd_inverse(lib: Any, s: Any) -> tuple[Any, Any]:
    """Inverses ``(B, d, d)`` of symmetric ``s (B, d, d)``, d ∈ {1, 3}, through their Cholesky factors
    written out elementwise (independent of the batch), and whether each is positive definite ``(B,)``."""
    d = s.shape[-1]
    inv = _zeros(s, tuple(s.shape))
    l00 = lib.sqrt(s[:, 0, 0])
    ok = s[:, 0, 0] > 0
    if d == 1:
        inv[:, 0, 0] = 1.0 / s[:, 0, 0]
        return inv, ok
    l10, l20 = s[:, 1, 0] / l00, s[:, 2, 0] / l00
    p1 = s[:, 1, 1] - l10 * l10
    l11 = lib.sqrt(p1)
    l21 = (s[:, 2, 1] - l20 * l10) / l11
    p2 = s[:, 2, 2] - l20 * l20 - l21 * l21
    l22 = lib.sqrt(p2)
    # L⁻¹ (lower triangular), then S⁻¹ = L⁻ᵀ L⁻¹
    i00, i11, i22 = 1.0 / l00, 1.0 / l11, 1.0 / l22
    i10 = -l10 * i00 * i11
    i21 = -l21 * i11 * i22
    i20 = -(l20 * i00 + l21 * i10) * i22
    inv[:, 0, 0] = i00 * i00 + i10 * i10 + i20 * i20
    inv[:, 1, 1] = i11 * i11 + i21 * i21
    inv[:, 2, 2] = i22 * i22
    inv[:, 0, 1] = inv[:, 1, 0] = i10 * i11 + i20 * i21
    inv[:, 0, 2] = inv[:, 2, 0] = i20 * i22
    inv[:, 1, 2] = inv[:, 2, 1] = i21 * i22
    return inv, ok & (p1 > 0) & (p2 > 0)


def _zeros(like: Any, shape: tuple[int, ...]) -> Any:
    """Zeros of ``shape`` with the dtype (and device) of the numpy array or tensor ``like``."""
    if isinstance(like, Tensor):
        return like.new_zeros(shape)
    return np.zeros(shape, dtype=like.dtype)


def _run_sweep(sweep: Any, arrays: list[Tensor]) -> tuple[Tensor, Tensor]:
    """``sweep(lib, *arrays)`` on link-major arrays (the last the right-hand side ``(N, B, d)``): in torch off
    the CPU, in numpy on it (its small per-link operations cost a fraction of torch's). Returns the solution
    ``(B, N·d)`` and the sweep's positive-definiteness flags ``(B,)``."""
    n, b, d = arrays[-1].shape
    if arrays[-1].device.type != "cpu":
        x, pd = sweep(torch, *arrays)
        return x.transpose(0, 1).reshape(b, n * d), pd
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        x_np, pd_np = sweep(np, *(a.numpy() for a in arrays))
    return torch.from_numpy(x_np).transpose(0, 1).reshape(b, n * d), torch.from_numpy(pd_np)


def _semiseparable_sweep(lib: Any, diag: Any, left: Any, right: Any, rhs: Any) -> tuple[Any, Any]:
    """Solve ``H x = rhs`` on joint-major arrays (``diag (N, B, d, d)``, ``left``/``right (N, B, r, d)``,
    ``rhs (N, B, d)``): eliminate joints from the tip (``σ_i = Σ_{j>i} F_j x_j = M_i π_{i+1} + c_i`` with
    ``π_i = Σ_{j<i} G_j x_j``), then substitute from the base. Returns ``x (N, B, d)`` and whether every
    pivot ``S_i = D_i + G_iᵀ M_i G_i`` is positive definite ``(B,)``.

    Small products are stacked matrix products (numpy's are computed matrix by matrix, so a sample's
    result does not depend on the others)."""
    n, b, r, _ = left.shape
    m, c = _zeros(rhs, (b, r, r)), _zeros(rhs, (b, r, 1))
    ys, qs = [], []
    pd = rhs[0, :, 0] == rhs[0, :, 0]  # all True, NaN aside
    for i in range(n - 1, -1, -1):
        g_t = left[i].swapaxes(-1, -2)  # G_iᵀ, (B, d, r)
        gtm = g_t @ m
        piv = diag[i] + gtm @ left[i]
        inv, ok = _small_spd_inverse(lib, 0.5 * (piv + piv.swapaxes(-1, -2)))
        pd = pd & ok
        e = right[i].swapaxes(-1, -2) + gtm  # E_i = F_iᵀ + G_iᵀ M_i, (B, d, r)
        y_i = inv @ (rhs[i][..., None] - g_t @ c)  # (B, d, 1)
        q_i = inv @ e  # (B, d, r)
        ys.append(y_i)
        qs.append(q_i)
        e_t = e.swapaxes(-1, -2)
        m = m - e_t @ q_i
        c = c + e_t @ y_i
    x = _zeros(rhs, tuple(rhs.shape))
    pi = _zeros(rhs, (b, r, 1))
    for i in range(n):
        x_i = ys[n - 1 - i] - qs[n - 1 - i] @ pi
        x[i] = x_i[..., 0]
        pi = pi + left[i] @ x_i
    return x, pd


class UnsymmetricSemiseparable:
    """``A = blockdiag(D) + Σ_{j<i} U_jᵀ V_i + Σ_{j>i} P_jᵀ Q_i`` (blocks ``(j, i)``) of a chain: the
    unsymmetric analogue of :class:`SemiseparableHessian` (the dynamics' exact Newton matrix).

    Args:
        diag: diagonal blocks ``(B, N, d, d)``.
        upper: generators ``(U, V)`` ``(B, N, r_u, d)`` of the strictly upper blocks.
        lower: generators ``(P, Q)`` ``(B, N, r_l, d)`` of the strictly lower blocks.
    """

    def __init__(self, diag: Tensor, upper: tuple[Tensor, Tensor], lower: tuple[Tensor, Tensor]) -> None:
        self.diag = diag
        self.upper = upper
        self.lower = lower

    def solve(self, rhs: Tensor) -> tuple[Tensor, Tensor]:
        """``A⁻¹ rhs`` ``(B, N·d)`` by the O(N) elimination of :func:`_unsymmetric_sweep` and whether every
        pivot's symmetric part is positive definite ``(B,)`` (so is that of ``A`` where it is symmetric)."""
        b, n, d, _ = self.diag.shape
        arrays = [
            x.transpose(0, 1).contiguous()
            for x in (self.diag, *self.upper, *self.lower, rhs.reshape(b, n, d))
        ]
        return _run_sweep(_unsymmetric_sweep, arrays)

    def dense(self) -> Tensor:
        b, n, d, _ = self.diag.shape
        (u, v), (p, q) = self.upper, self.lower
        up = (u.transpose(-1, -2)[:, :, None, :, :, None] * v[:, None, :, None]).sum(-2)  # (B, N, N, d, d)
        lo = (p.transpose(-1, -2)[:, :, None, :, :, None] * q[:, None, :, None]).sum(-2)
        ones = torch.ones(n, n, dtype=torch.bool, device=self.diag.device)
        full = torch.where(torch.triu(ones, 1)[None, :, :, None, None], up, lo)
        idx = torch.arange(n, device=self.diag.device)
        full[:, idx, idx] = self.diag
        return full.permute(0, 1, 3, 2, 4).reshape(b, n * d, n * d)


def _unsymmetric_sweep(lib: Any, diag: Any, u: Any, v: Any, p: Any, q: Any, rhs: Any) -> tuple[Any, Any]:
    """Solve ``A x = rhs`` for :class:`UnsymmetricSemiseparable` on joint-major arrays (``diag (N, B, d, d)``,
    generators ``(N, B, r, d)``, ``rhs (N, B, d)``): from the base, with ``f_j = Σ_{i<j} Q_i x_i = φ_j +
    Γ_j g_{j−1}`` and ``g_j = Σ_{i>j} V_i x_i``, row ``j`` gives ``x_j = α_j + β_j g_j`` with the pivot
    ``Π_j = D_j + P_jᵀ Γ_j V_j``, ``α_j = Π_j⁻¹ (b_j − P_jᵀ φ_j)``, ``β_j = −Π_j⁻¹ (P_jᵀ Γ_j + U_jᵀ)``, then
    ``φ += γ_j α_j``, ``Γ += γ_j β_j`` (``γ_j = Γ_j V_j + Q_j``); from the tip ``x_j = α_j + β_j g_j``,
    ``g_{j−1} = g_j + V_j x_j``. Returns ``x (N, B, d)`` and whether the symmetric part of every pivot is
    positive definite ``(B,)``."""
    n, b, ru, _ = u.shape
    rl = p.shape[2]
    phi, gam = _zeros(rhs, (b, rl, 1)), _zeros(rhs, (b, rl, ru))
    alphas, betas = [], []
    pd = rhs[0, :, 0] == rhs[0, :, 0]  # all True, NaN aside
    for j in range(n):
        p_t = p[j].swapaxes(-1, -2)  # (B, d, r_l)
        ptg = p_t @ gam
        piv = diag[j] + ptg @ v[j]
        _, ok = _small_spd_inverse(lib, 0.5 * (piv + piv.swapaxes(-1, -2)))
        pd = pd & ok
        inv = _small_inverse(piv)
        alpha = inv @ (rhs[j][..., None] - p_t @ phi)
        beta = -(inv @ (ptg + u[j].swapaxes(-1, -2)))
        gamma = gam @ v[j] + q[j]
        phi = phi + gamma @ alpha
        gam = gam + gamma @ beta
        alphas.append(alpha)
        betas.append(beta)
    x = _zeros(rhs, tuple(rhs.shape))
    g = _zeros(rhs, (b, ru, 1))
    for j in range(n - 1, -1, -1):
        x_j = alphas[j] + betas[j] @ g
        x[j] = x_j[..., 0]
        g = g + v[j] @ x_j
    return x, pd


def _small_inverse(a: Any) -> Any:
    """Inverses ``(B, d, d)`` of ``a (B, d, d)``, d ∈ {1, 3}, by the adjugate written out elementwise."""
    inv = _zeros(a, tuple(a.shape))
    if a.shape[-1] == 1:
        inv[:, 0, 0] = 1.0 / a[:, 0, 0]
        return inv
    for r in range(3):
        for c in range(3):
            r1, r2, c1, c2 = (c + 1) % 3, (c + 2) % 3, (r + 1) % 3, (r + 2) % 3
            inv[:, r, c] = a[:, r1, c1] * a[:, r2, c2] - a[:, r1, c2] * a[:, r2, c1]
    det = a[:, 0, 0] * inv[:, 0, 0] + a[:, 0, 1] * inv[:, 1, 0] + a[:, 0, 2] * inv[:, 2, 0]
    return inv / det[:, None, None]


def scalar_semiseparable_solve(
    diag: Tensor, left: Tensor, right: Tensor, rhs: Tensor
) -> tuple[Tensor, Tensor]:
    """Solve ``H x = rhs`` for the semiseparable ``H`` of a chain with one coordinate per joint
    (``H_ii = diag_i``, ``H_ij = g_i·f_j`` for ``i < j``): ``diag (B, N)``, ``left``/``right (B, N, r)``,
    ``rhs (B, N)``. The elimination of :func:`_semiseparable_sweep` written elementwise on joint- and
    generator-major arrays (on the CPU in numpy), several times faster for ``d = 1``. Returns ``x (B, N)``
    and whether every pivot is positive ``(B,)``."""
    d, c = (x.t().contiguous() for x in (diag, rhs))
    g, f = (x.permute(1, 2, 0).contiguous() for x in (left, right))  # (N, r, B)
    if rhs.device.type != "cpu":
        x, pd = _scalar_sweep(torch, d, g, f, c)
        return x.t(), pd
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        x_np, pd_np = _scalar_sweep(np, d.numpy(), g.numpy(), f.numpy(), c.numpy())
    return torch.from_numpy(x_np).t(), torch.from_numpy(pd_np)


def _scalar_sweep(lib: Any, diag: Any, left: Any, right: Any, rhs: Any) -> tuple[Any, Any]:
    """:func:`scalar_semiseparable_solve` on ``diag (N, B)``, ``left``/``right (N, r, B)``, ``rhs (N, B)``."""
    n, r, b = left.shape
    m, c = _zeros(rhs, (r, r, b)), _zeros(rhs, (r, b))
    ys, qs = [], []
    pd = rhs[0] == rhs[0]
    for i in range(n - 1, -1, -1):
        g = left[i]
        gtm = (g[:, None, :] * m).sum(0)  # gᵀ M, (r, B)
        piv = diag[i] + (gtm * g).sum(0)
        pd = pd & (piv > 0)
        e = right[i] + gtm
        inv = 1.0 / piv
        y_i = inv * (rhs[i] - (g * c).sum(0))
        q_i = inv * e
        ys.append(y_i)
        qs.append(q_i)
        m = m - e[:, None, :] * q_i[None, :, :]
        c = c + e * y_i
    x = _zeros(rhs, tuple(rhs.shape))
    pi = _zeros(rhs, (r, b))
    for i in range(n):
        x_i = ys[n - 1 - i] - (qs[n - 1 - i] * pi).sum(0)
        x[i] = x_i
        pi = pi + left[i] * x_i
    return x, pd
