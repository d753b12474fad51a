"""Fused spatial dynamics: the midpoint steps of :mod:`morphnet.dynamics.simulate` for spatial chains (an
exp-map rotation vector per joint) as one compiled kernel per sample, looped over the batch (each sample
alone, so its motion never depends on the batch).

Physics (docs/physics.md §8.7). The loads' energy, gradient and Hessian generators are the spatial statics
kernel's (:func:`morphnet.physics.fused_spatial.evaluate_loads`: dead loads, parallel tendons, point
dipoles), and so are the pose (frames ``R_k``, joint axes ``Z_j = R_j J_r(θ_j)``, link end points) and the
exp map's radial coefficients it leaves in its workspace. The inertia is that of
:mod:`morphnet.dynamics.inertia`, written per sample: the forward recursion of :func:`~morphnet.dynamics.
inertia.motion` (``ω_k``, ``α_k`` with the rate of the right Jacobian, the link bases' velocities and
accelerations), the elements' forces ``m ÿ + c ẏ`` and the links' couples ``I α + ω × I ω + c_s ω⊥``,
assembled to the joint-space force ``Z_jᵀ Σ_{distal} (moment − q_j × force)`` by one suffix sum from the
tip, as the statics' gradient is.

Algorithm: exactly the torch path's (:meth:`~morphnet.dynamics.simulate._Stepper.step`): the implicit
midpoint residual, the per-sample predictor (that of :mod:`morphnet.dynamics.fused`), Newton with the exact
matrix ``2 ∂R/∂θ_{n+1}`` of :func:`~morphnet.dynamics.inertia.newton_generators` (a diagonal of 3 × 3 blocks,
upper blocks ``G_jᵀ V_i`` of rank 6 sharing their rows with the loads' Hessian, lower blocks ``P_jᵀ Q_i`` of
rank 12 plus the loads') kept from step to step per sample and rebuilt by the rule of
:attr:`~morphnet.dynamics.simulate.SimulationOptions.refresh`, the same stopping rule, a failed step redone as
two half steps and then flagged ``FAILED``. It is factored by the O(N) block elimination of
:func:`morphnet.physics.hessian._unsymmetric_sweep` (:func:`_factor`, whose pivots' symmetric parts must be
positive definite) when it is rebuilt, and each iteration solves with the factors (:func:`_solve`), which
a sample keeps between the chunks of steps of :func:`~morphnet.dynamics.fused.drive`. Motions
equal the torch path's to the Newton tolerance (the same iterates, up to rounding).

Scope: the spatial scenes :func:`morphnet.physics.fused_spatial.supports` covers (uniform fields, tip
forces, gravity, parallel tendons, point dipoles at any ``N``: no dense factorisation), CPU; ``auto`` also
needs float64. Everything else (tendons between disks) runs the torch path.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch import Tensor

from morphnet.dynamics.fused import EXTRAPOLATED, TAYLOR, attempts, drive, leaf_linear, newton_converged
from morphnet.dynamics.inertia import C2_SERIES, Lumped
from morphnet.physics import fused_spatial as statics
from morphnet.physics.fused import GRADIENT, HESSIAN, available
from morphnet.physics.fused_spatial import evaluate_loads as _evaluate
from morphnet.physics.fused_spatial import workspace as _workspace
from morphnet.physics.so3 import SERIES_BELOW
from morphnet.util.jit import FALSE, TRUE
from morphnet.util.jit import jit as _jit
from morphnet.util.jit import leaf as _leaf

if TYPE_CHECKING:
    from morphnet.physics.scene import Scene

__all__ = [
    "CHORD_RHO",
    "attempt_fused",
    "energies_fused",
    "run_fused",
    "selected",
    "supports",
    "system_fused",
]

_FAILED = 2
_HALVED = 1
_SMALL = SERIES_BELOW * SERIES_BELOW
_C2 = np.array(C2_SERIES)
_HELD = (2, 3, 13, 14, 15)  # the arrays of jw that _solve reads: V_i, P_j and the factors
CHORD_RHO = 0.1
"""Spatial steps keep the exact Newton matrix from step to step (chord iterations) while the contraction
``|δ_k|/|δ_{k−1}|`` of two corrections with it stays at or below this; above it the matrix is rebuilt."""


def supports(scene: Scene) -> str | None:
    """None when the fused spatial dynamics covers ``scene``, else the reason it does not."""
    return statics.supports(scene)


def _elements(el: Lumped) -> tuple[np.ndarray, ...]:
    """The elements as the kernel reads them: links ``(n_e,)``, body offsets ``(n_e, 3)``, mass and drag
    ``(2, n_e)``, and per link the transverse, axial and spin-drag rotary coefficients ``(3, N + 1)``."""
    return (
        np.ascontiguousarray(el.links, dtype=np.int64),
        np.ascontiguousarray(el.offsets, dtype=float),
        np.ascontiguousarray(np.stack((el.mass, el.drag)), dtype=float),
        np.ascontiguousarray(np.stack((el.transverse, el.axial, el.spin_drag)), dtype=float),
    )


# --------------------------------------------------------------------------------------------- kernels
@_jit
def _scratch(nj, n_e, n_p, n_v, n_d):
    """Scratch arrays of one sample: the loads' workspace, the inertia's (per link ``(N + 1, 3)``: ω, α, base
    velocity and acceleration, moment and force; element positions ``(n_e, 3)``), the state vectors
    ``(6, 3N)`` and the Newton matrix's (:func:`_matrix`, :func:`_factor`)."""
    ws = _workspace(nj, n_p, n_v, n_d)
    iw = (np.empty((6, nj + 1, 3)), np.empty((n_e, 3)))
    sv = np.empty((6, 3 * nj))
    rl = (6 if n_d > 0 else 3) + 12
    jw = (
        np.empty((nj, 3, 3)),  # 0: diagonal blocks
        np.empty((nj, 6, 3)),  # 1: upper row generators G_j
        np.empty((nj, 6, 3)),  # 2: upper column generators V_i
        np.empty((nj, rl, 3)),  # 3: lower row generators P_j
        np.empty((nj, rl, 3)),  # 4: lower column generators Q_i
        np.empty((nj + 1, 6)),  # 5: link twists
        np.empty((nj + 1, 6)),  # 6: link spatial accelerations
        np.empty((3, 6, 6)),  # 7: suffix sums I, B; 6 × 6 scratch
        np.empty((nj + 1, 3, 6, 6)),  # 8: per link I_k, B_k, drag C_k
        np.empty((2, 6)),  # 9: distal wrench, scratch
        np.empty((6, 6, 3)),  # 10: G, [1; q×], ζ, η, scratch
        np.empty((4, 3, 3)),  # 11: 3 × 3 scratch
        np.empty((4, 6)),  # 12: vector scratch
        np.empty((nj, 3, 3)),  # 13: pivot inverses
        np.empty((nj, 3, 6)),  # 14: β_j
        np.empty((nj, rl, 3)),  # 15: γ_j
        np.empty((rl, 6)),  # 16: Γ
        np.empty((3, 6)),  # 17: P_jᵀ Γ
        np.empty((3, rl)),  # 18: solve vectors φ, g, scratch
    )
    return ws, iw, sv, jw


@_leaf
def _cross(a0, a1, a2, b0, b1, b2):
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@_leaf
def _inertial(mid, vel, acc, el, damped, geo, ws, iw, out):
    """``M θ̈ + c(θ, θ̇)`` (and, ``damped``, ``C_f θ̇``) ``out (3N,)`` at the pose of the last load evaluation
    (``mid``) for joint rates ``vel`` and accelerations ``acc``: the recursion of
    :func:`morphnet.dynamics.inertia.motion` and the assembly of :func:`~morphnet.dynamics.inertia.
    generalised_force`. Leaves the element positions in ``iw[1]``."""
    ll = geo[0]
    links, off, wts, rk = el
    rot, pts, ax, rc = ws[0], ws[1], ws[2], ws[3]
    kin, ye = iw[0], iw[1]
    w, dw, pv, pa, mom, frc = kin[0], kin[1], kin[2], kin[3], kin[4], kin[5]
    nj = ll.shape[0] - 1
    for a in range(3):
        w[0, a] = 0.0
        dw[0, a] = 0.0
        pv[0, a] = 0.0
        pa[0, a] = 0.0
    for j in range(1, nj + 1):
        i0 = 3 * (j - 1)
        z = ax[j - 1]
        fr = rot[j]
        t0, t1, t2 = mid[i0], mid[i0 + 1], mid[i0 + 2]
        r0, r1, r2 = vel[i0], vel[i0 + 1], vel[i0 + 2]
        q0, q1, q2 = acc[i0], acc[i0 + 1], acc[i0 + 2]
        n0 = z[0, 0] * r0 + z[0, 1] * r1 + z[0, 2] * r2  # Z θ̇
        n1 = z[1, 0] * r0 + z[1, 1] * r1 + z[1, 2] * r2
        n2 = z[2, 0] * r0 + z[2, 1] * r1 + z[2, 2] * r2
        # (DJ_r(θ)[θ̇]) θ̇ = −b1 (θ·θ̇) θ × θ̇ + c1 (θ·θ̇) θ × (θ × θ̇) + c0 θ̇ × (θ × θ̇)
        cf = rc[j - 1]
        b0, b1, c0 = cf[1], cf[4], cf[6]
        tt = t0 * t0 + t1 * t1 + t2 * t2
        if tt < _SMALL:
            c1 = ((1 / 4989600 * tt - 1 / 60480) * tt + 1 / 1260) * tt - 1 / 60
        else:
            c1 = (b0 - 3 * c0) / tt
        wv = t0 * r0 + t1 * r1 + t2 * r2
        x0, x1, x2 = _cross(t0, t1, t2, r0, r1, r2)
        y0, y1, y2 = _cross(t0, t1, t2, x0, x1, x2)
        u0, u1, u2 = _cross(r0, r1, r2, x0, x1, x2)
        d0 = -b1 * wv * x0 + c1 * wv * y0 + c0 * u0
        d1 = -b1 * wv * x1 + c1 * wv * y1 + c0 * u1
        d2 = -b1 * wv * x2 + c1 * wv * y2 + c0 * u2
        e0, e1, e2 = _cross(w[j - 1, 0], w[j - 1, 1], w[j - 1, 2], n0, n1, n2)
        w[j, 0] = w[j - 1, 0] + n0
        w[j, 1] = w[j - 1, 1] + n1
        w[j, 2] = w[j - 1, 2] + n2
        for a in range(3):
            dw[j, a] = dw[j - 1, a] + (
                (z[a, 0] * q0 + z[a, 1] * q1 + z[a, 2] * q2)
                + (e0 if a == 0 else (e1 if a == 1 else e2))
                + (fr[a, 0] * d0 + fr[a, 1] * d1 + fr[a, 2] * d2)
            )
    for k in range(nj):  # the link bases: Σ_{i<k} ω_i × t_i and α_i × t_i + ω_i × (ω_i × t_i)
        t0, t1, t2 = rot[k, 0, 2] * ll[k], rot[k, 1, 2] * ll[k], rot[k, 2, 2] * ll[k]
        x0, x1, x2 = _cross(w[k, 0], w[k, 1], w[k, 2], t0, t1, t2)
        y0, y1, y2 = _cross(dw[k, 0], dw[k, 1], dw[k, 2], t0, t1, t2)
        u0, u1, u2 = _cross(w[k, 0], w[k, 1], w[k, 2], x0, x1, x2)
        pv[k + 1, 0] = pv[k, 0] + x0
        pv[k + 1, 1] = pv[k, 1] + x1
        pv[k + 1, 2] = pv[k, 2] + x2
        pa[k + 1, 0] = pa[k, 0] + y0 + u0
        pa[k + 1, 1] = pa[k, 1] + y1 + u1
        pa[k + 1, 2] = pa[k, 2] + y2 + u2
    for k in range(nj + 1):  # the links' couples I α + ω × I ω (+ c_s ω⊥)
        tx, ty, tz = rot[k, 0, 2], rot[k, 1, 2], rot[k, 2, 2]
        tr, axl, sd = rk[0, k], rk[1, k], rk[2, k]
        w0, w1, w2 = w[k, 0], w[k, 1], w[k, 2]
        a0, a1, a2 = dw[k, 0], dw[k, 1], dw[k, 2]
        tw = tx * w0 + ty * w1 + tz * w2
        ta = tx * a0 + ty * a1 + tz * a2
        iw0 = tr * (w0 - tw * tx) + axl * tw * tx
        iw1 = tr * (w1 - tw * ty) + axl * tw * ty
        iw2 = tr * (w2 - tw * tz) + axl * tw * tz
        g0, g1, g2 = _cross(w0, w1, w2, iw0, iw1, iw2)
        mom[k, 0] = tr * (a0 - ta * tx) + axl * ta * tx + g0
        mom[k, 1] = tr * (a1 - ta * ty) + axl * ta * ty + g1
        mom[k, 2] = tr * (a2 - ta * tz) + axl * ta * tz + g2
        if damped:
            mom[k, 0] += sd * (w0 - tw * tx)
            mom[k, 1] += sd * (w1 - tw * ty)
            mom[k, 2] += sd * (w2 - tw * tz)
        frc[k, 0] = 0.0
        frc[k, 1] = 0.0
        frc[k, 2] = 0.0
    for e in range(links.shape[0]):  # the elements' forces m ÿ + c ẏ, their moments y × f
        lk = links[e]
        fr = rot[lk]
        o0, o1, o2 = off[e, 0], off[e, 1], off[e, 2]
        s0 = fr[0, 0] * o0 + fr[0, 1] * o1 + fr[0, 2] * o2
        s1 = fr[1, 0] * o0 + fr[1, 1] * o1 + fr[1, 2] * o2
        s2 = fr[2, 0] * o0 + fr[2, 1] * o1 + fr[2, 2] * o2
        y0, y1, y2 = pts[lk, 0] + s0, pts[lk, 1] + s1, pts[lk, 2] + s2
        ye[e, 0] = y0
        ye[e, 1] = y1
        ye[e, 2] = y2
        x0, x1, x2 = _cross(w[lk, 0], w[lk, 1], w[lk, 2], s0, s1, s2)
        g0, g1, g2 = _cross(dw[lk, 0], dw[lk, 1], dw[lk, 2], s0, s1, s2)
        u0, u1, u2 = _cross(w[lk, 0], w[lk, 1], w[lk, 2], x0, x1, x2)
        m = wts[0, e]
        f0 = m * (pa[lk, 0] + g0 + u0)
        f1 = m * (pa[lk, 1] + g1 + u1)
        f2 = m * (pa[lk, 2] + g2 + u2)
        if damped:
            c = wts[1, e]
            f0 += c * (pv[lk, 0] + x0)
            f1 += c * (pv[lk, 1] + x1)
            f2 += c * (pv[lk, 2] + x2)
        frc[lk, 0] += f0
        frc[lk, 1] += f1
        frc[lk, 2] += f2
        h0, h1, h2 = _cross(y0, y1, y2, f0, f1, f2)
        mom[lk, 0] += h0
        mom[lk, 1] += h1
        mom[lk, 2] += h2
    dm0 = dm1 = dm2 = df0 = df1 = df2 = 0.0
    for j in range(nj, 0, -1):  # joint j: Z_jᵀ Σ_{links ≥ j} (moment − q_j × force)
        dm0 += mom[j, 0]
        dm1 += mom[j, 1]
        dm2 += mom[j, 2]
        df0 += frc[j, 0]
        df1 += frc[j, 1]
        df2 += frc[j, 2]
        h0, h1, h2 = _cross(pts[j, 0], pts[j, 1], pts[j, 2], df0, df1, df2)
        c0, c1, c2 = dm0 - h0, dm1 - h1, dm2 - h2
        z = ax[j - 1]
        i0 = 3 * (j - 1)
        out[i0] = z[0, 0] * c0 + z[1, 0] * c1 + z[2, 0] * c2
        out[i0 + 1] = z[0, 1] * c0 + z[1, 1] * c1 + z[2, 1] * c2
        out[i0 + 2] = z[0, 2] * c0 + z[1, 2] * c1 + z[2, 2] * c2


@_leaf
def _residual(th, v, x, ui, h, order, geo, el, kv, damped, ws, iw, sv):
    """The midpoint state of the iterate ``x`` (``sv[0..2]``: ``θ_m``, ``θ̇_m``, ``θ̈``), the loads at
    ``θ_m`` (``order``) and the residual ``sv[3] = M θ̈ + c + C_f θ̇_m + ∇U + τK θ̇_m``. Returns the
    energy."""
    n = th.shape[0]
    mid, vel, acc, res = sv[0], sv[1], sv[2], sv[3]
    for i in range(n):
        mid[i] = 0.5 * (th[i] + x[i])
        vel[i] = (x[i] - th[i]) / h
        acc[i] = 2.0 * (vel[i] - v[i]) / h
    energy = _evaluate(mid, ui, order, geo, ws)
    _inertial(mid, vel, acc, el, damped, geo, ws, iw, res)
    grad = ws[11]
    for i in range(n):
        res[i] += grad[i] + kv[i] * vel[i]
    return energy


@_leaf
def _coefficients(t0, t1, t2, rc):
    """``(b0, b1, b2, c0, c1, c2)`` of :func:`morphnet.dynamics.inertia.right_jacobian_coefficients` from the
    radial coefficients ``rc`` of the rotation vector ``(t0, t1, t2)``."""
    b0, b1, b2, c0 = rc[1], rc[4], rc[5], rc[6]
    tt = t0 * t0 + t1 * t1 + t2 * t2
    if tt < _SMALL:
        c1 = ((1 / 4989600 * tt - 1 / 60480) * tt + 1 / 1260) * tt - 1 / 60
    else:
        c1 = (b0 - 3 * c0) / tt
    if tt < 1.0:
        c2 = 0.0
        for m in range(_C2.shape[0] - 1, -1, -1):
            c2 = c2 * tt + _C2[m]
    else:
        c2 = (b1 - 5 * c1) / tt
    return b0, b1, b2, c0, c1, c2


@_leaf
def _dj(w, a, b, co, out):
    """``out = (DJ_r(w)[a]) b`` (:func:`morphnet.dynamics.inertia.right_jacobian_derivative`)."""
    b0, b1, c0, c1 = co[0], co[1], co[3], co[4]
    wa = w[0] * a[0] + w[1] * a[1] + w[2] * a[2]
    x0, x1, x2 = _cross(w[0], w[1], w[2], b[0], b[1], b[2])
    y0, y1, y2 = _cross(a[0], a[1], a[2], b[0], b[1], b[2])
    u0, u1, u2 = _cross(w[0], w[1], w[2], x0, x1, x2)
    p0, p1, p2 = _cross(a[0], a[1], a[2], x0, x1, x2)
    q0, q1, q2 = _cross(w[0], w[1], w[2], y0, y1, y2)
    out[0] = -b1 * wa * x0 - b0 * y0 + c1 * wa * u0 + c0 * (p0 + q0)
    out[1] = -b1 * wa * x1 - b0 * y1 + c1 * wa * u1 + c0 * (p1 + q1)
    out[2] = -b1 * wa * x2 - b0 * y2 + c1 * wa * u2 + c0 * (p2 + q2)


@_leaf
def _dd(w, v, e, co, out):
    """``out += ∂_w[(DJ_r(w)[v]) v][e]`` (:func:`morphnet.dynamics.inertia._rate_term_derivative`)."""
    b1, b2, c0, c1, c2 = co[1], co[2], co[3], co[4], co[5]
    wv = w[0] * v[0] + w[1] * v[1] + w[2] * v[2]
    we = w[0] * e[0] + w[1] * e[1] + w[2] * e[2]
    ev = e[0] * v[0] + e[1] * v[1] + e[2] * v[2]
    x0, x1, x2 = _cross(w[0], w[1], w[2], v[0], v[1], v[2])  # w × v
    y0, y1, y2 = _cross(w[0], w[1], w[2], x0, x1, x2)  # w × (w × v)
    f0, f1, f2 = _cross(e[0], e[1], e[2], v[0], v[1], v[2])  # e × v
    g0, g1, g2 = _cross(e[0], e[1], e[2], x0, x1, x2)  # e × (w × v)
    h0, h1, h2 = _cross(w[0], w[1], w[2], f0, f1, f2)  # w × (e × v)
    k0, k1, k2 = _cross(v[0], v[1], v[2], x0, x1, x2)  # v × (w × v)
    m0, m1, m2 = _cross(v[0], v[1], v[2], f0, f1, f2)  # v × (e × v)
    out[0] += (-b2 * we * wv * x0 - b1 * ev * x0 - b1 * wv * f0 + c2 * we * wv * y0 + c1 * ev * y0
               + c1 * wv * (g0 + h0) + c1 * we * k0 + c0 * m0)  # fmt: skip
    out[1] += (-b2 * we * wv * x1 - b1 * ev * x1 - b1 * wv * f1 + c2 * we * wv * y1 + c1 * ev * y1
               + c1 * wv * (g1 + h1) + c1 * we * k1 + c0 * m1)  # fmt: skip
    out[2] += (-b2 * we * wv * x2 - b1 * ev * x2 - b1 * wv * f2 + c2 * we * wv * y2 + c1 * ev * y2
               + c1 * wv * (g2 + h2) + c1 * we * k2 + c0 * m2)  # fmt: skip


@_leaf
def _crfbar(f, out):
    """``out (6, 6)`` with ``out ζ = ζ ×* f``: ``[[−n×, −F×], [−F×, 0]]`` of the wrench ``f = (n, F)``."""
    out[:] = 0.0
    for rb in range(2):
        for cb in range(2 - rb):
            src = 3 * (rb + cb)
            x0, x1, x2 = f[src], f[src + 1], f[src + 2]
            r, c = 3 * rb, 3 * cb
            out[r, c + 1], out[r, c + 2] = x2, -x1
            out[r + 1, c], out[r + 1, c + 2] = -x2, x0
            out[r + 2, c], out[r + 2, c + 1] = x1, -x0


@leaf_linear
def _mul(a, b, out, scale, add):
    """``out = scale · a b`` (``add``: ``out += …``) for ``a (m, 6)``, ``b (6, 3)``."""
    for i in range(a.shape[0]):
        o0 = o1 = o2 = 0.0
        for k in range(6):
            f = a[i, k]
            o0 += f * b[k, 0]
            o1 += f * b[k, 1]
            o2 += f * b[k, 2]
        if add:
            out[i, 0] += scale * o0
            out[i, 1] += scale * o1
            out[i, 2] += scale * o2
        else:
            out[i, 0] = scale * o0
            out[i, 1] = scale * o1
            out[i, 2] = scale * o2


@leaf_linear
def _mul_tn(a, b, out):
    """``out = aᵀ b`` for ``a (m, k)``, ``b (m, 3)`` (``out (k, 3)``)."""
    for i in range(a.shape[1]):
        o0 = o1 = o2 = 0.0
        for r in range(a.shape[0]):
            f = a[r, i]
            o0 += f * b[r, 0]
            o1 += f * b[r, 1]
            o2 += f * b[r, 2]
        out[i, 0] = o0
        out[i, 1] = o1
        out[i, 2] = o2


@leaf_linear
def _crm_mul(nu, x, out, scale, add):
    """``out = scale · (ν × x)`` (``add``: ``+=``) for the twist ``nu = (ω, V)`` and the columns of
    ``x (6, k)``: ``(ω × x_ω, V × x_ω + ω × x_v)``."""
    for c in range(3):
        a0, a1, a2 = _cross(nu[0], nu[1], nu[2], x[0, c], x[1, c], x[2, c])
        b0, b1, b2 = _cross(nu[3], nu[4], nu[5], x[0, c], x[1, c], x[2, c])
        d0, d1, d2 = _cross(nu[0], nu[1], nu[2], x[3, c], x[4, c], x[5, c])
        if not add:
            for a in range(6):
                out[a, c] = 0.0
        out[0, c] += scale * a0
        out[1, c] += scale * a1
        out[2, c] += scale * a2
        out[3, c] += scale * (b0 + d0)
        out[4, c] += scale * (b1 + d1)
        out[5, c] += scale * (b2 + d2)


@leaf_linear
def _crf_mul(nu, x, out):
    """``out = ν ×* x`` for the twist ``nu = (ω, V)`` and the wrench columns of ``x (6, 6)``:
    ``(ω × x_n + V × x_F, ω × x_F)``."""
    for c in range(6):
        a0, a1, a2 = _cross(nu[0], nu[1], nu[2], x[0, c], x[1, c], x[2, c])
        b0, b1, b2 = _cross(nu[3], nu[4], nu[5], x[3, c], x[4, c], x[5, c])
        d0, d1, d2 = _cross(nu[0], nu[1], nu[2], x[3, c], x[4, c], x[5, c])
        out[0, c], out[1, c], out[2, c] = a0 + b0, a1 + b1, a2 + b2
        out[3, c], out[4, c], out[5, c] = d0, d1, d2


@leaf_linear
def _bar_mul(f, x, out):
    """``out = x ×* f`` for the wrench ``f = (n, F)`` and the twist columns ``x (6, k)``:
    ``(x_ω × n + x_v × F, x_ω × F)``."""
    for c in range(3):
        a0, a1, a2 = _cross(x[0, c], x[1, c], x[2, c], f[0], f[1], f[2])
        b0, b1, b2 = _cross(x[3, c], x[4, c], x[5, c], f[3], f[4], f[5])
        d0, d1, d2 = _cross(x[0, c], x[1, c], x[2, c], f[3], f[4], f[5])
        out[0, c], out[1, c], out[2, c] = a0 + b0, a1 + b1, a2 + b2
        out[3, c], out[4, c], out[5, c] = d0, d1, d2


@leaf_linear
def _q_mul(q, x, out, scale, add):
    """``out = scale · [x; q × x]`` (``add``: ``+=``) for the columns of ``x (3, k)``."""
    for c in range(3):
        b0, b1, b2 = _cross(q[0], q[1], q[2], x[0, c], x[1, c], x[2, c])
        if not add:
            for a in range(6):
                out[a, c] = 0.0
        out[0, c] += scale * x[0, c]
        out[1, c] += scale * x[1, c]
        out[2, c] += scale * x[2, c]
        out[3, c] += scale * b0
        out[4, c] += scale * b1
        out[5, c] += scale * b2


@_leaf
def _add_point(out, m, y0, y1, y2):
    """Add a point of weight ``m`` at ``y`` to the spatial inertia ``out (6, 6)`` about the origin:
    ``[[m (|y|² 1 − y yᵀ), m [y]×], [−m [y]×, m 1]]``."""
    yv = (y0, y1, y2)
    yy = y0 * y0 + y1 * y1 + y2 * y2
    for a in range(3):
        for b in range(3):
            out[a, b] += m * ((yy if a == b else 0.0) - yv[a] * yv[b])
        out[3 + a, 3 + a] += m
    s0, s1, s2 = m * y0, m * y1, m * y2
    out[0, 4] -= s2
    out[0, 5] += s1
    out[1, 3] += s2
    out[1, 5] -= s0
    out[2, 3] -= s1
    out[2, 4] += s0
    out[4, 0] -= s2
    out[5, 0] += s1
    out[3, 1] += s2
    out[5, 1] -= s0
    out[3, 2] -= s1
    out[4, 2] += s0


@_leaf
def _inertias(el, damped, rot, ye, bks):
    """Per link the spatial inertia ``bks[k, 0]`` and (``damped``) drag ``bks[k, 2]`` about the origin: the
    elements at ``ye`` and the links' rotary terms."""
    links, wts, rk = el[0], el[2], el[3]
    for k in range(bks.shape[0]):
        tv = (rot[k, 0, 2], rot[k, 1, 2], rot[k, 2, 2])
        bks[k, 0] = 0.0
        bks[k, 2] = 0.0
        for a in range(3):
            for b in range(3):
                tab = tv[a] * tv[b]
                perp = (1.0 if a == b else 0.0) - tab
                bks[k, 0, a, b] = rk[0, k] * perp + rk[1, k] * tab
                if damped:
                    bks[k, 2, a, b] = rk[2, k] * perp
    for e in range(links.shape[0]):
        lk = links[e]
        _add_point(bks[lk, 0], wts[0, e], ye[e, 0], ye[e, 1], ye[e, 2])
        if damped:
            _add_point(bks[lk, 2], wts[1, e], ye[e, 0], ye[e, 1], ye[e, 2])


@leaf_linear
def _matrix(h, el, damped, kv, geo, sv, ws, iw, jw):
    """The exact Newton matrix ``2 ∂R/∂θ_{n+1}`` (:meth:`~morphnet.dynamics.simulate._Stepper.newton_matrix`,
    :func:`morphnet.dynamics.inertia.newton_generators`) at the state of the last :func:`_residual` (loads
    to order 2): diagonal blocks ``jw[0]``, upper generators ``jw[1], jw[2]`` (``G_j``, ``V_i`` + the loads'),
    lower ones ``jw[3], jw[4]`` (the loads' ``F_j``, ``[B_jᵀ G_j; I_j G_j]``; ``G_i``, ``2 [ζ_i; η_i]``)."""
    ll = geo[0]
    rot, pts, ax, rc, hd, hg, hf = ws[0], ws[1], ws[2], ws[3], ws[12], ws[13], ws[14]
    kin, ye = iw[0], iw[1]
    w, dw, pv, pa, mom, frc = kin[0], kin[1], kin[2], kin[3], kin[4], kin[5]
    mid, vel, acc = sv[0], sv[1], sv[2]
    ud, ug, uv, lp, lq = jw[0], jw[1], jw[2], jw[3], jw[4]
    nus, accs, m66, bks = jw[5], jw[6], jw[7], jw[8]
    ic, bc, t66 = m66[0], m66[1], m66[2]
    wc, phi = jw[9][0], jw[9][1]
    m63, m33, vec = jw[10], jw[11], jw[12]
    g, zeta, eta, tmp, qpsi = m63[0], m63[2], m63[3], m63[4], m63[5]
    psi, conf, rate = m33[0], m33[1], m33[2]
    nj = ll.shape[0] - 1
    rh = hg.shape[1]
    cv = 2.0 / h
    _inertias(el, damped, rot, ye, bks)
    for k in range(nj + 1):  # per link: the twist, the spatial acceleration, the inertia and B_k
        nu, sa = nus[k], accs[k]
        p0, p1, p2 = pts[k, 0], pts[k, 1], pts[k, 2]
        x0, x1, x2 = _cross(w[k, 0], w[k, 1], w[k, 2], p0, p1, p2)
        y0, y1, y2 = _cross(dw[k, 0], dw[k, 1], dw[k, 2], p0, p1, p2)
        u0, u1, u2 = _cross(w[k, 0], w[k, 1], w[k, 2], pv[k, 0], pv[k, 1], pv[k, 2])
        for a in range(3):
            nu[a] = w[k, a]
            sa[a] = dw[k, a]
        nu[3], nu[4], nu[5] = pv[k, 0] - x0, pv[k, 1] - x1, pv[k, 2] - x2
        sa[3], sa[4], sa[5] = pa[k, 0] - y0 - u0, pa[k, 1] - y1 - u1, pa[k, 2] - y2 - u2
        inert = bks[k, 0]
        bk = bks[k, 1]
        _crf_mul(nu, inert, t66)  # X = ν ×* I; B_k = X + Xᵀ + (· ×* I ν) (+ C_k)
        for a in range(6):
            acc_ = 0.0
            for b in range(6):
                acc_ += inert[a, b] * nu[b]
            vec[0, a] = acc_
        _crfbar(vec[0], bk)
        for a in range(6):
            for b in range(6):
                bk[a, b] += t66[a, b] + t66[b, a]
        if damped:
            for a in range(6):
                for b in range(6):
                    bk[a, b] += bks[k, 2, a, b]
    ic[:] = 0.0
    bc[:] = 0.0
    wc[:] = 0.0
    basis = vec[1]
    for j in range(nj, 0, -1):
        i = j - 1
        i0 = 3 * i
        for a in range(6):
            for b in range(6):
                ic[a, b] += bks[j, 0, a, b]
                bc[a, b] += bks[j, 1, a, b]
        for a in range(3):
            wc[a] += mom[j, a]
            wc[3 + a] += frc[j, a]
        z = ax[i]
        q0, q1, q2 = pts[j, 0], pts[j, 1], pts[j, 2]
        qv = pts[j]
        _q_mul(qv, z, g, 1.0, False)
        th_, vl, ac = mid[i0 : i0 + 3], vel[i0 : i0 + 3], acc[i0 : i0 + 3]
        co = _coefficients(th_[0], th_[1], th_[2], rc[i])
        fr = rot[j]
        dv = vec[2]
        dv2 = vec[3]
        for c in range(3):  # the columns of R DJ_r[e_c] θ̇, R (DJ_r[e_c] θ̈ + ∂(DJ_r[θ̇]θ̇)[e_c]), R ∂_θ̇(…)[e_c]
            basis[:] = 0.0
            basis[c] = 1.0
            _dj(th_, basis, vl, co, dv)
            for a in range(3):
                psi[a, c] = fr[a, 0] * dv[0] + fr[a, 1] * dv[1] + fr[a, 2] * dv[2]
            _dj(th_, vl, basis, co, dv2)
            for a in range(3):
                dv2[a] += dv[a]
            for a in range(3):
                rate[a, c] = fr[a, 0] * dv2[0] + fr[a, 1] * dv2[1] + fr[a, 2] * dv2[2]
            _dj(th_, basis, ac, co, dv)
            _dd(th_, vl, basis, co, dv)
            for a in range(3):
                conf[a, c] = fr[a, 0] * dv[0] + fr[a, 1] * dv[1] + fr[a, 2] * dv[2]
        prv, own, pra = nus[i], nus[j], accs[i]  # ν_{j−1}, ν_j, a_{j−1}
        _q_mul(qv, psi, qpsi, 1.0, False)
        _crm_mul(prv, g, zeta, 1.0, False)  # ζᶜ
        for a in range(6):
            for b in range(3):
                zeta[a, b] += qpsi[a, b]
        _crm_mul(prv, zeta, eta, 1.0, False)  # ηᶜ
        _crm_mul(own, qpsi, eta, 1.0, True)
        _crm_mul(pra, g, eta, 1.0, True)
        _q_mul(qv, conf, eta, 1.0, True)
        _crm_mul(prv, g, tmp, 1.0 / h, False)  # ηʳ / h
        _crm_mul(own, g, tmp, 1.0 / h, True)
        _q_mul(qv, rate, tmp, 1.0 / h, True)
        for a in range(6):
            for b in range(3):
                zeta[a, b] = 0.5 * zeta[a, b] + g[a, b] / h
                eta[a, b] = 0.5 * eta[a, b] + tmp[a, b] + 2.0 * g[a, b] / (h * h)
        # upper: G_j and V_j (+ the loads' F_j on their rows); lower: [F_j; Bᵀ G_j; I G_j], [G_j; 2ζ; 2η]
        up, vv, pp, qq = ug[i], uv[i], lp[i], lq[i]
        for a in range(6):
            for b in range(3):
                up[a, b] = g[a, b]
        _mul(bc, zeta, qpsi, 2.0, False)  # 2 (B ζ + I η): the inertial part of V less the rotation's
        _mul(ic, eta, qpsi, 2.0, True)
        _bar_mul(wc, g, vv)
        for a in range(6):
            for b in range(3):
                vv[a, b] += qpsi[a, b]
        for a in range(rh):
            for b in range(3):
                vv[a, b] += hf[i, a, b]
                pp[a, b] = hf[i, a, b]
                qq[a, b] = hg[i, a, b]
        _mul_tn(bc, g, pp[rh : rh + 6])
        _mul(ic, g, pp[rh + 6 : rh + 12], 1.0, False)
        for a in range(6):
            for b in range(3):
                qq[rh + a, b] = 2.0 * zeta[a, b]
                qq[rh + 6 + a, b] = 2.0 * eta[a, b]
        # diagonal: the inertial part Pᵀ Q = Gᵀ 2 (B ζ + I η), the change of Z_j with θ_j against R_jᵀ Φ_j,
        # the loads', τK
        d = ud[i]
        _mul_tn(g, qpsi, d)
        h0, h1, h2 = _cross(q0, q1, q2, wc[3], wc[4], wc[5])
        phi[0], phi[1], phi[2] = wc[0] - h0, wc[1] - h1, wc[2] - h2
        o0 = fr[0, 0] * phi[0] + fr[1, 0] * phi[1] + fr[2, 0] * phi[2]  # R_jᵀ Φ_j
        o1 = fr[0, 1] * phi[0] + fr[1, 1] * phi[1] + fr[2, 1] * phi[2]
        o2 = fr[0, 2] * phi[0] + fr[1, 2] * phi[1] + fr[2, 2] * phi[2]
        b0, b1, c0, c1 = co[0], co[1], co[3], co[4]
        w0, w1, w2 = th_[0], th_[1], th_[2]
        bw0, bw1, bw2 = _cross(o0, o1, o2, w0, w1, w2)  # body × w
        x0, x1, x2 = _cross(w0, w1, w2, o0, o1, o2)
        ww0, ww1, ww2 = _cross(w0, w1, w2, x0, x1, x2)  # w × (w × body)
        for kk in range(
            3
        ):  # column k: −b1 w_k (o × w) − b0 o × e_k + c1 w_k w × (w × o) + c0 ((o × e_k) × w + (o × w) × e_k)
            wk = th_[kk]
            e0, e1, e2 = (1.0 if kk == 0 else 0.0), (1.0 if kk == 1 else 0.0), (1.0 if kk == 2 else 0.0)
            y0, y1, y2 = _cross(o0, o1, o2, e0, e1, e2)
            u0, u1, u2 = _cross(y0, y1, y2, w0, w1, w2)
            p0, p1, p2 = _cross(bw0, bw1, bw2, e0, e1, e2)
            d[0, kk] += -b1 * wk * bw0 - b0 * y0 + c1 * wk * ww0 + c0 * (u0 + p0)
            d[1, kk] += -b1 * wk * bw1 - b0 * y1 + c1 * wk * ww1 + c0 * (u1 + p1)
            d[2, kk] += -b1 * wk * bw2 - b0 * y2 + c1 * wk * ww2 + c0 * (u2 + p2)
        for a in range(3):
            for b in range(3):
                d[a, b] += hd[i, a, b]
            d[a, a] += cv * kv[i0 + a]


@_leaf
def _positive3(a):
    """Whether the symmetric part of ``a (3, 3)`` is positive definite (its Cholesky factorisation)."""
    s10, s20, s21 = 0.5 * (a[1, 0] + a[0, 1]), 0.5 * (a[2, 0] + a[0, 2]), 0.5 * (a[2, 1] + a[1, 2])
    if not a[0, 0] > 0:
        return False
    l00 = math.sqrt(a[0, 0])
    l10, l20 = s10 / l00, s20 / l00
    d1 = a[1, 1] - l10 * l10
    if not d1 > 0:
        return False
    l21 = (s21 - l20 * l10) / math.sqrt(d1)
    return a[2, 2] - l20 * l20 - l21 * l21 > 0


@leaf_linear
def _factor(jw):
    """The elimination of :func:`morphnet.physics.hessian._unsymmetric_sweep` on the generators of
    :func:`_matrix`, from the base: per joint the pivot's inverse (``jw[13]``), ``β_j`` (``jw[14]``) and
    ``γ_j`` (``jw[15]``). False at the first pivot whose symmetric part is not positive definite."""
    ud, ug, uv, lp, lq = jw[0], jw[1], jw[2], jw[3], jw[4]
    pinv, beta, gamma = jw[13], jw[14], jw[15]
    gam, ptg = jw[16], jw[17]
    piv = jw[11][3]
    nj, rl = ud.shape[0], lp.shape[1]
    gam[:] = 0.0
    for j in range(nj):
        pj, vj, bj, cj = lp[j], uv[j], beta[j], gamma[j]
        for a in range(3):  # P_jᵀ Γ, then the pivot
            for c in range(6):
                ptg[a, c] = 0.0
        for r in range(rl):
            for a in range(3):
                f = pj[r, a]
                for c in range(6):
                    ptg[a, c] += f * gam[r, c]
        for a in range(3):
            for b in range(3):
                acc = ud[j, a, b]
                for c in range(6):
                    acc += ptg[a, c] * vj[c, b]
                piv[a, b] = acc
        if not _positive3(piv):
            return False
        pi = pinv[j]
        for r in range(3):
            for c in range(3):
                r1, r2, c1, c2 = (c + 1) % 3, (c + 2) % 3, (r + 1) % 3, (r + 2) % 3
                pi[r, c] = piv[r1, c1] * piv[r2, c2] - piv[r1, c2] * piv[r2, c1]
        det = piv[0, 0] * pi[0, 0] + piv[0, 1] * pi[1, 0] + piv[0, 2] * pi[2, 0]
        for r in range(3):
            for c in range(3):
                pi[r, c] /= det
        for a in range(3):
            for c in range(6):
                ptg[a, c] += ug[j, c, a]
        for a in range(3):
            for c in range(6):
                bj[a, c] = -(pi[a, 0] * ptg[0, c] + pi[a, 1] * ptg[1, c] + pi[a, 2] * ptg[2, c])
        for r in range(rl):
            g0, g1, g2 = lq[j, r, 0], lq[j, r, 1], lq[j, r, 2]
            for c in range(6):
                f = gam[r, c]
                g0 += f * vj[c, 0]
                g1 += f * vj[c, 1]
                g2 += f * vj[c, 2]
            cj[r, 0], cj[r, 1], cj[r, 2] = g0, g1, g2
            for c in range(6):
                gam[r, c] += g0 * bj[0, c] + g1 * bj[1, c] + g2 * bj[2, c]
    return True


@leaf_linear
def _solve(rhs, jw, x):
    """``x = A⁻¹ rhs`` from the factors of the last :func:`_factor`."""
    uv, lp = jw[2], jw[3]
    pinv, beta, gamma = jw[13], jw[14], jw[15]
    phi, g6, t3 = jw[18][0], jw[18][1], jw[18][2]
    nj, rl = lp.shape[0], lp.shape[1]
    phi[:] = 0.0
    for j in range(nj):
        for a in range(3):
            acc = rhs[3 * j + a]
            for r in range(rl):
                acc -= lp[j, r, a] * phi[r]
            t3[a] = acc
        for a in range(3):
            x[3 * j + a] = pinv[j, a, 0] * t3[0] + pinv[j, a, 1] * t3[1] + pinv[j, a, 2] * t3[2]
        for r in range(rl):
            phi[r] += (
                gamma[j, r, 0] * x[3 * j] + gamma[j, r, 1] * x[3 * j + 1] + gamma[j, r, 2] * x[3 * j + 2]
            )
    g6[:] = 0.0
    for j in range(nj - 1, -1, -1):
        for a in range(3):
            acc = x[3 * j + a]
            for r in range(6):
                acc += beta[j, a, r] * g6[r]
            x[3 * j + a] = acc
        for r in range(6):
            g6[r] += uv[j, r, 0] * x[3 * j] + uv[j, r, 1] * x[3 * j + 1] + uv[j, r, 2] * x[3 * j + 2]


@_leaf
def _step(
    th, v, a, ap, mode, ui, h, geo, el, kv, damped, tol, max_iter, refresh, held, ws, iw, jw, sv, x, vo, ao
):  # fmt: skip
    """One midpoint step from ``(θ, θ̇) = (th, v)`` with the last two steps' accelerations ``a, ap``: ``x, vo``
    the new state, ``ao = (θ̇_{n+1} − θ̇_n)/h``; the predictor of ``mode`` (that of
    :func:`morphnet.dynamics.fused._step`). ``held``: ``jw`` holds the factors of an earlier step at this
    ``h``, used until the rule of :attr:`~morphnet.dynamics.simulate.SimulationOptions.refresh` asks for a new
    matrix. Returns
    ``(converged, iterations, mode, held)``, ``held`` whether ``jw`` holds factors after the step."""
    n = th.shape[0]
    for i in range(n):
        if mode == 0:
            x[i] = th[i] + h * v[i] + h * h * (0.5 * a[i] + (5.0 / 12.0) * (a[i] - ap[i]))
        else:
            x[i] = th[i] + h * v[i] + 0.5 * h * h * ap[i]
    rhs, z = sv[4], sv[5]
    converged = False
    it = 0
    last = 0.0
    rho = 0.0
    since = 0  # iterations of this step with the held matrix
    was_fresh = False  # the last correction's matrix was built at its iterate
    for _ in range(max_iter):
        fresh = not held or refresh == 1 or since >= refresh or (since >= 2 and rho > CHORD_RHO)
        _residual(th, v, x, ui, h, 2 if fresh else 1, geo, el, kv, damped, ws, iw, sv)
        it += 1
        if fresh:
            _matrix(h, el, damped, kv, geo, sv, ws, iw, jw)
            held = _factor(jw)
            since = 0
            if not held:
                break
        since += 1
        res = sv[3]
        for i in range(n):
            rhs[i] = -2.0 * res[i]
        _solve(rhs, jw, z)
        big = 0.0
        ok = True
        for i in range(n):
            if not np.isfinite(z[i]):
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
    held = held and converged and not (since >= 2 and rho > CHORD_RHO)  # the next step's matrix
    e_taylor = 0.0
    e_extrap = 0.0
    for i in range(n):
        vm = (x[i] - th[i]) / h
        vo[i] = 2.0 * vm - v[i]
        ao[i] = 2.0 * (vm - v[i]) / h
        base = th[i] + h * v[i]
        e_taylor = max(e_taylor, abs(base + h * h * (0.5 * a[i] + (5.0 / 12.0) * (a[i] - ap[i])) - x[i]))
        e_extrap = max(e_extrap, abs(base + 0.5 * h * h * ap[i] - x[i]))
    return converged, it, 0 if e_taylor <= e_extrap else 1, held


@_jit
def _run(
    geo, el, kv, damped, ui, h, keep, tol, max_iter, refresh, step0,
    theta, rate, accel, status, modes, iters, done, held, factors,
    out_theta, out_rate, out_iters, out_status, out_done,
):  # fmt: skip
    """Steps ``step0 + 1 …`` of every sample (``ui (B, S, 3, n_int)``: the internal actuation at the step's
    midpoint and at its halves' midpoints); the state arrays (``accel (B, 2, 3N)``: the last two steps'
    accelerations; ``modes``: each sample's predictor; ``held``: whether ``factors`` (per sample the arrays
    of :data:`_HELD` in ``jw``) hold the factors of a full step's matrix) are updated in place and the kept
    steps (``keep (S,)``) written to the outputs."""
    n = theta.shape[1]
    nj = n // 3
    ws, iw, jw, sv = _scratch_of(nj, el, geo)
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
        hb = held[b]
        if hb:
            _copy_factors(factors, b, jw, TRUE)
        kept = 0
        for j in range(ui.shape[1]):
            if st != _FAILED:
                conv, it, md, hb = _step(
                    th, v, a, ap, md, ui[b, j, 0], h, geo, el, kv, damped, tol, max_iter, refresh, hb,
                    ws, iw, jw, sv, x, vo, ao,
                )  # fmt: skip
                itb += it
                halved = not conv
                if halved:  # the halves' matrices (at h/2) replace the held one
                    hb = False
                    c1, i1, _m, _h = _step(
                        th, v, a, a, TAYLOR, ui[b, j, 1], hh, geo, el, kv, damped, tol, max_iter, refresh,
                        FALSE, ws, iw, jw, sv, x1, v1, a1,
                    )  # fmt: skip
                    itb += i1
                    if c1:
                        conv, i2, _m, _h = _step(
                            x1, v1, a1, a1, TAYLOR, ui[b, j, 2], hh, geo, el, kv, damped, tol, max_iter,
                            refresh, FALSE, ws, iw, jw, sv, x, vo, ao,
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
        held[b] = hb
        if hb:
            _copy_factors(factors, b, jw, FALSE)


@_jit
def _copy_factors(factors, b, jw, load):
    """Sample ``b``'s held factors (the arrays :data:`_HELD` of ``jw``) into ``jw`` (``load``) or out."""
    if load:
        jw[2][:], jw[3][:], jw[13][:] = factors[0][b], factors[1][b], factors[2][b]
        jw[14][:], jw[15][:] = factors[3][b], factors[4][b]
    else:
        factors[0][b][:], factors[1][b][:], factors[2][b][:] = jw[2], jw[3], jw[13]
        factors[3][b][:], factors[4][b][:] = jw[14], jw[15]


@_jit
def _scratch_of(nj, el, geo):
    ws, iw, sv, jw = _scratch(nj, el[0].shape[0], geo[3].shape[0], geo[5].shape[0], geo[14].shape[0])
    return ws, iw, jw, sv


@_jit
def _attempts(geo, el, kv, damped, tol, max_iter, refresh, theta, rate, accel, ui, h, x, vo, ao, conv, iters):
    """One step of each sample ``b`` at its own ``h[b]`` (the adaptive mode's attempts) from the predictor
    ``θ + h θ̇ + ½h² accel``: ``x, vo, ao`` the new states, ``conv``, ``iters`` per sample."""
    n = theta.shape[1]
    ws, iw, jw, sv = _scratch_of(n // 3, el, geo)
    for b in range(theta.shape[0]):
        c, it, _m, _h = _step(
            theta[b], rate[b], accel[b], accel[b], EXTRAPOLATED, ui[b], h[b], geo, el, kv, damped, tol,
            max_iter, refresh, FALSE,
            ws, iw, jw, sv, x[b], vo[b], ao[b],
        )  # fmt: skip
        conv[b] = c
        iters[b] = it


@_jit
def _system_batch(geo, el, kv, damped, th, v, x, ui, h, res, jac, rhs, sol, ok):
    """Tests: the residual ``R (B, 3N)``, the dense Newton matrix ``(B, 3N, 3N)`` at iterates ``x`` and the
    solve of ``rhs (B, 3N)`` with it by the structured elimination (``sol``, ``ok``: whether it factored)."""
    n = th.shape[1]
    ws, iw, jw, sv = _scratch_of(n // 3, el, geo)
    for b in range(th.shape[0]):
        _residual(th[b], v[b], x[b], ui[b], h, HESSIAN, geo, el, kv, damped, ws, iw, sv)
        _matrix(h, el, damped, kv, geo, sv, ws, iw, jw)
        for i in range(n):
            res[b, i] = sv[3, i]
        ud, ug, uv, lp, lq = jw[0], jw[1], jw[2], jw[3], jw[4]
        for r in range(n // 3):
            for c in range(n // 3):
                blk = jac[b, 3 * r : 3 * r + 3, 3 * c : 3 * c + 3]
                if r == c:
                    blk[:] = ud[r]
                elif r < c:
                    _mul_tn(ug[r], uv[c], blk)
                else:
                    _mul_tn(lp[r], lq[c], blk)
        ok[b] = _factor(jw)
        if ok[b]:
            _solve(rhs[b], jw, sol[b])


@_jit
def _energies_batch(geo, el, theta, rate, ui, out):
    """Kinetic, elastic and load energies ``out (K, 3)`` of the states ``theta, rate (K, 3N)`` at the internal
    actuations ``ui (K, n_int)`` (:meth:`~morphnet.dynamics.simulate._Stepper.energies`)."""
    n = theta.shape[1]
    ws, iw, _jw, sv = _scratch_of(n // 3, el, geo)
    zero = np.zeros(n)
    stiff, rest = geo[1], geo[2]
    links, off, wts, rk = el
    rot = ws[0]
    w, pv = iw[0][0], iw[0][2]
    for b in range(theta.shape[0]):
        total = _evaluate(theta[b], ui[b], GRADIENT, geo, ws)  # the joint axes too
        _inertial(theta[b], rate[b], zero, el, FALSE, geo, ws, iw, sv[3])
        kin = 0.0
        for e in range(links.shape[0]):
            lk = links[e]
            fr = rot[lk]
            o0, o1, o2 = off[e, 0], off[e, 1], off[e, 2]
            s0 = fr[0, 0] * o0 + fr[0, 1] * o1 + fr[0, 2] * o2
            s1 = fr[1, 0] * o0 + fr[1, 1] * o1 + fr[1, 2] * o2
            s2 = fr[2, 0] * o0 + fr[2, 1] * o1 + fr[2, 2] * o2
            x0, x1, x2 = _cross(w[lk, 0], w[lk, 1], w[lk, 2], s0, s1, s2)
            v0, v1, v2 = pv[lk, 0] + x0, pv[lk, 1] + x1, pv[lk, 2] + x2
            kin += wts[0, e] * (v0 * v0 + v1 * v1 + v2 * v2)
        for k in range(rot.shape[0]):
            w0, w1, w2 = w[k, 0], w[k, 1], w[k, 2]
            tw = rot[k, 0, 2] * w0 + rot[k, 1, 2] * w1 + rot[k, 2, 2] * w2
            kin += rk[0, k] * (w0 * w0 + w1 * w1 + w2 * w2 - tw * tw) + rk[1, k] * tw * tw
        ela = 0.0
        for i in range(n):
            d = theta[b, i] - rest[i]
            ela += stiff[i] * d * d
        out[b, 0] = 0.5 * kin
        out[b, 1] = 0.5 * ela
        out[b, 2] = total - 0.5 * ela


# --------------------------------------------------------------------------------------------- python side
def system_fused(
    scene: Scene,
    el: Lumped,
    kv: np.ndarray,
    theta: Tensor,
    rate: Tensor,
    x: Tensor,
    u_internal: Tensor,
    h: float,
    rhs: np.ndarray | None = None,
) -> tuple[np.ndarray, ...]:
    """The kernel's midpoint residual ``R (B, 3N)`` of the iterate ``x`` from ``(θ_n, θ̇_n) = (theta, rate)``
    (all ``(B, N, 3)``), its exact Newton matrix ``2 ∂R/∂θ_{n+1}`` ``(B, 3N, 3N)``, the solve of ``rhs
    (B, 3N)`` (default ones) by its structured elimination and whether that factored ``(B,)`` (the forms
    the tests check against :meth:`~morphnet.dynamics.simulate._Stepper.step` and finite differences)."""
    geo = statics.model(scene)
    b, n = theta.shape[0], 3 * scene.n_joints

    def arr(t: Tensor) -> np.ndarray:
        return np.ascontiguousarray(t.detach().double().reshape(b, n).numpy())

    res, jac, sol = np.empty((b, n)), np.empty((b, n, n)), np.empty((b, n))
    ok = np.empty(b, dtype=np.bool_)
    right = np.ones((b, n)) if rhs is None else np.ascontiguousarray(rhs, dtype=float)
    ui = np.ascontiguousarray(u_internal.detach().double().numpy())
    damped = bool(np.any(el.drag > 0))
    kvs = np.ascontiguousarray(kv, dtype=float).reshape(n)
    _system_batch(
        geo, _elements(el), kvs, damped, arr(theta), arr(rate), arr(x), ui, float(h), res, jac, right, sol, ok
    )
    return res, jac, sol, ok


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
    Kelvin–Voigt coefficients ``kv (3N,)``, the checked actuation ``actuation(t, index)``) for the batch
    starting at ``theta, rate`` ``(B, N, 3)`` in the kernel; the kept states of
    :func:`~morphnet.dynamics.fused.drive` (``theta``, ``rate`` ``(B, T, 3N)``)."""
    geo = statics.model(scene)
    b, n = theta.shape[0], 3 * scene.n_joints
    elements = _elements(el)
    kvs = np.ascontiguousarray(kv.detach().double().numpy().reshape(n))
    damped = bool(np.any(el.drag > 0))
    h = float(opts.dt)
    th = np.ascontiguousarray(theta.detach().double().reshape(b, n).numpy()).copy()
    v = np.ascontiguousarray(rate.detach().double().reshape(b, n).numpy()).copy()
    acc = np.zeros((b, 2, n))  # the last two steps' accelerations (the predictor's)
    status = np.zeros(b, dtype=np.int64)
    modes = np.zeros(b, dtype=np.int64)  # the predictor of each sample's next step
    iters = np.zeros(b, dtype=np.int64)
    done = np.zeros(b, dtype=np.int64)
    held = np.zeros(b, dtype=np.bool_)  # whether a sample's factors are held from its last step
    one = _scratch_of(scene.n_joints, elements, geo)[2]
    factors = tuple(np.empty((b, *one[k].shape)) for k in _HELD)

    def kernel(ui: np.ndarray, keep: np.ndarray, step0: int, views: dict[str, np.ndarray]) -> None:
        _run(
            geo, elements, kvs, damped, ui, h, keep, float(opts.tol), int(opts.max_iter), int(opts.refresh),
            step0, th, v, acc, status, modes, iters, done, held, factors,
            views["theta"], views["rate"], views["iterations"], views["status"], views["done"],
        )  # fmt: skip

    return drive(scene, opts, actuation, b, n, progress, kernel)


def attempt_fused(scene: Scene, opts: Any, el: Lumped, kv: Tensor) -> Callable[..., tuple[np.ndarray, ...]]:
    """The adaptive mode's attempts in the kernel (:func:`morphnet.dynamics.fused.attempt_fused`; states
    ``(B, 3N)``)."""
    kvs = np.ascontiguousarray(kv.detach().double().numpy().reshape(-1))
    damped = bool(np.any(el.drag > 0))
    return attempts(_attempts, (statics.model(scene), _elements(el), kvs, damped), opts)


def energies_fused(scene: Scene, el: Lumped) -> Callable[[Tensor, Tensor, Tensor], tuple[Tensor, ...]]:
    """``energies(θ, θ̇, u_internal)`` → kinetic, elastic and load energies ``(K,)`` of the states
    ``(K, N, 3)`` in the kernel (those of :meth:`~morphnet.dynamics.simulate._Stepper.energies`, without its
    per-call torch work: the kept states of a run)."""
    geo, elements = statics.model(scene), _elements(el)

    def energies(theta: Tensor, rate: Tensor, ui: Tensor) -> tuple[Tensor, ...]:
        k = theta.shape[0]
        out = np.empty((k, 3))

        def arr(t: Tensor) -> np.ndarray:
            return np.ascontiguousarray(t.detach().double().reshape(k, -1).numpy())

        _energies_batch(geo, elements, arr(theta), arr(rate), arr(ui), out)
        return tuple(torch.from_numpy(out[:, i].copy()).to(theta.dtype) for i in range(3))

    return energies


def selected(scene: Scene, opts: Any) -> bool:
    """Whether :attr:`~morphnet.dynamics.simulate.SimulationOptions.backend` selects the kernel."""
    if opts.backend == "torch":
        return False
    reason = supports(scene)
    cpu = torch.device(opts.device).type == "cpu"
    if opts.backend == "fused":
        if reason is not None or not cpu:
            raise ValueError(f"backend='fused' does not cover this simulation: {reason or 'a CUDA device'}")
        return available()
    if reason is not None or not cpu or opts.dtype != torch.float64:
        return False
    return available()
