"""Batched SO(3) helpers: skew matrices, the exponential map, its right Jacobian and second derivatives.

All functions are pure and act on the trailing dimensions, so any leading batch shape works.
Small angles switch to Taylor series (``SERIES_BELOW``) instead of clamping, which keeps values and
derivatives accurate to double precision at and around the identity.
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = [
    "dot",
    "exp_map",
    "exp_tangent",
    "exp_trace_derivatives",
    "matvec",
    "mm",
    "planar_rotation",
    "radial_coefficients",
    "right_jacobian",
    "rotation_coefficients",
    "skew",
]

SERIES_BELOW = 0.25
"""Rotation angle (rad) below which the radial coefficients use Taylor series (error < 1e-13)."""


def dot(a: Tensor, b: Tensor) -> Tensor:
    """``a·b`` over the last axis of broadcasting ``(..., 3)`` vectors, written out: the same bits as
    ``(a * b).sum(-1)`` (a left-to-right sum) without torch's slow reduction over an axis of three."""
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def matvec(a: Tensor, x: Tensor) -> Tensor:
    """``a @ x`` for ``a (..., m, n)`` and ``x (..., n)`` as a broadcast product and sum.

    Batched ``matmul`` picks its BLAS kernel by shape (a batch of one becomes a gemv), which changes the
    last bits; results would then depend on the other samples in the batch. This form does not.
    """
    return (a * x[..., None, :]).sum(-1)


def mm(a: Tensor, b: Tensor) -> Tensor:
    """``a @ b`` for stacks of small matrices ``(..., p, q) @ (..., q, m)`` with broadcast leading axes, as
    one 3-D batched product: torch's 4-D matmul of 3 × 3 matrices is about twice as slow on the CPU."""
    lead = torch.broadcast_shapes(a.shape[:-2], b.shape[:-2])
    a3 = a.expand(*lead, *a.shape[-2:]).reshape(-1, *a.shape[-2:])
    b3 = b.expand(*lead, *b.shape[-2:]).reshape(-1, *b.shape[-2:])
    return torch.bmm(a3, b3).reshape(*lead, a.shape[-2], b.shape[-1])


def skew(w: Tensor) -> Tensor:
    """Skew-symmetric matrix ``[w]×`` with ``[w]× x = w × x``.

    Args:
        w: vectors, shape ``(..., 3)``.

    Returns:
        matrices, shape ``(..., 3, 3)``.
    """
    x, y, z = w.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack((o, -z, y, z, o, -x, -y, x, o), dim=-1).reshape(*w.shape[:-1], 3, 3)


def _series(t2: Tensor, coefficients: tuple[float, ...]) -> Tensor:
    out = torch.full_like(t2, coefficients[-1])
    for c in reversed(coefficients[:-1]):
        out = out * t2 + c
    return out


Radial = tuple[Tensor, Tensor, Tensor, Tensor, Tensor, Tensor, Tensor]


def radial_coefficients(w: Tensor) -> Radial:
    """Radial coefficients of ``Exp`` and their derivatives for rotation vectors ``w (..., 3)``.

    With ``t = |w|``: ``a0 = sin t / t``, ``b0 = (1 - cos t)/t²`` (so ``Exp(w) = I + a0 [w]× + b0 [w]×²``),
    ``a1 = a0'/t``, ``a2 = a1'/t``, ``b1 = b0'/t``, ``b2 = b1'/t`` and ``c0 = (t - sin t)/t³`` (right
    Jacobian). Compute them once and pass them to :func:`exp_map`, :func:`right_jacobian` and
    :func:`exp_trace_derivatives` when several are needed.

    Returns:
        ``(a0, b0, a1, a2, b1, b2, c0)``, each of shape ``(...)``.
    """
    t = torch.linalg.vector_norm(w, dim=-1)
    t2 = t * t
    small = t < SERIES_BELOW
    ts = torch.where(small, torch.ones_like(t), t)  # safe denominator for the closed forms
    s, c = torch.sin(ts), torch.cos(ts)
    inv = 1.0 / ts
    inv2 = inv * inv
    inv3 = inv2 * inv
    closed = (
        s * inv,
        (1 - c) * inv2,
        (ts * c - s) * inv3,
        (3 * s - 3 * ts * c - ts * ts * s) * inv3 * inv2,
        (ts * s - 2 + 2 * c) * inv2 * inv2,
        (ts * ts * c - 5 * ts * s + 8 - 8 * c) * inv3 * inv3,
        (ts - s) * inv3,
    )
    series = (
        _series(t2, (1.0, -1 / 6, 1 / 120, -1 / 5040, 1 / 362880)),
        _series(t2, (1 / 2, -1 / 24, 1 / 720, -1 / 40320, 1 / 3628800)),
        _series(t2, (-1 / 3, 1 / 30, -1 / 840, 1 / 45360, -1 / 3991680)),
        _series(t2, (1 / 15, -1 / 210, 1 / 7560, -1 / 498960)),
        _series(t2, (-1 / 12, 1 / 180, -1 / 6720, 1 / 453600, -1 / 47900160)),
        _series(t2, (1 / 90, -1 / 1680, 1 / 75600, -1 / 5987520)),
        _series(t2, (1 / 6, -1 / 120, 1 / 5040, -1 / 362880)),
    )
    a0, b0, a1, a2, b1, b2, c0 = (torch.where(small, sr, cl) for sr, cl in zip(series, closed, strict=True))
    return a0, b0, a1, a2, b1, b2, c0


def _rodrigues(w: Tensor, a: Tensor, b: Tensor) -> Tensor:
    """``I + a [w]× + b [w]×²`` ``(..., 3, 3)`` written out (``[w]×² = w wᵀ − |w|² I``): a handful of
    elementwise operations instead of batched 3 × 3 products."""
    x, y, z = w.unbind(-1)
    bx, by, bz = b * x, b * y, b * z
    ax, ay, az = a * x, a * y, a * z
    bxy, bxz, byz = bx * y, bx * z, by * z
    return torch.stack(
        (
            1 - by * y - bz * z, bxy - az, bxz + ay,
            bxy + az, 1 - bx * x - bz * z, byz - ax,
            bxz - ay, byz + ax, 1 - bx * x - by * y,
        ),
        dim=-1,
    ).reshape(*w.shape[:-1], 3, 3)  # fmt: skip


def rotation_coefficients(w: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """``(a0, b0, c0)`` of :func:`radial_coefficients` only — what :func:`exp_map` and
    :func:`right_jacobian` need — at a third of the cost."""
    t = torch.linalg.vector_norm(w, dim=-1)
    t2 = t * t
    small = t < SERIES_BELOW
    ts = torch.where(small, torch.ones_like(t), t)
    s, c = torch.sin(ts), torch.cos(ts)
    inv = 1.0 / ts
    inv2 = inv * inv
    a0 = torch.where(small, _series(t2, (1.0, -1 / 6, 1 / 120, -1 / 5040, 1 / 362880)), s * inv)
    b0 = torch.where(small, _series(t2, (1 / 2, -1 / 24, 1 / 720, -1 / 40320, 1 / 3628800)), (1 - c) * inv2)
    c0 = torch.where(small, _series(t2, (1 / 6, -1 / 120, 1 / 5040, -1 / 362880)), (ts - s) * inv2 * inv)
    return a0, b0, c0


def exp_map(w: Tensor, radial: Radial | tuple[Tensor, Tensor, Tensor] | None = None) -> Tensor:
    """Rodrigues' formula ``Exp(w) = I + sin|w|/|w| [w]× + (1 - cos|w|)/|w|² [w]×²``.

    Args:
        w: rotation vectors, shape ``(..., 3)``.
        radial: precomputed :func:`radial_coefficients` (or :func:`rotation_coefficients`) of ``w``.

    Returns:
        rotation matrices, shape ``(..., 3, 3)``.
    """
    a0, b0, *_ = radial if radial is not None else radial_coefficients(w)
    return _rodrigues(w, a0, b0)


def exp_tangent(w: Tensor, radial: Radial | tuple[Tensor, Tensor, Tensor] | None = None) -> Tensor:
    """``Exp(w) e3`` ``(..., 3)``, the third column of :func:`exp_map` (the rotated tangent), computed alone
    (bit for bit that column).

    Args:
        w: rotation vectors, shape ``(..., 3)``.
        radial: precomputed :func:`radial_coefficients` (or :func:`rotation_coefficients`) of ``w``.
    """
    a, b, *_ = radial if radial is not None else rotation_coefficients(w)
    x, y, z = w.unbind(-1)
    bx, by = b * x, b * y
    return torch.stack((bx * z + a * y, by * z - a * x, 1 - bx * x - by * y), dim=-1)


def right_jacobian(w: Tensor, radial: Radial | tuple[Tensor, Tensor, Tensor] | None = None) -> Tensor:
    """Right Jacobian ``J_r(w) = I - (1 - cos|w|)/|w|² [w]× + (|w| - sin|w|)/|w|³ [w]×²``.

    It satisfies ``Exp(w + δ) ≈ Exp(w) Exp(J_r(w) δ)``.

    Args:
        w: rotation vectors, shape ``(..., 3)``.
        radial: precomputed :func:`radial_coefficients` (or :func:`rotation_coefficients`) of ``w``.

    Returns:
        Jacobians, shape ``(..., 3, 3)``.
    """
    _, b0, *_, c0 = radial if radial is not None else radial_coefficients(w)
    return _rodrigues(w, -b0, c0)


def exp_trace_derivatives(w: Tensor, a: Tensor, radial: Radial | None = None) -> tuple[Tensor, Tensor]:
    """Gradient and Hessian of ``f(w) = tr(Exp(w) A)`` with respect to ``w``.

    With ``Exp(w) = I + a0 [w]× + b0 [w]×²`` one has ``f = tr A + a0 (w·c) + b0 (wᵀAw - |w|² tr A)``
    where ``c`` is the axial vector with ``tr([w]× A) = w·c``; the radial coefficients are
    differentiated in closed form (series near zero).

    Args:
        w: rotation vectors, shape ``(..., 3)``.
        a: matrices, shape ``(..., 3, 3)``.
        radial: precomputed :func:`radial_coefficients` of ``w``.

    Returns:
        ``(grad (..., 3), hess (..., 3, 3))``.
    """
    coeffs = radial if radial is not None else radial_coefficients(w)
    a0, b0, a1, a2, b1, b2 = (x[..., None] for x in coeffs[:6])
    c = torch.stack(
        (a[..., 1, 2] - a[..., 2, 1], a[..., 2, 0] - a[..., 0, 2], a[..., 0, 1] - a[..., 1, 0]), dim=-1
    )
    tr = (a[..., 0, 0] + a[..., 1, 1] + a[..., 2, 2])[..., None]
    a_sym = a + a.transpose(-1, -2)
    wc = (w * c).sum(-1, keepdim=True)
    q = (w * matvec(a, w)).sum(-1, keepdim=True) - (w * w).sum(-1, keepdim=True) * tr
    dq = matvec(a_sym, w) - 2 * tr * w
    grad = a0 * c + a1 * wc * w + b0 * dq + b1 * q * w

    eye = torch.eye(3, dtype=w.dtype, device=w.device)
    ww = w[..., :, None] * w[..., None, :]
    m = a1[..., None]
    hess = (
        m * (c[..., :, None] * w[..., None, :] + w[..., :, None] * c[..., None, :])
        + wc[..., None] * (m * eye + a2[..., None] * ww)
        + b0[..., None] * (a_sym - 2 * tr[..., None] * eye)
        + b1[..., None] * (dq[..., :, None] * w[..., None, :] + w[..., :, None] * dq[..., None, :])
        + q[..., None] * (b1[..., None] * eye + b2[..., None] * ww)
    )
    return grad, hess


def planar_rotation(phi: Tensor) -> Tensor:
    """Rotation about +y by ``phi``: maps +z to ``(sin phi, 0, cos phi)``.

    Args:
        phi: angles, shape ``(...)``.

    Returns:
        rotation matrices, shape ``(..., 3, 3)``.
    """
    s, c = torch.sin(phi), torch.cos(phi)
    o, one = torch.zeros_like(phi), torch.ones_like(phi)
    return torch.stack((c, o, s, o, one, o, -s, o, c), dim=-1).reshape(*phi.shape, 3, 3)
