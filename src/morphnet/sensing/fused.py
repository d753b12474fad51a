"""Fused execution of :func:`morphnet.sensing.fit` on planar scenes: one compiled per-pair kernel for the
whole Levenberg–Marquardt fit.

The batched torch fit spends its time in per-operation overhead (the projection of the points onto the
centrelines, the autograd sensitivities, the bookkeeping of active pairs), not in arithmetic. This module
runs exactly the same rule for one (sample, start) pair at a time: the damped step on the free subspace of
the admissible set, its projection onto box ∩ field ball, the warm direct solve of the trial actuation and
its status, the point-to-centreline projection and χ², and at an accepted step the linearisation —

* ``dθ*/dx = −H⁻¹ ∂g/∂x`` by the physics kernel's structured solve; ``∂g/∂u_int`` is the loads' gradient at a
  unit internal actuation with the elastic terms off (exact: the covered loads' gradients are linear in
  their actuation), ``∂u_int/∂u`` the scene's linear ramp at full load;
* ``∂p_m/∂θ_i = e_y × (p_m − p_{i+1})`` (planar chain: joint ``i`` turns every link after node ``i + 1``);
* the Jacobian of each point's residual, ``(I − t tᵀ)`` times the interpolated node Jacobians inside a
  segment, the full one at a vertex or an end; ``JᵀWJ``, ``JᵀWr``, χ².

One physics source: energies, gradients, Hessians, Newton and the status rule are those of
:mod:`morphnet.physics.fused`. Each pair is computed alone, so a result never depends on the batch.

Scope: the planar scenes that kernel covers without a coupled load (no point dipole: an EPM's actuation
enters its gradient nonlinearly), with or without the fitted tip force (:func:`supports`); every other
scene and a missing numba use the torch path.

Compilation: ``cache=True`` (:mod:`morphnet.util.jit`): the first fit of a fresh install compiles (about
30 s, once); later processes load the machine code from numba's cache (a fraction of a second).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import torch
from torch import Tensor

from morphnet.physics import fused as statics
from morphnet.physics.equilibrium import SolverOptions
from morphnet.physics.fused import GRADIENT, HESSIAN, NO_TANGENT
from morphnet.physics.fused import cholesky as _cholesky
from morphnet.physics.fused import cholesky_substitute as _cholesky_substitute
from morphnet.physics.fused import evaluate_loads as _evaluate
from morphnet.physics.fused import newton as _newton
from morphnet.physics.fused import settle as _settle
from morphnet.physics.fused import solve_shifted as _solve_shifted
from morphnet.physics.fused import workspace as _workspace
from morphnet.util.jit import FALSE, TRUE
from morphnet.util.jit import jit as _jit

if TYPE_CHECKING:
    from morphnet.physics.feasible import FeasibleSet
    from morphnet.physics.scene import Scene

__all__ = ["FusedFit", "Linearisation", "available", "linearise", "rank", "run", "supports"]

TINY = float(np.finfo(np.float64).tiny)


def available() -> bool:
    """Whether the kernels can run (numba imports; warns once when it does not)."""
    return statics.available()


def supports(model: Scene) -> str | None:
    """None when the fused fit covers the fitted scene ``model`` (with its tip force if fitted), else the
    reason it does not."""
    reason = statics.supports(model)
    if reason is not None:
        return reason
    if statics.dense_form(model):
        return "a point-dipole (EPM) field"
    return None


# --------------------------------------------------------------------------------------------- setup
@dataclass
class FusedFit:
    """A fitted scene and its admissible set as the kernels' arrays.

    ``geo``: the physics kernel's scene arrays; ``geo_loads``: the same with the elastic terms off;
    ``dmat (n_int, n_x)``: ``∂u_int/∂u`` at full load, ``uc (n_int,)`` the fixed loads' columns; ``scale``,
    ``lower``, ``upper (n_x,)``, ``radius`` and the field ball's columns ``ball = (start, stop)`` (empty:
    none) of the scaled admissible set; ``newton``: tolerance, ``eps``, largest step, stability tolerance of
    the warm solves (``SolverOptions(method="direct", max_iter=50)``) and their iteration budget.
    """

    geo: tuple
    geo_loads: tuple
    dmat: np.ndarray
    uc: np.ndarray
    scale: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    radius: float
    ball: tuple[int, int]
    newton: np.ndarray
    newton_iter: int

    @classmethod
    def build(cls, model: Scene, fs: FeasibleSet, track: SolverOptions) -> FusedFit:
        """From the fitted scene, its one-pair admissible set and the warm solves' options."""
        geo, uc = statics.kernel_arrays(model)
        geo_loads = (geo[0], np.zeros_like(geo[1]), np.zeros_like(geo[2]), *geo[3:])
        n_x = model.actuation_dim
        eye = torch.eye(n_x, dtype=torch.float64)
        base = model.internal_actuation(eye.new_zeros(1, n_x), 1.0, 0.0)
        dmat = (model.internal_actuation(eye, 1.0, 0.0) - base).T.numpy()
        ball = (fs.ball.start, fs.ball.stop) if fs.ball is not None else (0, 0)
        assert track.tol is not None
        return cls(
            geo=geo,
            geo_loads=geo_loads,
            dmat=np.ascontiguousarray(dmat),
            uc=uc,
            scale=fs.scale.numpy().copy(),
            lower=fs.lower[0].numpy().copy(),
            upper=fs.upper[0].numpy().copy(),
            radius=float(fs.radius[0]),
            ball=ball,
            newton=np.array(
                [track.tol, float(torch.finfo(track.dtype).eps), track.max_step, track.stability_tol]
            ),
            newton_iter=int(track.max_iter),
        )


# --------------------------------------------------------------------------------------------- admissible set
@_jit
def _project_set(y, lower, upper, radius, b0, b1, out):
    """:meth:`FeasibleSet.project` of one point (box ∩ ball; bisection on ``log μ``) into ``out``."""
    n = y.shape[0]
    for i in range(n):
        out[i] = max(min(y[i], upper[i]), lower[i])
    if b1 <= b0 or not math.isfinite(radius):
        return
    r2 = 0.0
    for i in range(b0, b1):
        r2 += out[i] * out[i]
    if not math.sqrt(r2) > radius * (1 + 1e-15):
        return
    a = -40.0
    b = 40.0
    for _ in range(80):
        mid = 0.5 * (a + b)
        mu = math.exp(mid)
        r2 = 0.0
        for i in range(b0, b1):
            v = max(min(y[i] / (1 + mu), upper[i]), lower[i])
            r2 += v * v
        if math.sqrt(r2) > radius:
            a = mid
        else:
            b = mid
    mu = math.exp(b)
    for i in range(b0, b1):
        out[i] = max(min(y[i] / (1 + mu), upper[i]), lower[i])


@_jit
def _free_projector(x, g, lower, upper, radius, b0, b1, proj):
    """:meth:`FeasibleSet.free_projector` of one point (``tol = 1e-9``) into ``proj (n, n)``."""
    tol = 1e-9
    n = x.shape[0]
    for i in range(n):
        for j in range(n):
            proj[i, j] = 0.0
        at_lo = x[i] <= lower[i] + tol and g[i] > 0
        at_hi = x[i] >= upper[i] - tol and g[i] < 0
        fixed = upper[i] - lower[i] <= tol
        proj[i, i] = 0.0 if (at_lo or at_hi or fixed) else 1.0
    if b1 <= b0:
        return
    r2 = 0.0
    gx = 0.0
    for i in range(b0, b1):
        r2 += x[i] * x[i]
        gx += g[i] * x[i]
    r = math.sqrt(r2)
    active = math.isfinite(radius) and r >= radius * (1 - 1e-7) and gx < 0
    m = np.zeros(n)
    mn2 = 0.0
    for i in range(b0, b1):
        m[i] = proj[i, i] * x[i]
        mn2 += m[i] * m[i]
    mn = math.sqrt(mn2)
    if active and mn > 1e-12 * max(r, 1e-300):
        for i in range(n):
            for j in range(n):
                proj[i, j] -= (m[i] / max(mn, 1e-300)) * (m[j] / max(mn, 1e-300))


@_jit
def _lm_step(x, normal, grad, lm, lower, upper, radius, b0, b1, dx):
    """The Levenberg–Marquardt step on the free subspace (``sensing._step``) into ``dx``, NaN replaced by 0
    (the torch form's ``nan_to_num``)."""
    n = x.shape[0]
    proj = np.empty((n, n))
    neg = np.empty(n)
    for i in range(n):
        neg[i] = -grad[i]
    _free_projector(x, neg, lower, upper, radius, b0, b1, proj)
    trace = 0.0
    for i in range(n):
        trace += normal[i, i]
    floor = 1e-9 * trace / n + TINY
    a = normal.copy()
    for i in range(n):
        a[i, i] += lm * (normal[i, i] + floor)
    m = np.empty((n, n))
    rhs = np.zeros(n)
    for i in range(n):
        for j in range(n):
            acc = 0.0
            for r in range(n):
                pa = 0.0
                for c in range(n):
                    pa += proj[i, c] * a[c, r]
                acc += pa * proj[r, j]
            m[i, j] = acc + (1.0 if i == j else 0.0) - proj[i, j]
            rhs[i] += proj[i, j] * grad[j]
    step, factor = np.empty(n), np.empty((n, n))
    if _cholesky(m, 0.0, np.zeros(n), factor, step):  # else step is NaN: no step
        _cholesky_substitute(rhs, n, factor, step)
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += proj[i, j] * step[j]
        dx[i] = 0.0 if math.isnan(acc) else acc


# --------------------------------------------------------------------------------------------- centrelines
@_jit
def _nodes(ws, length, nodes, seg):
    """Link end points (m) of the last evaluated state into ``nodes (N + 2, 3)`` and their segments into
    ``seg (N + 1, 6)``: direction ``d``, ``1/|d|²`` (0 for a zero-length segment), ``|d|``, arc length at
    the start."""
    px, pz = ws[2], ws[3]
    for m in range(nodes.shape[0]):
        nodes[m, 0] = px[m] * length
        nodes[m, 1] = 0.0
        nodes[m, 2] = pz[m] * length
    start = 0.0
    for s in range(seg.shape[0]):
        dd = 0.0
        for c in range(3):
            seg[s, c] = nodes[s + 1, c] - nodes[s, c]
            dd += seg[s, c] * seg[s, c]
        seg[s, 3] = 1.0 / dd if dd > 0.0 else 0.0
        seg[s, 4] = math.sqrt(dd)
        seg[s, 5] = start
        start += seg[s, 4]


@_jit
def _project(q, w, every, nodes, seg, which, alpha):
    """χ² ``Σ_k w_k |q_k − c(s_k)|²`` of the points ``q (K, 3)`` on the polyline (:func:`_nodes`), each
    point's closest segment ``which`` (zero-length segments never) and position ``alpha ∈ [0, 1]`` in it
    (``sensing._project``); ``every``: also the masked points (``w = 0``)."""
    out = 0.0
    for p in range(q.shape[0]):
        if w[p] == 0.0 and not every:
            continue
        best = math.inf
        k = 0
        for s in range(seg.shape[0]):
            if seg[s, 3] == 0.0:
                continue
            ax = q[p, 0] - nodes[s, 0]
            ay = q[p, 1] - nodes[s, 1]
            az = q[p, 2] - nodes[s, 2]
            t = min(max((ax * seg[s, 0] + ay * seg[s, 1] + az * seg[s, 2]) * seg[s, 3], 0.0), 1.0)
            rx = ax - t * seg[s, 0]
            ry = ay - t * seg[s, 1]
            rz = az - t * seg[s, 2]
            dist = rx * rx + ry * ry + rz * rz
            if dist < best:
                best = dist
                k = s
        ls = seg[k, 4]
        dot = 0.0
        for c in range(3):
            dot += (q[p, c] - nodes[k, c]) * seg[k, c]
        a = min(max(dot / (ls * ls), 0.0), 1.0)
        which[p] = k
        alpha[p] = a
        d2 = 0.0
        for c in range(3):
            r = q[p, c] - nodes[k, c] - a * seg[k, c]
            d2 += r * r
        out += w[p] * d2
    return out


@_jit
def _internal(x, fit, ui):
    """``u_int = D (x · scale) + u_c`` (the scene's ramp at full load) into ``ui``."""
    dmat, uc, scale = fit[2], fit[3], fit[4]
    for a in range(ui.shape[0]):
        acc = 0.0
        for j in range(x.shape[0]):
            acc += dmat[a, j] * (x[j] * scale[j])
        ui[a] = acc + uc[a]


@_jit
def _linearise(theta, fit, q, w, ws, ws2, nodes, seg, which, alpha, normal, grad, tip):
    """``JᵀWJ`` and ``JᵀWr`` (into ``normal``, ``grad``) and the tip's Jacobian ``tip (3, n_x)`` at the
    equilibrium ``theta`` whose order-2 evaluation ``ws`` holds, from the points' projections ``which``,
    ``alpha`` onto its polyline ``nodes``, ``seg`` (:func:`_project`)."""
    geo, geo_loads, dmat, scale = fit[0], fit[1], fit[2], fit[4]
    k = geo[1]
    length = geo[10][0]
    n = k.shape[0]
    n_int, n_x = dmat.shape
    # ∂g/∂x: the loads' gradient per unit internal actuation (elastic terms off), through D and the scale
    gx = np.zeros((n, n_x))
    unit = np.zeros(n_int)
    for a in range(n_int):
        used = False
        for j in range(n_x):
            used = used or dmat[a, j] != 0.0
        if not used:
            continue
        unit[a] = 1.0
        _evaluate(theta, unit, GRADIENT, geo_loads, FALSE, ws2)
        unit[a] = 0.0
        for j in range(n_x):
            if dmat[a, j] != 0.0:
                for i in range(n):
                    gx[i, j] += ws2[9][i] * dmat[a, j] * scale[j]
    # dθ*/dx = −H⁻¹ ∂g/∂x (the structured solve of the state in ws)
    sens = np.empty((n, n_x))
    rhs = np.empty(n)
    col = np.empty(n)
    for j in range(n_x):
        for i in range(n):
            rhs[i] = gx[i, j]
        _solve_shifted(rhs, 0.0, k, FALSE, ws[10], ws[11], col, ws[17])
        for i in range(n):
            sens[i, j] = -col[i]
    # node Jacobians (x, z): J_m = Σ_{i ≤ m−2} e_y × (p_m − p_{i+1}) dθ_i/dx
    px, pz = ws[2], ws[3]
    n_m = nodes.shape[0]
    jx = np.zeros((n_m, n_x))
    jz = np.zeros((n_m, n_x))
    acc_a = np.zeros(n_x)
    acc_x = np.zeros(n_x)
    acc_z = np.zeros(n_x)
    for m in range(1, n_m):
        if m >= 2:
            i = m - 2
            for j in range(n_x):
                acc_a[j] += sens[i, j]
                acc_x[j] += px[i + 1] * sens[i, j]
                acc_z[j] += pz[i + 1] * sens[i, j]
        for j in range(n_x):
            jx[m, j] = length * (pz[m] * acc_a[j] - acc_z[j])
            jz[m, j] = -length * (px[m] * acc_a[j] - acc_x[j])
    for j in range(n_x):
        tip[0, j] = jx[n_m - 1, j]
        tip[1, j] = 0.0
        tip[2, j] = jz[n_m - 1, j]
    for i in range(n_x):
        grad[i] = 0.0
        for j in range(n_x):
            normal[i, j] = 0.0
    jcx = np.empty(n_x)
    jcz = np.empty(n_x)
    for p in range(q.shape[0]):
        wp = w[p]
        if wp == 0.0:
            continue
        s = which[p]
        a = alpha[p]
        rx = q[p, 0] - nodes[s, 0] - a * seg[s, 0]
        rz = q[p, 2] - nodes[s, 2] - a * seg[s, 2]
        for j in range(n_x):
            jcx[j] = (1 - a) * jx[s, j] + a * jx[s + 1, j]
            jcz[j] = (1 - a) * jz[s, j] + a * jz[s + 1, j]
        if 0.0 < a < 1.0:  # inside a segment: the residual's normal part
            tx = seg[s, 0] / seg[s, 4]
            tz = seg[s, 2] / seg[s, 4]
            for j in range(n_x):
                along = tx * jcx[j] + tz * jcz[j]
                jcx[j] -= tx * along
                jcz[j] -= tz * along
        for i in range(n_x):
            grad[i] += wp * (jcx[i] * rx + jcz[i] * rz)
            for j in range(n_x):
                normal[i, j] += wp * (jcx[i] * jcx[j] + jcz[i] * jcz[j])


@_jit
def _fit_batch(fit, lower, upper, radius, b0, b1, newton_opts, q, w, owner, x0, th0, fopts, iopts, x_out,
               th_out, chi2_out, status_out, iters_out):  # fmt: skip
    """Levenberg–Marquardt (``sensing._iterate``) of each pair from ``x0``, ``th0``, one pair at a time."""
    geo = fit[0]
    k = geo[1]
    length = geo[10][0]
    n = k.shape[0]
    n_x = x0.shape[1]
    n_int = fit[2].shape[0]
    damping, ftol, xtol = fopts[0], fopts[1], fopts[2]
    tol, eps, max_step, stab_tol = newton_opts[0], newton_opts[1], newton_opts[2], newton_opts[3]
    max_iter, newton_iter, converged_code, max_iter_code, stalled_code = (
        iopts[0], iopts[1], iopts[2], iopts[3], iopts[4]
    )  # fmt: skip
    ws = _workspace(n, geo[3].shape[0], geo[5].shape[0], geo[9].shape[0], n_int)
    ws2 = _workspace(n, geo[3].shape[0], geo[5].shape[0], geo[9].shape[0], n_int)
    for i in range(n):
        ws[19][i] = 1.0 / math.sqrt(k[i])
    nodes = np.empty((n + 2, 3))
    seg = np.empty((n + 1, 6))
    which = np.empty(q.shape[1], dtype=np.int64)
    alpha = np.empty(q.shape[1])
    x = np.empty(n_x)
    xt = np.empty(n_x)
    y = np.empty(n_x)
    dx = np.empty(n_x)
    th = np.empty(n)
    tht = np.empty(n)
    ui = np.empty(n_int)
    normal = np.empty((n_x, n_x))
    grad = np.empty(n_x)
    tip = np.empty((3, n_x))
    unused = np.empty(n)
    for p in range(x0.shape[0]):
        b = owner[p]
        qb, wb = q[b], w[b]
        x[:] = x0[p]
        th[:] = th0[p]
        _internal(x, fit, ui)
        _evaluate(th, ui, HESSIAN, geo, FALSE, ws)
        _nodes(ws, length, nodes, seg)
        chi2 = _project(qb, wb, FALSE, nodes, seg, which, alpha)
        _linearise(th, fit, qb, wb, ws, ws2, nodes, seg, which, alpha, normal, grad, tip)
        lm = damping
        status = max_iter_code
        iters = 0
        for _ in range(max_iter):
            _lm_step(x, normal, grad, lm, lower, upper, radius, b0, b1, dx)
            for i in range(n_x):
                y[i] = x[i] + dx[i]
            _project_set(y, lower, upper, radius, b0, b1, xt)
            moved = 0.0
            for i in range(n_x):
                moved = max(moved, abs(xt[i] - x[i]))
            tht[:] = th
            _internal(xt, fit, ui)
            _it, conv, failed = _newton(
                tht, ui, tol, newton_iter, geo, FALSE, ws, eps, max_step, stab_tol, NO_TANGENT, 1.0, ui,
                unused, FALSE,
            )  # fmt: skip
            code, _e, _l = _settle(tht, ui, conv, failed, geo, FALSE, ws, stab_tol)
            iters += 1
            trial = math.inf
            if code == 0:
                _nodes(ws, length, nodes, seg)
                trial = _project(qb, wb, FALSE, nodes, seg, which, alpha)
            tiny = moved <= xtol
            if code == 0 and trial < chi2 and moved > 0:
                _linearise(tht, fit, qb, wb, ws, ws2, nodes, seg, which, alpha, normal, grad, tip)
                done = chi2 - trial <= ftol or tiny
                x[:] = xt
                th[:] = tht
                chi2 = trial
                lm = max(lm / 3, 1e-12)
                if done:
                    status = converged_code
                    break
            else:
                lm = lm * 4
                if tiny:
                    status = converged_code  # the step to the optimum is below xtol
                    break
                if lm > 1e10:
                    status = stalled_code
                    break
        x_out[p] = x
        th_out[p] = th
        chi2_out[p] = chi2
        status_out[p] = status
        iters_out[p] = iters


@_jit
def _linearise_batch(fit, q, w, x, th, chi2, normal, grad, which, alpha, res, arc, tip):
    geo = fit[0]
    k = geo[1]
    length = geo[10][0]
    n = k.shape[0]
    ws = _workspace(n, geo[3].shape[0], geo[5].shape[0], geo[9].shape[0], fit[2].shape[0])
    ws2 = _workspace(n, geo[3].shape[0], geo[5].shape[0], geo[9].shape[0], fit[2].shape[0])
    nodes = np.empty((n + 2, 3))
    seg = np.empty((n + 1, 6))
    ui = np.empty(fit[2].shape[0])
    for b in range(x.shape[0]):
        _internal(x[b], fit, ui)
        _evaluate(th[b], ui, HESSIAN, geo, FALSE, ws)
        _nodes(ws, length, nodes, seg)
        chi2[b] = _project(q[b], w[b], TRUE, nodes, seg, which[b], alpha[b])
        _linearise(
            th[b], fit, q[b], w[b], ws, ws2, nodes, seg, which[b], alpha[b], normal[b], grad[b], tip[b]
        )
        for p in range(q.shape[1]):
            s, a = which[b, p], alpha[b, p]
            for c in range(3):
                res[b, p, c] = q[b, p, c] - nodes[s, c] - a * seg[s, c]
            arc[b, p] = seg[s, 5] + a * seg[s, 4]


@_jit
def _segment_d2(q, a, b):
    dx = b[0] - a[0]
    dy = b[1] - a[1]
    dz = b[2] - a[2]
    dd = dx * dx + dy * dy + dz * dz
    if dd == 0.0:
        return math.inf
    ax = q[0] - a[0]
    ay = q[1] - a[1]
    az = q[2] - a[2]
    t = min(max((ax * dx + ay * dy + az * dz) / dd, 0.0), 1.0)
    rx = ax - t * dx
    ry = ay - t * dy
    rz = az - t * dz
    return rx * rx + ry * ry + rz * rz


@_jit
def _keep(score, index, top_s, top_i, count):
    """Insert ``(score, index)`` into the ascending lists ``top_s``, ``top_i`` holding ``count`` entries
    (after equal scores: a stable order), dropping what falls off the end; returns the new count."""
    size = top_s.shape[0]
    pos = count
    while pos > 0 and top_s[pos - 1] > score:
        pos -= 1
    if pos >= size:
        return count
    last = min(count, size - 1)
    for i in range(last, pos, -1):
        top_s[i] = top_s[i - 1]
        top_i[i] = top_i[i - 1]
    top_s[pos] = score
    top_i[pos] = index
    return min(count + 1, size)


@_jit
def _rank_batch(qs, ws, positions, short, out):
    """``sensing._rank_pool``'s two stages per sample: the distances of every other selected point to every
    other link end point of each pool shape pick the ``short`` closest shapes, whose exact point-to-segment
    distances rank the ``out.shape[1]`` starts (ties to the lower index). A shape stops being scored once
    its partial sum exceeds the worst one kept (the terms are not negative)."""
    n_pool, n_nodes = positions.shape[0], positions.shape[1]
    starts = out.shape[1]
    sparse = np.empty((n_nodes + 1) // 2 + 1, dtype=np.int64)  # every other node and the last
    sparse[:-1] = np.arange(0, n_nodes, 2)
    sparse[-1] = n_nodes - 1
    top_s = np.empty(short)
    top_i = np.empty(short, dtype=np.int64)
    best_s = np.empty(starts)
    best_i = np.empty(starts, dtype=np.int64)
    for b in range(qs.shape[0]):
        count = 0
        for p in range(n_pool):
            bound = top_s[short - 1] if count == short else math.inf
            acc = 0.0
            for j in range(0, qs.shape[1], 2):
                best = math.inf
                for m in sparse:
                    d0 = qs[b, j, 0] - positions[p, m, 0]
                    d1 = qs[b, j, 1] - positions[p, m, 1]
                    d2 = qs[b, j, 2] - positions[p, m, 2]
                    best = min(best, d0 * d0 + d1 * d1 + d2 * d2)
                acc += best * ws[b, j]
                if acc > bound:
                    break
            if acc <= bound:
                count = _keep(acc, p, top_s, top_i, count)
        kept = 0
        for c in range(short):
            p = top_i[c]
            bound = best_s[starts - 1] if kept == starts else math.inf
            acc = 0.0
            for j in range(qs.shape[1]):
                best = math.inf
                for s in range(n_nodes - 1):
                    best = min(best, _segment_d2(qs[b, j], positions[p, s], positions[p, s + 1]))
                acc += best * ws[b, j]
                if acc > bound:
                    break
            if acc <= bound:
                kept = _keep(acc, p, best_s, best_i, kept)
        for i in range(starts):
            out[b, i] = best_i[i]


# --------------------------------------------------------------------------------------------- python side
def rank(qs: Tensor, ws: Tensor, positions: Tensor, shortlist: int, starts: int) -> Tensor:
    """Indices ``(B, starts)`` of the pool shapes ``positions (P, M, 3)`` closest to the selected points
    ``qs (B, m, 3)`` with weights ``ws (B, m)`` (see :func:`_rank_batch`)."""
    out = np.empty((qs.shape[0], starts), dtype=np.int64)
    short = min(max(shortlist, starts), positions.shape[0])
    _rank_batch(
        np.ascontiguousarray(qs.numpy()),
        np.ascontiguousarray(ws.numpy()),
        np.ascontiguousarray(positions.numpy()),
        short,
        out,
    )
    return torch.from_numpy(out)


def _tuple(fit: FusedFit) -> tuple:
    return (fit.geo, fit.geo_loads, fit.dmat, fit.uc, fit.scale)


def run(
    fit: FusedFit,
    q: Tensor,
    weight: Tensor,
    owner: Tensor,
    x0: Tensor,
    theta0: Tensor,
    fopts: tuple[float, float, float],
    max_iter: int,
    codes: tuple[int, int, int],
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """The fits of pairs (sample ``owner (P,)`` of ``q (B, K, 3)``, ``weight (B, K)``) from ``x0 (P, n_x)``,
    ``theta0 (P, N, 1)``; ``fopts`` = (damping, ftol, xtol); ``codes`` = the statuses converged, iteration
    budget spent, stalled. Returns ``x``, ``theta (P, N, 1)``, ``chi2``, ``status`` and ``iterations``."""
    p, n = x0.shape[0], theta0.shape[1]
    x_out, th_out = np.empty((p, x0.shape[1])), np.empty((p, n))
    chi2, status, iters = np.empty(p), np.empty(p, dtype=np.int64), np.empty(p, dtype=np.int64)
    _fit_batch(
        _tuple(fit),
        fit.lower,
        fit.upper,
        fit.radius,
        fit.ball[0],
        fit.ball[1],
        fit.newton,
        np.ascontiguousarray(q.numpy()),
        np.ascontiguousarray(weight.numpy()),
        np.ascontiguousarray(owner.numpy().astype(np.int64)),
        np.ascontiguousarray(x0.numpy()),
        np.ascontiguousarray(theta0.reshape(p, n).numpy()),
        np.array(fopts, dtype=np.float64),
        np.array([max_iter, fit.newton_iter, *codes], dtype=np.int64),
        x_out,
        th_out,
        chi2,
        status,
        iters,
    )
    as_t = torch.from_numpy
    return as_t(x_out), as_t(th_out).reshape(theta0.shape), as_t(chi2), as_t(status), as_t(iters)


@dataclass
class Linearisation:
    """:func:`linearise`'s outputs: ``chi2 (B,)``, ``normal (B, n_x, n_x)``, ``gradient (B, n_x)``, every
    point's ``segment``, ``alpha``, ``arclength (B, K)`` and ``residual (B, K, 3)``, the tip's Jacobian
    ``tip (B, 3, n_x)``."""

    chi2: Tensor
    normal: Tensor
    gradient: Tensor
    segment: Tensor
    alpha: Tensor
    residual: Tensor
    arclength: Tensor
    tip: Tensor


def linearise(fit: FusedFit, x: Tensor, theta: Tensor, q: Tensor, weight: Tensor) -> Linearisation:
    """χ², ``JᵀWJ``, ``JᵀWr``, the points' projections and the tip's Jacobian at equilibria ``theta``."""
    b, k = weight.shape
    n_x = x.shape[1]
    out = Linearisation(
        chi2=torch.empty(b, dtype=torch.float64),
        normal=torch.empty(b, n_x, n_x, dtype=torch.float64),
        gradient=torch.empty(b, n_x, dtype=torch.float64),
        segment=torch.empty(b, k, dtype=torch.int64),
        alpha=torch.empty(b, k, dtype=torch.float64),
        residual=torch.empty(b, k, 3, dtype=torch.float64),
        arclength=torch.empty(b, k, dtype=torch.float64),
        tip=torch.empty(b, 3, n_x, dtype=torch.float64),
    )
    _linearise_batch(
        _tuple(fit),
        np.ascontiguousarray(q.numpy()),
        np.ascontiguousarray(weight.numpy()),
        np.ascontiguousarray(x.numpy()),
        np.ascontiguousarray(theta.reshape(b, -1).numpy()),
        out.chi2.numpy(),
        out.normal.numpy(),
        out.gradient.numpy(),
        out.segment.numpy(),
        out.alpha.numpy(),
        out.residual.numpy(),
        out.arclength.numpy(),
        out.tip.numpy(),
    )
    return out
