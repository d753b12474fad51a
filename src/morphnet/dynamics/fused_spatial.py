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
midpoint residual, the predictor ``θ_n + hθ̇_n + ½h²θ̈``, Newton with the matrix ``4M/h² + (2/h)C + H``
(no derivatives of ``M`` and ``c``) rebuilt every ``refresh`` iterations, the same stopping rule, a failed
step redone as two half steps and then flagged ``FAILED``. The matrix is semiseparable: the mass and drag
generators of :func:`~morphnet.dynamics.inertia.generators` (``G_j = [Z_j; [q_j]× Z_j]``, rank 6), whose
leading rows are the loads' ``G_j = Z_j`` (or, with dipoles, all six), share their row generators with the
Hessian's, so the column generators add; it is factored by the statics' tip-to-base elimination with 3 × 3
pivots (:func:`morphnet.physics.fused_spatial.factor_structured`, O(N), whose positive definiteness is the
matrix's) when it is rebuilt, and each iteration solves with the factors
(:func:`~morphnet.physics.fused_spatial.solve_factored`). Motions equal the torch path's to the Newton
tolerance (the same iterates, up to rounding).

Scope: the spatial scenes :func:`morphnet.physics.fused_spatial.supports` covers (uniform fields, tip
forces, gravity, parallel tendons, point dipoles at any ``N``: no dense factorisation), CPU; ``auto`` also
needs float64. Everything else (tendons between disks) runs the torch path.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch import Tensor

from morphnet.dynamics.fused import attempts, drive
from morphnet.dynamics.inertia import Lumped
from morphnet.physics import fused_spatial as statics
from morphnet.physics.fused import available
from morphnet.physics.fused_spatial import dense_hessian as _dense_hessian
from morphnet.physics.fused_spatial import evaluate_loads as _evaluate
from morphnet.physics.fused_spatial import factor_structured as _factor
from morphnet.physics.fused_spatial import solve_factored as _solve_factored
from morphnet.physics.fused_spatial import workspace as _workspace
from morphnet.physics.so3 import SERIES_BELOW
from morphnet.util.jit import jit as _jit

if TYPE_CHECKING:
    from morphnet.physics.scene import Scene

__all__ = ["attempt_fused", "run_fused", "selected", "supports", "system_fused"]

_FAILED = 2
_HALVED = 1
_SMALL = SERIES_BELOW * SERIES_BELOW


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
    """Scratch arrays of one sample: the loads' workspace, the Newton matrix's (rank-6 generators), the
    inertia's (per link ``(N + 1, 3)``: ω, α, base velocity and acceleration, moment and force; element
    positions ``(n_e, 3)``; per link ``S0, S1, A``; 3 × 3 scratch) and the state vectors ``(6, 3N)``."""
    ws = _workspace(nj, n_p, n_v, n_d)
    nws = _workspace(nj, 0, 0, 1)
    iw = (
        np.empty((6, nj + 1, 3)),
        np.empty((n_e, 3)),
        np.empty(nj + 1),
        np.empty((nj + 1, 3)),
        np.empty((nj + 1, 3, 3)),
        np.empty((7, 3, 3)),
    )
    sv = np.empty((6, 3 * nj))
    return ws, nws, iw, sv


@_jit
def _cross(a0, a1, a2, b0, b1, b2):
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@_jit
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


@_jit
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


@_jit
def _matrix(ca, cv, el, damped, kv, geo, ws, iw, nws):
    """The Newton matrix ``ca M + cv (C_f + τK) + H`` as diagonal blocks and rank-6 generators in
    ``nws[12..14]`` (:meth:`~morphnet.dynamics.simulate._Stepper.newton_matrix`: the generators of
    :func:`morphnet.dynamics.inertia.generators` stacked onto the loads' Hessian of the last order-2
    evaluation, the row generators shared), at the element positions of the last :func:`_inertial`."""
    ll = geo[0]
    links, wts, rk = el[0], el[2], el[3]
    rot, pts, ax, hd, hg, hf = ws[0], ws[1], ws[2], ws[12], ws[13], ws[14]
    nd, ng, nf = nws[12], nws[13], nws[14]
    ye, s0, s1, am, tmp = iw[1], iw[2], iw[3], iw[4], iw[5]
    nj = ll.shape[0] - 1
    coupled = hg.shape[1] == 6  # the loads' generators already [Z; [q]× Z] (dipoles)
    for k in range(nj + 1):  # per link: Σ w_e, Σ w_e y_e, Σ w_e (|y|² I − y yᵀ) + I_k
        tx, ty, tz = rot[k, 0, 2], rot[k, 1, 2], rot[k, 2, 2]
        spin = ca * rk[0, k] + (cv * rk[2, k] if damped else 0.0)
        axl = ca * rk[1, k]
        s0[k] = 0.0
        tv = (tx, ty, tz)
        for a in range(3):
            s1[k, a] = 0.0
            for b in range(3):
                tab = tv[a] * tv[b]
                am[k, a, b] = spin * ((1.0 if a == b else 0.0) - tab) + axl * tab
    for e in range(links.shape[0]):
        lk = links[e]
        we = ca * wts[0, e] + (cv * wts[1, e] if damped else 0.0)
        y0, y1, y2 = ye[e, 0], ye[e, 1], ye[e, 2]
        yy = y0 * y0 + y1 * y1 + y2 * y2
        s0[lk] += we
        yv = (y0, y1, y2)
        for a in range(3):
            s1[lk, a] += we * yv[a]
            for b in range(3):
                am[lk, a, b] += we * ((yy if a == b else 0.0) - yv[a] * yv[b])
    qx, sx, top, bot, wm = tmp[0], tmp[1], tmp[2], tmp[3], tmp[4]
    big_s0 = 0.0
    ba, b1 = tmp[5], tmp[6, 0]
    ba[:] = 0.0
    b1[:] = 0.0
    for j in range(nj, 0, -1):
        big_s0 += s0[j]
        for a in range(3):
            b1[a] += s1[j, a]
            for b in range(3):
                ba[a, b] += am[j, a, b]
        q0, q1, q2 = pts[j, 0], pts[j, 1], pts[j, 2]
        qx[0, 0] = qx[1, 1] = qx[2, 2] = 0.0
        qx[0, 1], qx[0, 2], qx[1, 2] = -q2, q1, -q0
        qx[1, 0], qx[2, 0], qx[2, 1] = q2, -q1, q0
        sx[0, 0] = sx[1, 1] = sx[2, 2] = 0.0
        sx[0, 1], sx[0, 2], sx[1, 2] = -b1[2], b1[1], -b1[0]
        sx[1, 0], sx[2, 0], sx[2, 1] = b1[2], -b1[1], b1[0]
        # wm = A + [S1]× [q]× (top) ; S0 [q]× − [S1]× (bottom)
        for a in range(3):
            for b in range(3):
                acc = ba[a, b]
                for c in range(3):
                    acc += sx[a, c] * qx[c, b]
                wm[a, b] = acc
        z = ax[j - 1]
        g = ng[j - 1]
        fo = nf[j - 1]
        for a in range(3):
            for b in range(3):
                tp = 0.0
                bt = 0.0
                qz = 0.0
                for c in range(3):
                    tp += wm[a, c] * z[c, b]
                    bt += (big_s0 * qx[a, c] - sx[a, c]) * z[c, b]
                    qz += qx[a, c] * z[c, b]
                top[a, b] = tp
                bot[a, b] = bt
                g[a, b] = z[a, b]
                g[3 + a, b] = qz
                fo[a, b] = tp + hf[j - 1, a, b]
                fo[3 + a, b] = bt + (hf[j - 1, 3 + a, b] if coupled else 0.0)
        blk = nd[j - 1]
        for a in range(3):
            for b in range(3):
                acc = 0.0
                for c in range(3):
                    acc += z[c, a] * top[c, b] + g[3 + c, a] * bot[c, b]
                wm[a, b] = acc
        i0 = 3 * (j - 1)
        for a in range(3):
            for b in range(3):
                blk[a, b] = hd[j - 1, a, b] + 0.5 * (wm[a, b] + wm[b, a])
            blk[a, a] += cv * kv[i0 + a]


@_jit
def _step(th, v, a, ui, h, geo, el, kv, damped, tol, max_iter, refresh, ws, nws, iw, sv, x, vo, ao):
    """One midpoint step from ``(θ, θ̇) = (th, v)`` with the last step's mean acceleration ``a``: ``x, vo``
    the new state, ``ao = (θ̇_{n+1} − θ̇_n)/h``. Returns ``(converged, iterations)``."""
    n = th.shape[0]
    k = geo[1]
    for i in range(n):
        x[i] = th[i] + h * v[i] + 0.5 * h * h * a[i]
    ca = 4.0 / (h * h)
    cv = 2.0 / h
    rhs, z = sv[4], sv[5]
    converged = False
    it = 0
    last = 0.0
    for kk in range(max_iter):
        fresh = kk % refresh == 0
        _residual(th, v, x, ui, h, 2 if fresh else 1, geo, el, kv, damped, ws, iw, sv)
        it += 1
        if fresh:
            _matrix(ca, cv, el, damped, kv, geo, ws, iw, nws)
            if not _factor(0.0, k, nws):
                break
        res = sv[3]
        for i in range(n):
            rhs[i] = -2.0 * res[i]
        _solve_factored(rhs, nws, z)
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
        if big < tol or (rho < 1.0 and rho * big < tol * (1.0 - rho)):
            converged = True
            break
    for i in range(n):
        vm = (x[i] - th[i]) / h
        vo[i] = 2.0 * vm - v[i]
        ao[i] = 2.0 * (vm - v[i]) / h
    return converged, it


@_jit
def _run(
    geo, el, kv, damped, ui, h, keep, tol, max_iter, refresh, step0,
    theta, rate, accel, status, iters, done,
    out_theta, out_rate, out_iters, out_status, out_done,
):  # fmt: skip
    """Steps ``step0 + 1 …`` of every sample (``ui (B, S, 3, n_int)``: the internal actuation at the step's
    midpoint and at its halves' midpoints); the state arrays are updated in place and the kept steps
    (``keep (S,)``) written to the outputs."""
    n = theta.shape[1]
    nj = n // 3
    ws, nws, iw, sv = _scratch(nj, el[0].shape[0], geo[3].shape[0], geo[5].shape[0], geo[14].shape[0])
    th = np.empty(n)
    v = np.empty(n)
    a = np.empty(n)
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
            a[i] = accel[b, i]
        st = status[b]
        itb = iters[b]
        db = done[b]
        kept = 0
        for j in range(ui.shape[1]):
            if st != _FAILED:
                conv, it = _step(
                    th, v, a, ui[b, j, 0], h, geo, el, kv, damped, tol, max_iter, refresh,
                    ws, nws, iw, sv, x, vo, ao,
                )  # fmt: skip
                itb += it
                if not conv:
                    c1, i1 = _step(
                        th, v, a, ui[b, j, 1], hh, geo, el, kv, damped, tol, max_iter, refresh,
                        ws, nws, iw, sv, x1, v1, a1,
                    )  # fmt: skip
                    itb += i1
                    if c1:
                        conv, i2 = _step(
                            x1, v1, a1, ui[b, j, 2], hh, geo, el, kv, damped, tol, max_iter, refresh,
                            ws, nws, iw, sv, x, vo, ao,
                        )  # fmt: skip
                        itb += i2
                    st = max(st, _HALVED) if conv else _FAILED
                if conv:
                    for i in range(n):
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
            accel[b, i] = a[i]
        status[b] = st
        iters[b] = itb
        done[b] = db


@_jit
def _attempts(geo, el, kv, damped, tol, max_iter, refresh, theta, rate, accel, ui, h, x, vo, ao, conv, iters):
    """One step of each sample ``b`` at its own ``h[b]`` (the adaptive mode's attempts): ``x, vo, ao`` the new
    states, ``conv``, ``iters`` per sample."""
    n = theta.shape[1]
    nj = n // 3
    ws, nws, iw, sv = _scratch(nj, el[0].shape[0], geo[3].shape[0], geo[5].shape[0], geo[14].shape[0])
    for b in range(theta.shape[0]):
        c, it = _step(
            theta[b], rate[b], accel[b], ui[b], h[b], geo, el, kv, damped, tol, max_iter, refresh,
            ws, nws, iw, sv, x[b], vo[b], ao[b],
        )  # fmt: skip
        conv[b] = c
        iters[b] = it


@_jit
def _system_batch(geo, el, kv, damped, th, v, x, ui, h, res, jac):
    """Tests: the residual ``R (B, 3N)`` and the dense Newton matrix ``(B, 3N, 3N)`` at iterates ``x``."""
    n = th.shape[1]
    nj = n // 3
    ws, nws, iw, sv = _scratch(nj, el[0].shape[0], geo[3].shape[0], geo[5].shape[0], geo[14].shape[0])
    for b in range(th.shape[0]):
        _residual(th[b], v[b], x[b], ui[b], h, 2, geo, el, kv, damped, ws, iw, sv)
        _matrix(4.0 / (h * h), 2.0 / h, el, damped, kv, geo, ws, iw, nws)
        for i in range(n):
            res[b, i] = sv[3, i]
        _dense_hessian(nws, jac[b])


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
) -> tuple[np.ndarray, np.ndarray]:
    """The kernel's midpoint residual ``R (B, 3N)`` of the iterate ``x`` from ``(θ_n, θ̇_n) = (theta, rate)``
    (all ``(B, N, 3)``) and its Newton matrix ``4M/h² + (2/h)C + H`` ``(B, 3N, 3N)`` (the forms the tests
    check against :meth:`~morphnet.dynamics.simulate._Stepper.step`)."""
    geo = statics.model(scene)
    b, n = theta.shape[0], 3 * scene.n_joints

    def arr(t: Tensor) -> np.ndarray:
        return np.ascontiguousarray(t.detach().double().reshape(b, n).numpy())

    res, jac = np.empty((b, n)), np.empty((b, n, n))
    ui = np.ascontiguousarray(u_internal.detach().double().numpy())
    damped = bool(np.any(el.drag > 0))
    kvs = np.ascontiguousarray(kv, dtype=float).reshape(n)
    _system_batch(geo, _elements(el), kvs, damped, arr(theta), arr(rate), arr(x), ui, float(h), res, jac)
    return res, jac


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
    acc = np.zeros((b, n))  # the last step's acceleration (the predictor's)
    status = np.zeros(b, dtype=np.int64)
    iters = np.zeros(b, dtype=np.int64)
    done = np.zeros(b, dtype=np.int64)

    def kernel(ui: np.ndarray, keep: np.ndarray, step0: int, views: dict[str, np.ndarray]) -> None:
        _run(
            geo, elements, kvs, damped, ui, h, keep, float(opts.tol), int(opts.max_iter), int(opts.refresh),
            step0, th, v, acc, status, iters, done,
            views["theta"], views["rate"], views["iterations"], views["status"], views["done"],
        )  # fmt: skip

    return drive(scene, opts, actuation, b, n, progress, kernel)


def attempt_fused(scene: Scene, opts: Any, el: Lumped, kv: Tensor) -> Callable[..., tuple[np.ndarray, ...]]:
    """The adaptive mode's attempts in the kernel (:func:`morphnet.dynamics.fused.attempt_fused`; states
    ``(B, 3N)``)."""
    kvs = np.ascontiguousarray(kv.detach().double().numpy().reshape(-1))
    damped = bool(np.any(el.drag > 0))
    return attempts(_attempts, (statics.model(scene), _elements(el), kvs, damped), opts)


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
