"""Fused planar dynamics: the midpoint steps of :mod:`morphnet.dynamics.simulate` as one compiled kernel per
sample, looped over the batch (each sample alone, so its motion never depends on the batch).

Physics (docs/physics.md §8.6). The loads' energy, gradient and Hessian are the statics kernel's
(:func:`morphnet.physics.fused.evaluate_loads`, every planar load it covers). Inertia and drag are written in
the links' absolute angles ``φ_l = Σ_{j ≤ l} θ_j`` (``φ = Lθ``, ``L`` the lower-triangular ones). Every lumped
element (:func:`~morphnet.dynamics.inertia.lumped`) lies on its link's axis, at ``a_e`` from the link's base,
so ``∂y_e/∂φ_l = λ_el n(φ_l)`` with ``λ = ℓ_l`` for the links before the element's, ``a_e`` on its own link,
and the kinetic energy is ``½ Σ_lm μ_lm cos(φ_l − φ_m) φ̇_l φ̇_m`` with constants

    μ_ll = A_l = Σ_{e on l} m_e a_e² + J_l + ℓ_l² P_l,   μ_lm = ℓ_min(l,m) B_max(l,m),
    B_l = Σ_{e on l} m_e a_e + ℓ_l P_l

(``J_l`` the link's rotary inertia, ``P_l`` the mass beyond link ``l``). Lagrange's equations give the
inertial force ``Q_l = Σ_m μ_lm [cos(φ_l − φ_m) φ̈_m + sin(φ_l − φ_m) φ̇_m²]`` (the Coriolis and centrifugal
terms are the sine part), evaluated in O(N) by prefix and suffix sums; drag is the same form with the drag
coefficients and ``φ̇`` in place of ``φ̈`` (no sine part). The joint-space force is ``Lᵀ Q``.

Newton matrix: the exact Jacobian ``2 ∂R/∂θ_{n+1}`` of the midpoint residual,
``4M/h² + (2/h)(C + ∂c/∂θ̇) + H + ∂(M θ̈ + c + C_f θ̇)/∂θ``, so a step converges quadratically (2–3
iterations from the predictor, also for fast motions). In the angles ``φ`` it reads, for ``l ≠ m`` with
``Δ = φ_l − φ_m``,

    J̃_lm = μ_lm [(4/h² − φ̇_m²) cos Δ + (4 φ̇_m / h + φ̈_m) sin Δ] + μᶜ_lm [(2/h) cos Δ + φ̇_m sin Δ],

the diagonal ``4A_l/h² + 2Aᶜ_l/h`` minus the row sum of the configuration part, plus ``Dᵀ(H + (2/h)τK)D``
(``D = L⁻¹``; the chain form of ``H`` is ``diag(σ)`` there, ``σ_l = s_l − s_{l+1}``). It is not symmetric
(the gyroscopic part). Expanding ``cos Δ`` and ``sin Δ`` makes its upper and lower triangles of rank 2 (4 with
drag): in joint coordinates a diagonal plus semiseparable matrix, eliminated in O(N) (:func:`_factor`); with
a coupled load (an EPM: the dense form of ``H``) it is assembled and factored densely by LU. Neither pivots:
a pivot that is not positive halves the step, as the torch path's indefinite matrix does. The matrix is
rebuilt every :attr:`~morphnet.dynamics.simulate.SimulationOptions.refresh` iterations like the torch
path's, and the iteration stops by the same rule. The predictor is chosen per sample (docs/physics.md §8.6).

Scope: the scenes :func:`morphnet.physics.fused.supports` covers (planar; dead loads, point dipoles,
parallel tendons; those with point dipoles up to :data:`JOINTS_MAX` joints under ``auto``), CPU; ``auto``
also needs float64. Everything else runs the torch path.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch import Tensor

from morphnet.dynamics.inertia import Lumped
from morphnet.physics import fused as statics
from morphnet.physics.fused import ENERGY, HESSIAN
from morphnet.physics.fused import dense_hessian as _dense_hessian
from morphnet.physics.fused import evaluate_loads as _evaluate
from morphnet.physics.fused import workspace as _workspace
from morphnet.util.jit import FALSE, TRUE
from morphnet.util.jit import jit as _jit
from morphnet.util.jit import leaf as _leaf

if TYPE_CHECKING:
    from morphnet.physics.scene import Scene

__all__ = [
    "JOINTS_MAX",
    "QUADRATIC_RHO",
    "attempt_fused",
    "attempts",
    "constants",
    "drive",
    "inertia_fused",
    "jit_linear",
    "newton_converged",
    "run_fused",
    "selected",
    "structured_solve_fused",
    "supports",
    "system_fused",
]

JOINTS_MAX = 64
"""Most joints for which ``backend="auto"`` takes the fused path on a scene with a coupled load (an EPM),
whose Newton matrix the kernel factors densely (O(N³)); chain-form scenes are O(N) at any size. Measured on
epm_planar (20 samples, one thread, CPU time): the kernel 79× the torch path at N = 20, 10× at N = 64, 3.2×
at N = 128 — a margin kept for larger batches, where the torch path gains."""

_FAILED = 2
_HALVED = 1


LINEAR_FLAGS = {"reassoc", "contract", "nsz", "arcp"}
"""numba's fast-math flags of the Newton matrices and their solves (:func:`jit_linear`)."""


def jit_linear(fn: Any) -> Any:
    """:func:`~morphnet.physics.fused._jit` allowing reassociation and fused multiply-adds (the Newton
    matrix and its solves: they set the iteration's path, not its converged state; NaN and infinity keep
    their IEEE meaning)."""
    if statics._numba is None:
        return fn
    return statics._numba.njit(cache=True, fastmath=LINEAR_FLAGS, error_model="numpy", nogil=True)(fn)


def leaf_linear(fn: Any) -> Any:
    """:func:`jit_linear` without reference counting (:func:`morphnet.util.jit.leaf`: a function that neither
    allocates nor returns arrays)."""
    return _leaf(fn, fastmath=LINEAR_FLAGS)


def supports(scene: Scene) -> str | None:
    """None when the fused dynamics covers ``scene``, else the reason it does not."""
    return statics.supports(scene)


def constants(scene: Scene, el: Lumped) -> np.ndarray:
    """The inertia constants ``(4, N)``: ``A, B`` of the masses and ``Aᶜ, Bᶜ`` of the drag coefficients for
    links ``1..N`` (the clamped link 0 does not move)."""
    ll = scene.discretisation.link_lengths / scene.length
    n = scene.n_joints
    if np.any(el.offsets[:, :2] != 0):
        raise ValueError("fused dynamics: lumped elements off the link axes")
    a = el.offsets[:, 2]
    out = np.zeros((4, n))
    for row, (w, spin) in enumerate(((el.mass, el.transverse), (el.drag, el.spin_drag))):
        first = np.bincount(el.links, w * a, n + 1)
        second = np.bincount(el.links, w * a * a, n + 1) + spin
        beyond = np.concatenate((np.cumsum(np.bincount(el.links, w, n + 1)[::-1])[::-1][1:], [0.0]))
        out[2 * row] = (second + ll**2 * beyond)[1:]
        out[2 * row + 1] = (first + ll * beyond)[1:]
    return out


# --------------------------------------------------------------------------------------------- kernels

TAYLOR, EXTRAPOLATED = np.int64(0), np.int64(1)
"""The step predictors (``mode`` of :func:`_step`), typed as plain ``int64``
(:data:`morphnet.util.jit.TRUE`)."""

QUADRATIC_RHO = 0.1
"""Two successive exact-Newton corrections (each with a matrix built at its own iterate) that contract below
this are taken to be in Newton's quadratic regime: the error left after the last one is estimated as
``ρ²|δ_k|`` instead of the contracting iteration's ``ρ/(1 − ρ)|δ_k|`` (docs/physics.md §8.3)."""


@_jit
def newton_converged(big, rho, newton, tol):
    """Whether a step's Newton iteration has converged after a correction of largest entry ``big`` whose
    contraction against the one before is ``rho``: the correction, or the error left after it, is below
    ``tol``; ``newton``: both corrections were exact-Newton ones (:data:`QUADRATIC_RHO`)."""
    if big < tol:
        return True
    if rho >= 1.0:
        return False
    if newton and rho < QUADRATIC_RHO:
        return rho * rho * big < tol
    return rho * big < tol * (1.0 - rho)


@_jit
def _inertial(cs, sn, ll, inert, w, al, damped, out):
    """``Q + Q_f`` in the angles ``φ`` ``out (N,)`` for link rates ``w`` and accelerations ``al`` ``(N,)``."""
    n = w.shape[0]
    a_m, b_m, a_d, b_d = inert[0], inert[1], inert[2], inert[3]
    sx = 0.0
    sy = 0.0
    dx = 0.0
    dy = 0.0
    for l in range(n - 1, -1, -1):  # Σ_{m > l} B_m (X_m, Y_m)
        c, s, ln = cs[l + 1], sn[l + 1], ll[l + 1]
        out[l] = ln * (c * (sx + dx) + s * (sy + dy))
        w2 = w[l] * w[l]
        sx += b_m[l] * (c * al[l] - s * w2)
        sy += b_m[l] * (s * al[l] + c * w2)
        if damped:
            dx += b_d[l] * c * w[l]
            dy += b_d[l] * s * w[l]
    sx = 0.0
    sy = 0.0
    dx = 0.0
    dy = 0.0
    for l in range(n):  # Σ_{m < l} ℓ_m (X_m, Y_m)
        c, s, ln = cs[l + 1], sn[l + 1], ll[l + 1]
        out[l] += b_m[l] * (c * sx + s * sy) + a_m[l] * al[l]
        if damped:
            out[l] += b_d[l] * (c * dx + s * dy) + a_d[l] * w[l]
        w2 = w[l] * w[l]
        sx += ln * (c * al[l] - s * w2)
        sy += ln * (s * al[l] + c * w2)
        dx += ln * c * w[l]
        dy += ln * s * w[l]


@_jit
def _residual(th, v, x, ui, h, geo, dense, inert, kv, damped, order, ws, dw):
    """Midpoint state of the iterate ``x``, the loads at it (``order``), and the residual in the angles
    ``φ``: ``dw[5] = L⁻ᵀ R`` (``R = Lᵀ(Q + Q_f) + ∇U + τK θ̇_m``). Returns the energy."""
    n = th.shape[0]
    mid, vel, acc, w, al, rphi, q = dw[0], dw[1], dw[2], dw[3], dw[4], dw[5], dw[6]
    for i in range(n):
        mid[i] = 0.5 * (th[i] + x[i])
        vel[i] = (x[i] - th[i]) / h
        acc[i] = 2.0 * (vel[i] - v[i]) / h
    energy = _evaluate(mid, ui, order, geo, dense, ws)
    cw = 0.0
    ca = 0.0
    for i in range(n):
        cw += vel[i]
        ca += acc[i]
        w[i] = cw
        al[i] = ca
    _inertial(ws[0], ws[1], geo[0], inert, w, al, damped, q)
    grad = ws[9]
    nxt = 0.0
    for i in range(n - 1, -1, -1):
        g = grad[i] + kv[i] * vel[i]
        rphi[i] = q[i] + g - nxt
        nxt = g
    return energy


@jit_linear
def _matrix(h, geo, dense, inert, kv, damped, ws, dw, jm):
    """The Newton matrix in the angles ``φ`` ``jm (N, N)`` at the state of the last :func:`_residual`
    (which evaluated the loads to order 2)."""
    ll, k = geo[0], geo[1]
    n = k.shape[0]
    cs, sn = ws[0], ws[1]
    w, al, diag = dw[3], dw[4], dw[7]
    a_m, b_m, a_d, b_d = inert[0], inert[1], inert[2], inert[3]
    ca = 4.0 / (h * h)
    cv = 2.0 / h
    pm, qm, lower = dw[8], dw[9], dw[10:]  # lower: the strictly lower triangle, transposed
    for m in range(n):
        diag[m] = 0.0
        pm[m] = ca - w[m] * w[m]
        qm[m] = 2.0 * cv * w[m] + al[m]
    for l in range(n):  # each pair once: cos Δ symmetric, sin Δ antisymmetric, μ symmetric
        cl, sl, lnl = cs[l + 1], sn[l + 1], ll[l + 1]
        wl, wl2, all_, pl, ql = w[l], w[l] * w[l], al[l], pm[l], qm[l]
        row = 0.0
        for m in range(l + 1, n):
            cm, sm = cs[m + 1], sn[m + 1]
            cd = cl * cm + sl * sm
            sd = sl * cm - cl * sm
            mu = lnl * b_m[m]
            wm = w[m]
            up = mu * (al[m] * sd - wm * wm * cd)
            lo = -mu * (all_ * sd + wl2 * cd)
            eu = mu * (pm[m] * cd + qm[m] * sd)
            el = mu * (pl * cd - ql * sd)
            if damped:
                mud = lnl * b_d[m]
                du = mud * wm * sd
                dl = -mud * wl * sd
                up += du
                lo += dl
                eu += mud * cv * cd + du
                el += mud * cv * cd + dl
            jm[l, m] = eu
            lower[l, m] = el
            row += up
            diag[m] -= lo
        diag[l] -= row
    for l in range(n):
        for m in range(l):
            jm[l, m] = lower[m, l]
        jm[l, l] = ca * a_m[l] + diag[l] + (cv * a_d[l] if damped else 0.0)
    # Dᵀ (H + (2/h) τK) D
    if dense:
        hd = dw[10:]  # (N, N) scratch rows
        _dense_hessian(k, dense, ws, hd)
        for i in range(n):
            hd[i, i] += cv * kv[i]
        for l in range(n):
            for m in range(n):
                v = hd[l, m]
                if l + 1 < n:
                    v -= hd[l + 1, m]
                if m + 1 < n:
                    v -= hd[l, m + 1]
                if l + 1 < n and m + 1 < n:
                    v += hd[l + 1, m + 1]
                jm[l, m] += v
        return
    s = ws[10]
    for l in range(n):
        kl = k[l] + cv * kv[l]
        jm[l, l] += kl + s[l] - (s[l + 1] if l + 1 < n else 0.0)
        if l + 1 < n:
            kn = k[l + 1] + cv * kv[l + 1]
            jm[l, l] += kn
            jm[l, l + 1] -= kn
            jm[l + 1, l] -= kn


@_jit
def _lu(a):
    """In-place LU without pivoting; False on a pivot that is not positive (the symmetric part of the matrix
    is then not positive definite: as the torch path's indefinite Newton matrix, the step is halved)."""
    n = a.shape[0]
    for c in range(n):
        d = a[c, c]
        if not (d > 0.0 and d < math.inf):
            return False
        inv = 1.0 / d
        for r in range(c + 1, n):
            f = a[r, c] * inv
            a[r, c] = f
            for q in range(c + 1, n):
                a[r, q] -= f * a[c, q]
    return True


@jit_linear
def _lu_solve(a, b):
    """``b ← (LU)⁻¹ b`` for the factors of :func:`_lu`."""
    n = a.shape[0]
    for r in range(n):
        acc = b[r]
        for q in range(r):
            acc -= a[r, q] * b[q]
        b[r] = acc
    for r in range(n - 1, -1, -1):
        acc = b[r]
        for q in range(r + 1, n):
            acc -= a[r, q] * b[q]
        b[r] = acc / a[r, r]


@jit_linear
def _factor(h, geo, inert, kv, damped, ws, dw, fac):
    """The Newton matrix of a chain-form scene in joint coordinates, ``diag(K + (2/h)τK) + Lᵀ X L`` with ``X``
    (the angles' matrix, less the elastic part) a diagonal plus an upper part ``a_l·b_m`` (rank 2) and a lower
    part ``P_l·Q_m`` (rank 2, 4 with drag): a diagonal plus semiseparable matrix whose generators follow from
    suffix sums, factored in O(N) by the elimination of :func:`_structured_solve` (its pivots, ``fac[:, 0]``,
    those of an LU factorisation). ``fac (N, 17)``: pivot, β (3), g (5), p (5), v (3). Returns whether every
    pivot is positive."""
    ll, k = geo[0], geo[1]
    n = k.shape[0]
    cs, sn, s = ws[0], ws[1], ws[10]
    w, al, xd = dw[3], dw[4], dw[7]
    a_m, b_m, a_d, b_d = inert[0], inert[1], inert[2], inert[3]
    ca = 4.0 / (h * h)
    cv = 2.0 / h
    dl = 5 if damped else 3
    # the diagonal of X: mass and drag, the chain Hessian's σ, minus the configuration terms' row sums
    e1 = 0.0
    e2 = 0.0
    for l in range(n - 1, -1, -1):
        c, sl = cs[l + 1], sn[l + 1]
        xd[l] = ca * a_m[l] + s[l] - (s[l + 1] if l + 1 < n else 0.0) - ll[l + 1] * (sl * e1 - c * e2)
        if damped:
            xd[l] += cv * a_d[l]
        w2 = w[l] * w[l]
        e1 += b_m[l] * (al[l] * c - w2 * sl) + b_d[l] * w[l] * c
        e2 += b_m[l] * (al[l] * sl + w2 * c) + b_d[l] * w[l] * sl
    f1 = 0.0
    f2 = 0.0
    f3 = 0.0
    f4 = 0.0
    for l in range(n):
        c, sl, ln = cs[l + 1], sn[l + 1], ll[l + 1]
        xd[l] -= b_m[l] * (sl * f1 - c * f2) + b_d[l] * (sl * f3 - c * f4)
        w2 = w[l] * w[l]
        f1 += ln * (al[l] * c - w2 * sl)
        f2 += ln * (al[l] * sl + w2 * c)
        f3 += ln * w[l] * c
        f4 += ln * w[l] * sl
    # joint-coordinate generators: upper u_i = (A_i, 1), v_j = (Bs_j, S_j − A_j·Bs_j); lower
    # p_i = (Ps_i, S_i − Ps_i·Qs_i), q_j = (Qs_j, 1); diagonal K' + S (suffix sums from the tip)
    ax = 0.0
    az = 0.0
    bx = 0.0
    bz = 0.0
    ps = np.zeros(4)
    qs = np.zeros(4)
    big_s = 0.0
    for i in range(n - 1, -1, -1):
        c, sl, ln = cs[i + 1], sn[i + 1], ll[i + 1]
        pm = ca - w[i] * w[i]
        qm = 2.0 * cv * w[i] + al[i]
        b0 = b_m[i] * (pm * c - qm * sl)
        b1 = b_m[i] * (pm * sl + qm * c)
        q0 = ln * (pm * c - qm * sl)
        q1 = ln * (pm * sl + qm * c)
        q2 = 0.0
        q3 = 0.0
        if damped:
            b0 += b_d[i] * (cv * c - w[i] * sl)
            b1 += b_d[i] * (cv * sl + w[i] * c)
            q2 = ln * (cv * c - w[i] * sl)
            q3 = ln * (cv * sl + w[i] * c)
        a0 = ln * c
        a1 = ln * sl
        cross = ps[0] * q0 + ps[1] * q1 + ps[2] * q2 + ps[3] * q3  # Ps_{i+1}·Q_i
        big_s += xd[i] + a0 * bx + a1 * bz + cross  # a_i·Bs_{i+1} before the update
        ax += a0
        az += a1
        bx += b0
        bz += b1
        ps[0] += b_m[i] * c
        ps[1] += b_m[i] * sl
        qs[0] += q0
        qs[1] += q1
        if damped:
            ps[2] += b_d[i] * c
            ps[3] += b_d[i] * sl
            qs[2] += q2
            qs[3] += q3
        fac[i, 0] = k[i] + cv * kv[i] + big_s  # diagonal, the pivot below
        # u (3) in β's slots until the sweep, q (5) in g's
        fac[i, 1] = ax
        fac[i, 2] = az
        fac[i, 3] = 1.0
        fac[i, 14] = bx
        fac[i, 15] = bz
        fac[i, 16] = big_s - (ax * bx + az * bz)
        pq = ps[0] * qs[0] + ps[1] * qs[1] + ps[2] * qs[2] + ps[3] * qs[3]
        fac[i, 9] = ps[0]
        fac[i, 10] = ps[1]
        if damped:
            fac[i, 11] = ps[2]
            fac[i, 12] = ps[3]
            fac[i, 13] = big_s - pq
            fac[i, 4] = qs[0]
            fac[i, 5] = qs[1]
            fac[i, 6] = qs[2]
            fac[i, 7] = qs[3]
            fac[i, 8] = 1.0
        else:
            fac[i, 11] = big_s - pq
            fac[i, 4] = qs[0]
            fac[i, 5] = qs[1]
            fac[i, 6] = 1.0
    # forward elimination: π_i = D_i + p_iᵀΓv_i, β_i = −(u_i + Γᵀp_i)/π_i, g_i = Γv_i + q_i, Γ += g βᵀ
    gam = np.zeros((5, 3))
    gv = np.empty(5)
    for i in range(n):
        piv = fac[i, 0]
        for r in range(dl):
            acc = 0.0
            for c in range(3):
                acc += gam[r, c] * fac[i, 14 + c]
            gv[r] = acc
            piv += fac[i, 9 + r] * acc
        if not (piv > 0.0 and piv < math.inf):
            return False
        fac[i, 0] = piv
        for c in range(3):
            acc = fac[i, 1 + c]
            for r in range(dl):
                acc += gam[r, c] * fac[i, 9 + r]
            fac[i, 1 + c] = -acc / piv
        for r in range(dl):
            g = gv[r] + fac[i, 4 + r]
            fac[i, 4 + r] = g
            for c in range(3):
                gam[r, c] += g * fac[i, 1 + c]
    return True


@jit_linear
def _structured_solve(fac, b, damped):
    """``b ← A⁻¹ b`` for the factors of :func:`_factor`: ``α_i = (b_i − p_i·f_i)/π_i``, ``f += g_i α_i``;
    then from the tip ``x_i = α_i + β_i·G_i``, ``G_{i−1} = G_i + v_i x_i``."""
    n = b.shape[0]
    dl = 5 if damped else 3
    f = np.zeros(5)
    for i in range(n):
        acc = b[i]
        for r in range(dl):
            acc -= fac[i, 9 + r] * f[r]
        al = acc / fac[i, 0]
        b[i] = al
        for r in range(dl):
            f[r] += fac[i, 4 + r] * al
    g0 = 0.0
    g1 = 0.0
    g2 = 0.0
    for i in range(n - 2, -1, -1):
        x1 = b[i + 1]
        g0 += fac[i + 1, 14] * x1
        g1 += fac[i + 1, 15] * x1
        g2 += fac[i + 1, 16] * x1
        b[i] += fac[i, 1] * g0 + fac[i, 2] * g1 + fac[i, 3] * g2


@_jit
def _step(
    th,
    v,
    a,
    ap,
    mode,
    ui,
    h,
    geo,
    dense,
    inert,
    kv,
    damped,
    tol,
    max_iter,
    refresh,
    ws,
    dw,
    jm,
    fac,
    x,
    vo,
    ao,
):
    """One midpoint step from ``(θ, θ̇) = (th, v)`` with the last two steps' accelerations ``a, ap``
    (``(θ̇_n − θ̇_{n−1})/h``, …): ``x, vo, ao`` the new state. The predictor is ``mode`` 0: the O(h⁴) Taylor
    series with the jerk ``(a − ap)/h``, 1: the quadratic extrapolation of the positions
    ``3θ_n − 3θ_{n−1} + θ_{n−2}`` (robust to the oscillation of unresolved stiff modes). Returns
    ``(converged, iterations, mode)``, the mode whose prediction was the closer to the converged step."""
    n = th.shape[0]
    z = dw[7]  # the diagonal scratch of _matrix, free between matrix builds
    for i in range(n):
        if mode == 0:
            x[i] = th[i] + h * v[i] + h * h * (0.5 * a[i] + (5.0 / 12.0) * (a[i] - ap[i]))
        else:
            x[i] = th[i] + h * v[i] + 0.5 * h * h * ap[i]
    converged = False
    it = 0
    factored = False
    last = 0.0
    was_fresh = False  # the last correction's matrix was built at its iterate
    for kk in range(max_iter):
        fresh = kk % refresh == 0 or not factored
        _residual(th, v, x, ui, h, geo, dense, inert, kv, damped, 2 if fresh else 1, ws, dw)
        if fresh:
            if dense:
                _matrix(h, geo, dense, inert, kv, damped, ws, dw, jm)
                factored = _lu(jm)
            else:
                factored = _factor(h, geo, inert, kv, damped, ws, dw, fac)
            if not factored:
                it += 1
                break
        rphi = dw[5]
        if dense:  # in the angles: z = L δ
            for i in range(n):
                z[i] = -2.0 * rphi[i]
            _lu_solve(jm, z)
            for i in range(n - 1, 0, -1):
                z[i] -= z[i - 1]
        else:  # in joint coordinates: R = Lᵀ (L⁻ᵀR)
            acc = 0.0
            for i in range(n - 1, -1, -1):
                acc += rphi[i]
                z[i] = -2.0 * acc
            _structured_solve(fac, z, damped)
        it += 1
        big = 0.0
        ok = True
        for i in range(n):
            if not math.isfinite(z[i]):
                ok = False
            big = max(big, abs(z[i]))
        if not ok:
            break
        for i in range(n):
            x[i] += z[i]
        rho = big / last if last > 0.0 else 1.0
        last = big
        newton = fresh and was_fresh
        was_fresh = fresh
        if newton_converged(big, rho, newton, tol):
            converged = True
            break
    e_taylor = 0.0
    e_extrap = 0.0
    for i in range(n):
        vm = (x[i] - th[i]) / h
        vo[i] = 2.0 * vm - v[i]
        ao[i] = 2.0 * (vm - v[i]) / h
        base = th[i] + h * v[i]
        e_taylor = max(e_taylor, abs(base + h * h * (0.5 * a[i] + (5.0 / 12.0) * (a[i] - ap[i])) - x[i]))
        e_extrap = max(e_extrap, abs(base + 0.5 * h * h * ap[i] - x[i]))
    return converged, it, 0 if e_taylor <= e_extrap else 1


@_jit
def _run(
    geo, dense, inert, kv, damped, ui, h, keep, tol, max_iter, refresh, step0,
    theta, rate, accel, status, modes, iters, done,
    out_theta, out_rate, out_iters, out_status, out_done,
):  # fmt: skip
    """Steps ``step0 + 1 …`` of every sample (``ui (B, S, 3, n_int)``: the internal actuation at the step's
    midpoint and at its halves' midpoints); the state arrays are updated in place and the kept steps
    (``keep (S,)``) written to the outputs."""
    n = theta.shape[1]
    ws = _workspace(n, geo[3].shape[0], geo[5].shape[0], geo[9].shape[0], ui.shape[3])
    dw = np.empty((10 + n, n))
    jm = np.empty((n, n))
    fac = np.empty((n, 17))
    th = np.empty(n)
    v = np.empty(n)
    a = np.empty(n)
    ap = np.empty(n)
    x = np.empty(n)
    vo = np.empty(n)
    ao = np.empty(n)
    x1 = np.empty(n)
    v1 = np.empty(n)
    a1 = np.empty(n)
    hh = h * 0.5
    for b in range(theta.shape[0]):
        for i in range(n):
            th[i] = theta[b, i]
            v[i] = rate[b, i]
            a[i] = accel[b, 0, i]
            ap[i] = accel[b, 1, i]
        st = status[b]
        md = modes[b]
        itb = iters[b]
        db = done[b]
        kept = 0
        for j in range(ui.shape[1]):
            if st != _FAILED:
                conv, it, md = _step(
                    th, v, a, ap, md, ui[b, j, 0], h, geo, dense, inert, kv, damped, tol, max_iter, refresh,
                    ws, dw, jm, fac, x, vo, ao,
                )  # fmt: skip
                itb += it
                halved = not conv
                if halved:
                    c1, i1, _m = _step(
                        th, v, a, a, TAYLOR, ui[b, j, 1], hh, geo, dense, inert, kv, damped, tol, max_iter,
                        refresh, ws, dw, jm, fac, x1, v1, a1,
                    )  # fmt: skip
                    itb += i1
                    if c1:
                        conv, i2, _m = _step(
                            x1, v1, a1, a1, TAYLOR, ui[b, j, 2], hh, geo, dense, inert, kv, damped, tol,
                            max_iter, refresh, ws, dw, jm, fac, x, vo, ao,
                        )  # fmt: skip
                        itb += i2
                    st = max(st, _HALVED) if conv else _FAILED
                if conv:
                    for i in range(n):
                        ap[i] = ao[i] if halved else a[i]
                        th[i] = x[i]
                        v[i] = vo[i]
                        a[i] = ao[i]
                    db = step0 + j + 1
            if keep[j]:
                for i in range(n):
                    out_theta[b, kept, i] = th[i]
                    out_rate[b, kept, i] = v[i]
                out_iters[b, kept] = itb
                out_status[b, kept] = st
                out_done[b, kept] = db
                itb = 0
                kept += 1
        for i in range(n):
            theta[b, i] = th[i]
            rate[b, i] = v[i]
            accel[b, 0, i] = a[i]
            accel[b, 1, i] = ap[i]
        status[b] = st
        modes[b] = md
        iters[b] = itb
        done[b] = db


@_jit
def _attempts(
    geo, dense, inert, kv, damped, tol, max_iter, refresh, theta, rate, accel, ui, h, x, vo, ao, conv, iters
):
    """One step of each sample ``b`` at its own ``h[b]`` (the adaptive mode's attempts) from the predictor
    ``θ + h θ̇ + ½h² accel``; ``x, vo, ao`` the new states, ``conv``, ``iters`` per sample."""
    n = theta.shape[1]
    ws = _workspace(n, geo[3].shape[0], geo[5].shape[0], geo[9].shape[0], ui.shape[1])
    dw = np.empty((10 + n, n))
    jm = np.empty((n, n))
    fac = np.empty((n, 17))
    for b in range(theta.shape[0]):
        c, it, _m = _step(
            theta[b], rate[b], accel[b], accel[b], EXTRAPOLATED, ui[b], h[b], geo, dense, inert, kv, damped,
            tol, max_iter, refresh, ws, dw, jm, fac, x[b], vo[b], ao[b],
        )  # fmt: skip
        conv[b] = c
        iters[b] = it


@_jit
def _inertia_batch(geo, inert, theta, rate, accel, force, mass):
    """Tests: the joint-space ``M θ̈ + c + C_f θ̇`` ``(B, N)`` and mass matrix ``(B, N, N)``."""
    n = theta.shape[1]
    ws = _workspace(n, geo[3].shape[0], geo[5].shape[0], geo[9].shape[0])
    w = np.empty(n)
    al = np.empty(n)
    q = np.empty(n)
    ll = geo[0]
    unloaded = np.zeros(geo[7].shape[2])
    for b in range(theta.shape[0]):
        _evaluate(theta[b], unloaded, ENERGY, geo, FALSE, ws)  # the kinematics
        cw = 0.0
        ca = 0.0
        for i in range(n):
            cw += rate[b, i]
            ca += accel[b, i]
            w[i] = cw
            al[i] = ca
        _inertial(ws[0], ws[1], ll, inert, w, al, TRUE, q)
        acc = 0.0
        for i in range(n - 1, -1, -1):
            acc += q[i]
            force[b, i] = acc
        cs, sn = ws[0], ws[1]
        for l in range(n):
            for m in range(n):
                cd = cs[l + 1] * cs[m + 1] + sn[l + 1] * sn[m + 1]
                if l == m:
                    mass[b, l, m] = inert[0][l]
                elif l < m:
                    mass[b, l, m] = ll[l + 1] * inert[1][m] * cd
                else:
                    mass[b, l, m] = ll[m + 1] * inert[1][l] * cd


@_jit
def _system_batch(geo, dense, inert, kv, damped, th, v, x, ui, h, res, jac):
    """Tests: the joint-space residual ``R (B, N)``, the Newton matrix in the angles ``φ`` ``(B, N, N)``."""
    n = th.shape[1]
    ws = _workspace(n, geo[3].shape[0], geo[5].shape[0], geo[9].shape[0])
    dw = np.empty((10 + n, n))
    for b in range(th.shape[0]):
        _residual(th[b], v[b], x[b], ui[b], h, geo, dense, inert, kv, damped, HESSIAN, ws, dw)
        acc = 0.0
        for i in range(n - 1, -1, -1):
            acc += dw[5][i]
            res[b, i] = acc
        _matrix(h, geo, dense, inert, kv, damped, ws, dw, jac[b])


@_jit
def _structured_batch(geo, inert, kv, damped, th, v, x, ui, h, rhs, pivots):
    """Tests: ``rhs ← A⁻¹ rhs`` by the structured factors of the Newton matrix (chain-form scenes), and the
    pivots ``(B, N)``."""
    n = th.shape[1]
    ws = _workspace(n, geo[3].shape[0], geo[5].shape[0], geo[9].shape[0])
    dw = np.empty((10 + n, n))
    fac = np.empty((n, 17))
    for b in range(th.shape[0]):
        _residual(th[b], v[b], x[b], ui[b], h, geo, FALSE, inert, kv, damped, HESSIAN, ws, dw)
        _factor(h, geo, inert, kv, damped, ws, dw, fac)
        _structured_solve(fac, rhs[b], damped)
        for i in range(n):
            pivots[b, i] = fac[i, 0]


# --------------------------------------------------------------------------------------------- python side
def inertia_fused(
    scene: Scene, el: Lumped, theta: Tensor, rate: Tensor, accel: Tensor
) -> tuple[np.ndarray, ...]:
    """The kernel's joint-space inertial and drag force ``M θ̈ + c(θ, θ̇) + C_f θ̇`` ``(B, N)`` and mass
    matrix ``Lᵀ M̃ L`` ``(B, N, N)`` at ``theta, rate, accel (B, N, 1)`` (the forms the tests check against
    :mod:`morphnet.dynamics.inertia`)."""
    model = statics._model(scene)
    b, n = theta.shape[0], scene.n_joints

    def arr(t: Tensor) -> np.ndarray:
        return np.ascontiguousarray(t.detach().double().reshape(b, n).numpy())

    force, mphi = np.empty((b, n)), np.empty((b, n, n))
    geo = model.geo
    _inertia_batch(geo, constants(scene, el), arr(theta), arr(rate), arr(accel), force, mphi)
    lower = np.tril(np.ones((n, n)))
    return force, lower.T @ mphi @ lower


def system_fused(
    scene: Scene,
    el: Lumped,
    kv: np.ndarray,
    theta: Tensor,
    rate: Tensor,
    x: Tensor,
    u_internal: Tensor,
    h: float,
) -> tuple[np.ndarray, np.ndarray]:
    """The kernel's midpoint residual ``R (B, N)`` of the iterate ``x`` from ``(θ_n, θ̇_n) = (theta, rate)``
    and its Newton matrix in joint coordinates ``Lᵀ J̃ L`` ``(B, N, N)`` (≈ ``2 ∂R/∂x``)."""
    model = statics._model(scene)
    b, n = theta.shape[0], scene.n_joints

    def arr(t: Tensor) -> np.ndarray:
        return np.ascontiguousarray(t.detach().double().reshape(b, n).numpy())

    res, jac = np.empty((b, n)), np.empty((b, n, n))
    ui = np.ascontiguousarray(u_internal.detach().double().numpy())
    damped = bool(np.any(el.drag > 0))
    _system_batch(
        model.geo, model.dense, constants(scene, el), np.asarray(kv, dtype=float), damped,
        arr(theta), arr(rate), arr(x), ui, float(h), res, jac,
    )  # fmt: skip
    lower = np.tril(np.ones((n, n)))
    return res, lower.T @ jac @ lower


def structured_solve_fused(
    scene: Scene,
    el: Lumped,
    kv: np.ndarray,
    theta: Tensor,
    rate: Tensor,
    x: Tensor,
    u_internal: Tensor,
    h: float,
    rhs: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """``A⁻¹ rhs`` ``(B, N)`` by the O(N) elimination of the Newton matrix ``A`` of :func:`system_fused` (a
    chain-form scene), and its pivots ``(B, N)``."""
    model = statics._model(scene)
    b, n = theta.shape[0], scene.n_joints

    def arr(t: Tensor) -> np.ndarray:
        return np.ascontiguousarray(t.detach().double().reshape(b, n).numpy())

    out, pivots = np.array(rhs, dtype=float, order="C"), np.empty((b, n))
    ui = np.ascontiguousarray(u_internal.detach().double().numpy())
    damped = bool(np.any(el.drag > 0))
    _structured_batch(
        model.geo, constants(scene, el), np.asarray(kv, dtype=float), damped,
        arr(theta), arr(rate), arr(x), ui, float(h), out, pivots,
    )  # fmt: skip
    return out, pivots


_CHUNK_BYTES = 32 * 2**20


def drive(
    scene: Scene,
    opts: Any,
    actuation: Callable[[Tensor, Tensor], Tensor],
    b: int,
    width: int,
    progress: Callable[[int, int], None] | None,
    kernel: Callable[[np.ndarray, np.ndarray, int, dict[str, np.ndarray]], None],
) -> dict[str, np.ndarray]:
    """The steps of :func:`~morphnet.dynamics.simulate.simulate` in chunks (the planar and the spatial
    kernel): per chunk the internal actuations ``ui (B, S, 3, n_int)`` at every step's midpoint and at its
    halves' midpoints (as the torch path rounds the times), then ``kernel(ui, keep, step0, views)`` steps
    the batch (its state its own) and writes the kept steps (``keep (S,)``) into ``views``. Returns the kept
    states after the start: ``theta``, ``rate`` ``(B, T, width)``, ``iterations``, ``status`` and ``done``
    (steps completed, frozen at a failure) ``(B, T)``."""
    steps, every = opts.steps, opts.save_every
    h = float(opts.dt)
    n_int = scene._internal_width
    kept_total = steps // every + (1 if steps % every else 0)
    per_step = max(b * 3 * max(n_int, 1) * 8, 1)
    chunk = max(every, (_CHUNK_BYTES // per_step) // every * every)
    chunk = min(chunk, steps)
    out = {
        "theta": np.empty((b, kept_total, width)),
        "rate": np.empty((b, kept_total, width)),
        "iterations": np.empty((b, kept_total), dtype=np.int64),
        "status": np.empty((b, kept_total), dtype=np.int64),
        "done": np.empty((b, kept_total), dtype=np.int64),
    }
    index = torch.arange(b)
    kept = 0
    for step0 in range(0, steps, chunk):
        s = min(chunk, steps - step0)
        k = torch.arange(step0, step0 + s, dtype=torch.float64) * h  # the steps' start times
        half = torch.tensor(h * 0.5, dtype=torch.float64)
        quarter = half * 0.5
        times = torch.stack((k + 0.5 * h, k + quarter, (k + half) + quarter), 1)  # as the torch path rounds
        u = actuation(times.reshape(1, -1).expand(b, -1).reshape(-1), index.repeat_interleave(3 * s))
        ui = scene.internal_actuation(u).reshape(b, s, 3, n_int).numpy()
        last = np.arange(step0 + 1, step0 + s + 1)
        keep = (last % every == 0) | (last == steps)
        nk = int(keep.sum())
        views = {key: np.empty((b, nk, *val.shape[2:]), dtype=val.dtype) for key, val in out.items()}
        kernel(np.ascontiguousarray(ui), keep, step0, views)
        for key, val in views.items():
            out[key][:, kept : kept + nk] = val
        kept += nk
        if progress is not None:
            for j in last[keep]:
                progress(int(j), steps)
    return out


def run_fused(
    scene: Scene,
    opts: Any,
    el: Lumped,
    kv: Tensor,
    actuation: Callable[[Tensor, Tensor], Tensor],
    theta: Tensor,
    rate: Tensor,
    progress: Callable[[int, int], None] | None,
) -> dict[str, np.ndarray]:
    """Every step of :func:`~morphnet.dynamics.simulate.simulate` (options ``opts``, elements ``el``,
    Kelvin–Voigt coefficients ``kv (N,)``, the checked actuation ``actuation(t, index)``) for the batch
    starting at ``theta, rate`` ``(B, N, 1)`` in the kernel; the kept states of :func:`drive`."""
    model = statics._model(scene)
    b, n = theta.shape[0], scene.n_joints
    inert = constants(scene, el)
    kvs = kv.detach().double().numpy().copy()
    damped = bool(np.any(el.drag > 0))
    h = float(opts.dt)
    th = np.ascontiguousarray(theta.detach().double().reshape(b, n).numpy()).copy()
    v = np.ascontiguousarray(rate.detach().double().reshape(b, n).numpy()).copy()
    acc = np.zeros((b, 2, n))  # the last two steps' accelerations (the predictor's)
    status = np.zeros(b, dtype=np.int64)
    modes = np.zeros(b, dtype=np.int64)  # the predictor of each sample's next step
    iters = np.zeros(b, dtype=np.int64)
    done = np.zeros(b, dtype=np.int64)

    def kernel(ui: np.ndarray, keep: np.ndarray, step0: int, views: dict[str, np.ndarray]) -> None:
        _run(
            model.geo, model.dense, inert, kvs, damped, ui, h, keep,
            float(opts.tol), int(opts.max_iter), int(opts.refresh), step0,
            th, v, acc, status, modes, iters, done,
            views["theta"], views["rate"], views["iterations"], views["status"], views["done"],
        )  # fmt: skip

    return drive(scene, opts, actuation, b, n, progress, kernel)


def attempt_fused(scene: Scene, opts: Any, el: Lumped, kv: Tensor) -> Callable[..., tuple[np.ndarray, ...]]:
    """The adaptive mode's attempts in the kernel: ``attempt(θ, θ̇, θ̈_prev, ui, h)`` (``(B, N)``, the internal
    actuations at the steps' midpoints ``(B, n_int)``, the steps ``(B,)``) → ``(θ_{n+1}, θ̇_{n+1}, θ̈,
    converged, iterations)``."""
    model = statics._model(scene)
    kvs = kv.detach().double().numpy().copy()
    damped = bool(np.any(el.drag > 0))
    return attempts(_attempts, (model.geo, model.dense, constants(scene, el), kvs, damped), opts)


def attempts(
    kernel: Callable[..., None], scene_args: tuple, opts: Any
) -> Callable[..., tuple[np.ndarray, ...]]:
    """``attempt(θ, θ̇, θ̈_prev, ui, h)`` calling a kernel's ``_attempts`` (planar or spatial) with its scene's
    arrays ``scene_args`` and the Newton knobs of ``opts``, into new output arrays."""
    knobs = (float(opts.tol), int(opts.max_iter), int(opts.refresh))

    def attempt(
        th: np.ndarray, v: np.ndarray, a: np.ndarray, ui: np.ndarray, h: np.ndarray
    ) -> tuple[np.ndarray, ...]:
        x, vo, ao = np.empty_like(th), np.empty_like(th), np.empty_like(th)
        conv, iters = np.empty(th.shape[0], dtype=np.bool_), np.empty(th.shape[0], dtype=np.int64)
        kernel(*scene_args, *knobs, th, v, a, ui, h, x, vo, ao, conv, iters)
        return x, vo, ao, conv, iters

    return attempt


def selected(scene: Scene, opts: Any) -> bool:
    """Whether :attr:`~morphnet.dynamics.simulate.SimulationOptions.backend` selects the kernel."""
    if opts.backend == "torch":
        return False
    reason = supports(scene)
    cpu = torch.device(opts.device).type == "cpu"
    if opts.backend == "fused":
        if reason is not None or not cpu:
            raise ValueError(f"backend='fused' does not cover this simulation: {reason or 'a CUDA device'}")
        return statics.available()
    if reason is not None or not cpu or opts.dtype != torch.float64:
        return False
    if statics.dense_form(scene) and scene.n_joints > JOINTS_MAX:
        return False  # the dense O(N³) factorisation against the torch path's O(N) sweeps: see JOINTS_MAX
    return statics.available()
