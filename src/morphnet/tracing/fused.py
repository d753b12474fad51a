"""The tracer's rule for one path as a compiled loop (planar scenes the fused kernel covers).

:mod:`morphnet.tracing.trace` runs its rule vectorised over the batch with torch: at small batches the
per-step bookkeeping (active subsets, event tests, records) costs far more than the arithmetic. Here the
same rule runs per path, one path after the other, in numba: the sub-step trials (secant predictor, warm
Newton, stability test, acceptance, halving, unresolved jumps, giving a step up), the records and statuses,
and the events of the common kind — a fold located by the extended-system Newton and the snap-through from
it. Each path is computed alone, so its result never depends on the batch.

The physics comes only from :mod:`morphnet.physics.fused` (the loads' energy, gradient and Hessian, damped
Newton, ``λ_min``). What this loop leaves to the torch tracer it hands back before changing any state
(:data:`DEFER`): events at a symmetric state (pitchforks) and folds that meet a degenerate critical point
(a branch merging into a symmetric one); the tracer locates them with its own code and calls again.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from morphnet.physics import fused
from morphnet.util.jit import FALSE, jit, leaf

if TYPE_CHECKING:
    from morphnet.physics.scene import Scene
    from morphnet.tracing.trace import TraceOptions

__all__ = ["DEFER", "DONE", "EVENT", "Advanced", "State", "advance", "internal_columns", "options"]

DONE = 0
"""The path reached its last sample."""
EVENT = 1
"""The path logged an event (kind, step, parameter, actuation and states in the event buffers)."""
DEFER = 2
"""The path waits for an event the torch tracer locates (the guess in the event buffer's parameter)."""

_FOLD = 1
_JUMP = 3


def internal_columns(scene: Scene) -> np.ndarray | None:
    """For each internal actuation column the actuation column it copies (``-1``: a fixed load's factor,
    1 along a trace), or None where :meth:`Scene.internal_actuation` at full ramp is not such a copy."""
    n_u = scene.actuation_dim
    probe = torch.arange(2.0, n_u + 2.0, dtype=torch.float64)[None]
    ui = scene.internal_actuation(probe)[0]
    cols = np.full(ui.shape[0], -1, dtype=np.int64)
    for j, v in enumerate(ui.tolist()):
        if v != 1.0:
            if v != int(v) or not 2 <= v < n_u + 2:
                return None
            cols[j] = int(v) - 2
    u = torch.randn(3, n_u, dtype=torch.float64)
    ones = torch.ones(3, 1, dtype=torch.float64)
    copy = torch.cat([u, ones], 1)[:, torch.as_tensor(np.where(cols >= 0, cols, n_u))]
    return cols if torch.equal(scene.internal_actuation(u), copy) else None


# ------------------------------------------------------------------------------------------ kernels
@leaf
def _actuation(ua, ub, s, cols, u, ui):
    """``u = u_a + s (u_b − u_a)`` and its internal actuation ``ui``."""
    for c in range(u.shape[0]):
        u[c] = ua[c] + s * (ub[c] - ua[c])
    for j in range(ui.shape[0]):
        ui[j] = u[cols[j]] if cols[j] >= 0 else 1.0


@leaf
def _scaled(theta, ui, geo, dense, ws, inv_sk, g, hs):
    """The scaled gradient ``K^-½ g`` into ``g`` and Hessian ``Ĥ`` into ``hs``; returns the energy."""
    n = theta.shape[0]
    energy = fused.evaluate_loads(theta, ui, fused.HESSIAN, geo, dense, ws)
    for i in range(n):
        g[i] = ws[9][i] * inv_sk[i]
    fused.dense_hessian(geo[1], dense, ws, hs)
    for i in range(n):
        for j in range(n):
            hs[i, j] = hs[i, j] * inv_sk[i] * inv_sk[j]
    return energy


@leaf
def _lu_solve(a, rhs, x, piv):
    """``a x = rhs`` by Gaussian elimination with partial pivoting (``a``, ``rhs`` overwritten); False on a
    zero pivot (``torch.linalg.solve_ex``'s ``info ≠ 0``)."""
    m = a.shape[0]
    for k in range(m):
        p = k
        big = abs(a[k, k])
        for i in range(k + 1, m):
            if abs(a[i, k]) > big:
                big = abs(a[i, k])
                p = i
        if big == 0.0:
            return False
        if p != k:
            for j in range(m):
                a[k, j], a[p, j] = a[p, j], a[k, j]
            rhs[k], rhs[p] = rhs[p], rhs[k]
        piv[k] = p
        for i in range(k + 1, m):
            f = a[i, k] / a[k, k]
            if f != 0.0:
                for j in range(k + 1, m):
                    a[i, j] -= f * a[k, j]
                rhs[i] -= f * rhs[k]
    for i in range(m - 1, -1, -1):
        acc = rhs[i]
        for j in range(i + 1, m):
            acc -= a[i, j] * x[j]
        x[i] = acc / a[i, i]
    return True


@leaf
def _fold_point(theta, phi, s, ua, ub, cols, geo, dense, ws, inv_sk, fopts, max_iter, sc, u, ui):
    """:func:`morphnet.tracing.trace._fold_point` for one path: Newton on ``{ĝ = 0, Ĥφ = 0, φ₀·φ = 1}``
    from ``theta (N,)``, ``phi (N,)`` (both updated in place; ``phi`` normalised) and the guess ``s``.
    ``sc``: scratch (:func:`_fold_scratch`). Returns ``(s, slope, ok, iterations, degenerate)``."""
    event_tol, ds_path, dtheta = fopts[5], fopts[12], fopts[13]
    n = theta.shape[0]
    m = 2 * n + 1
    g, hs, gp, hp, dh, jac, rhs, delta, ref, th, hist, piv, gd = sc
    window = hist.shape[0]
    g_s, h_s = gp, hp  # the differences overwrite the forward evaluation
    for i in range(n):
        ref[i] = phi[i]
    s_start = s
    slope = 0.0
    converged = False
    failed = False
    degenerate = False
    it = 0
    for i in range(window):
        hist[i] = math.inf
    for _ in range(max_iter):
        if converged or failed:
            break
        it += 1
        _actuation(ua, ub, s + ds_path, cols, u, ui)
        _scaled(theta, ui, geo, dense, ws, inv_sk, gp, hp)
        _actuation(ua, ub, s, cols, u, ui)
        _scaled(theta, ui, geo, dense, ws, inv_sk, g, hs)
        wmax = 0.0
        for i in range(n):
            g_s[i] = (gp[i] - g[i]) / ds_path
            wmax = max(wmax, abs(phi[i] * inv_sk[i]))
            for j in range(n):
                h_s[i, j] = (hp[i, j] - hs[i, j]) / ds_path
        eps = dtheta / max(wmax, 1e-300)
        for i in range(n):
            th[i] = theta[i] + eps * (phi[i] * inv_sk[i])
        _scaled(th, ui, geo, dense, ws, inv_sk, gd, dh)
        for i in range(m):
            for j in range(m):
                jac[i, j] = 0.0
        big_res = 0.0
        dot = 0.0
        norm = 0.0
        loads = 0.0
        hnorm = 0.0
        for i in range(n):
            hphi = 0.0
            hsphi = 0.0
            for j in range(n):
                dh[i, j] = (dh[i, j] - hs[i, j]) / eps
                jac[i, j] = hs[i, j]
                jac[n + i, j] = dh[i, j]
                jac[n + i, n + j] = hs[i, j]
                hphi += hs[i, j] * phi[j]
                hsphi += h_s[i, j] * phi[j]
                hnorm += h_s[i, j] * h_s[i, j]
            jac[i, m - 1] = g_s[i]
            jac[n + i, m - 1] = hsphi
            jac[m - 1, n + i] = ref[i]
            rhs[i] = -g[i]
            rhs[n + i] = -hphi
            big_res = max(big_res, abs(g[i]), abs(hphi))
            dot += ref[i] * phi[i]
            norm += phi[i] * phi[i]
            loads += g_s[i] * g_s[i]
        rhs[m - 1] = -(dot - 1.0)
        big_res = max(big_res, abs(dot - 1.0))
        slope = 0.0
        for i in range(n):
            slope += phi[i] * g_s[i]
        slope = slope / math.sqrt(norm)
        loads = math.sqrt(loads) + math.sqrt(hnorm)
        solved = _lu_solve(jac, rhs, delta, piv)
        bad = not solved
        dmax = 0.0
        for i in range(m):
            if not math.isfinite(delta[i]):
                bad = True
        for i in range(n):
            dmax = max(dmax, abs(delta[i] * inv_sk[i]))
        ds = delta[m - 1]
        scale = min(0.2 / max(dmax, 1e-300), 1.0)
        scale = min(scale, min(0.5 / max(abs(ds), 1e-300), 1.0))
        if bad:
            scale = 0.0
        for i in range(n):
            theta[i] = theta[i] + scale * (delta[i] * inv_sk[i])
            phi[i] = phi[i] + scale * delta[n + i]
        s = s + scale * ds
        converged = scale == 1.0 and abs(ds) <= event_tol and dmax <= event_tol
        if big_res <= 1e-4 and abs(slope) <= 1e-2 * loads:
            degenerate = True
        worst = -math.inf
        for i in range(window):
            worst = max(worst, hist[i])
        stalled = big_res > 0.5 * worst
        for i in range(window - 1):
            hist[i] = hist[i + 1]
        hist[window - 1] = big_res
        failed = bad or stalled or abs(s - s_start) > 4
    norm = 0.0
    for i in range(n):
        norm += phi[i] * phi[i]
    norm = math.sqrt(norm)
    finite = math.isfinite(s)
    for i in range(n):
        phi[i] = phi[i] / norm
        finite = finite and math.isfinite(theta[i]) and math.isfinite(phi[i])
    return s, slope, converged and not failed and finite, it, degenerate


@jit
def _fold_scratch(n, window):
    m = 2 * n + 1
    return (
        np.empty(n),  # g
        np.empty((n, n)),  # Ĥ
        np.empty(n),  # forward ĝ, then ĝ_s
        np.empty((n, n)),  # forward Ĥ, then Ĥ_s
        np.empty((n, n)),  # Ĥ along the mode, then its derivative
        np.empty((m, m)),  # Jacobian
        np.empty(m),  # right-hand side
        np.empty(m),  # step
        np.empty(n),  # φ₀
        np.empty(n),  # displaced state
        np.empty(window),  # residual history
        np.empty(m, dtype=np.int64),  # pivots
        np.empty(n),  # gradient at the displaced state (unused)
    )


@leaf
def _status(theta, lam, ok, gave_up, stab_tol):
    """:meth:`morphnet.tracing.trace._Tracer._status` of one path."""
    finite = math.isfinite(lam)
    for i in range(theta.shape[0]):
        finite = finite and math.isfinite(theta[i])
    if not finite:
        return 3
    if gave_up:
        return 2
    if ok:
        return 0 if lam > stab_tol else 1
    return 2


@leaf
def _move(p, new, lam, energy, keep_prev, st, pend):
    """Set the current point of path ``p`` (``keep_prev``: its predecessor feeds the predictor); an event
    waiting for its after-state gets it (``pend``: pending flags, their states)."""
    theta, theta_prev, lam_c, lam_prev, energy_c, ok, has_prev, push = st
    pending, filled, fill = pend
    n = theta.shape[1]
    if keep_prev:
        for i in range(n):
            theta_prev[p, i] = theta[p, i]
        lam_prev[p] = lam_c[p]
    has_prev[p] = keep_prev
    for i in range(n):
        theta[p, i] = new[i]
        push[p, i] = 0.0
    lam_c[p] = lam
    energy_c[p] = energy
    ok[p] = True
    if pending[p]:
        for i in range(n):
            fill[p, i] = new[i]
        filled[p] = True
        pending[p] = False


@leaf
def _log(p, kind, t, s, u, before, after, ev):
    """Put an event of path ``p`` in the event buffers."""
    ev_kind, ev_t, ev_s, ev_u, ev_before, ev_after = ev
    ev_kind[p] = kind
    ev_t[p] = t
    ev_s[p] = s
    for c in range(u.shape[0]):
        ev_u[p, c] = u[c]
    for i in range(before.shape[0]):
        ev_before[p, i] = before[i]
        ev_after[p, i] = after[i]


@jit
def _locate(
    p, guess, ua, ub, cols, geo, dense, ws, inv_sk, fopts, iopts, st, pend, flags, rec, t, s, ev, sc, u, ui
):
    """The fold branch of :meth:`morphnet.tracing.trace._Tracer._locate` for path ``p``: returns
    :data:`DONE` (located, nothing or a snap-through without an event), :data:`EVENT` (a snap-through
    logged) or :data:`DEFER` (a symmetric state or a degenerate critical point: nothing changed)."""
    tol, event_tol, sym_tol, snap_push, snap_step, stab_tol, eps = (
        fopts[0],
        fopts[5],
        fopts[6],
        fopts[7],
        fopts[8],
        fopts[9],
        fopts[11],
    )
    snap_iter, event_iter = iopts[3], iopts[2]
    theta = st[0]
    tried, cleared = flags[0], flags[1]
    rec_jumped, rec_fold, rec_iter = rec[4], rec[5], rec[7]
    n = theta.shape[1]
    s0 = s[p]
    th0 = theta[p].copy()
    g, hs, gp, hp = np.empty(n), np.empty((n, n)), np.empty(n), np.empty((n, n))
    _actuation(ua, ub, s0, cols, u, ui)
    _scaled(th0, ui, geo, dense, ws, inv_sk, g, hs)
    phi = np.linalg.eigh(hs)[1][:, 0].copy()
    _actuation(ua, ub, s0 + fopts[12], cols, u, ui)
    _scaled(th0, ui, geo, dense, ws, inv_sk, gp, hp)
    _actuation(ua, ub, s0 - fopts[12], cols, u, ui)
    _scaled(th0, ui, geo, dense, ws, inv_sk, g, hs)
    along = 0.0
    gnorm = 0.0
    hnorm = 0.0
    for i in range(n):
        gs = (gp[i] - g[i]) / (2 * fopts[12])
        along += phi[i] * gs
        gnorm += gs * gs
        for j in range(n):
            hd = (hp[i, j] - hs[i, j]) / (2 * fopts[12])
            hnorm += hd * hd
    if abs(along) <= sym_tol * (math.sqrt(gnorm) + math.sqrt(hnorm)):
        return DEFER
    th_f = th0.copy()
    phi_f = phi.copy()
    s_f, slope, ok, it, degenerate = _fold_point(
        th_f, phi_f, max(guess, s0), ua, ub, cols, geo, dense, ws, inv_sk, fopts, event_iter, sc, u, ui
    )
    if degenerate:
        return DEFER
    tried[p] = True
    rec_iter[p, t] += it
    dot = 0.0
    for i in range(n):
        dot += phi_f[i] * phi[i]
    ok = ok and s_f >= s0 - event_tol and abs(dot) > 0.5
    if s_f > 1 and s_f <= 1 + event_tol:
        s_f = 1.0
    if ok and s_f > 1:
        cleared[p] = True
    if not (ok and s_f <= 1):
        return DONE
    # the check (Newton from the fold nudged back, at the current parameter) and the snap-through (from the
    # fold pushed off downhill, at the fold)
    back = np.empty(n)
    for i in range(n):
        back[i] = th_f[i] + 1e-3 * (th0[i] - th_f[i])
    unused = np.empty(n)
    _actuation(ua, ub, s0, cols, u, ui)
    it1, conv1, _ = fused.newton(
        back, ui, tol, snap_iter, geo, dense, ws, eps, snap_step, stab_tol, fused.NO_TANGENT, 1.0, ui, unused,
        FALSE,
    )  # fmt: skip
    wmax = 0.0
    pref = 0.0
    first = 0.0
    big = -1.0
    for i in range(n):
        wmax = max(wmax, abs(phi_f[i] * inv_sk[i]))
        pref += phi_f[i] * inv_sk[i]
        if abs(phi_f[i]) > big:
            big = abs(phi_f[i])
            first = phi_f[i]
    sign = fused.tie_break_sign(slope, pref, first, 1e-12)
    landed = np.empty(n)
    for i in range(n):
        landed[i] = th_f[i] + sign * snap_push / wmax * (phi_f[i] * inv_sk[i])
    _actuation(ua, ub, s_f, cols, u, ui)
    it2, conv2, fail2 = fused.newton(
        landed, ui, tol, snap_iter, geo, dense, ws, eps, snap_step, stab_tol, fused.NO_TANGENT, 1.0, ui,
        unused, FALSE,
    )  # fmt: skip
    rec_iter[p, t] += it1 + it2
    gap = 0.0
    for i in range(n):
        gap = max(gap, abs(back[i] - th0[i]))
    if not (conv1 and gap <= 1e3 * tol):
        return DONE
    lam, energy = fused.lowest(landed, ui, geo, dense, ws)
    left = 0.0
    for i in range(n):
        left = max(left, abs(landed[i] - th_f[i]))
    if not (conv2 and not fail2 and lam > stab_tol and left > 1e3 * tol):
        return DONE
    _log(p, _FOLD, t, s_f, u, th_f, landed, ev)
    _move(p, landed, lam, energy, False, st, pend)
    s[p] = s_f
    tried[p] = False
    if math.isnan(rec_fold[p, t]):
        rec_fold[p, t] = s_f
    rec_jumped[p, t] = True
    return EVENT


@jit
def _advance(geo, dense, cols, path, rows, fopts, iopts, st, pend, flags, pos, rec, ev, codes):
    """Run each path of ``rows`` until it reaches its last sample, logs an event or defers one (its code
    in ``codes``): :meth:`morphnet.tracing.trace._Tracer.run` for one path at a time."""
    tol, max_corr, max_drop, min_sub, event_eig, _, _, _, _, stab_tol, max_step, eps = (
        fopts[0],
        fopts[1],
        fopts[2],
        fopts[3],
        fopts[4],
        fopts[5],
        fopts[6],
        fopts[7],
        fopts[8],
        fopts[9],
        fopts[10],
        fopts[11],
    )
    max_iter, max_substeps = iopts[0], iopts[1]
    theta, theta_prev, lam_c, lam_prev, energy_c, ok, has_prev, push = st
    tried, cleared, forced, gave_up = flags
    t_a, s_a, h_a, p_prev, trials = pos
    rec_theta, rec_lam, rec_energy, rec_status, rec_jumped, _, rec_sub, rec_iter = rec
    pending = pend[0]
    k = geo[1]
    n = k.shape[0]
    n_t = path.shape[1]
    ws = fused.workspace(n, geo[3].shape[0], geo[5].shape[0], geo[9].shape[0], cols.shape[0])
    inv_sk = ws[19]
    for i in range(n):
        inv_sk[i] = 1.0 / math.sqrt(k[i])
    sc = _fold_scratch(n, iopts[4])
    u = np.empty(path.shape[2])
    ui = np.empty(cols.shape[0])
    start = np.empty(n)
    work = np.empty(n)
    unused = np.empty(n)
    for p in rows:
        code = DONE
        while True:
            t = t_a[p]
            if (s_a[p] >= 1 or gave_up[p]) and t < n_t:  # the step is done (or given up)
                if gave_up[p]:
                    _actuation(path[p, t - 1], path[p, t], 1.0, cols, u, ui)
                    for i in range(n):
                        work[i] = theta[p, i]
                    fused.newton(
                        work,
                        ui,
                        tol,
                        max_iter,
                        geo,
                        dense,
                        ws,
                        eps,
                        max_step,
                        stab_tol,
                        fused.NO_TANGENT,
                        1.0,
                        ui,
                        unused,
                        FALSE,
                    )
                    lam, energy = fused.lowest(work, ui, geo, dense, ws)
                    _move(p, work, lam, energy, False, st, pend)
                    ok[p] = False
                for i in range(n):
                    rec_theta[p, t, i] = theta[p, i]
                rec_lam[p, t] = lam_c[p]
                rec_energy[p, t] = energy_c[p]
                rec_status[p, t] = _status(theta[p], lam_c[p], ok[p], gave_up[p], stab_tol)
                t += 1
                t_a[p] = t
                s_a[p] = 0.0
                h_a[p] = min(2 * h_a[p], 1.0)
                tried[p] = False
                cleared[p] = False
                forced[p] = False
                gave_up[p] = False
                trials[p] = 0
            if t >= n_t:
                break
            ua, ub = path[p, t - 1], path[p, t]
            s = s_a[p]
            hh = min(h_a[p], 1 - s)
            end = s + hh
            lam, lp = lam_c[p], lam_prev[p]
            den = lp * lp - lam * lam
            dp = (t - 1) + s - p_prev[p]
            zero = s + dp * lam * lam / (den if den > 0 else 1.0)
            predicted = has_prev[p] and den > 0 and lam < event_eig and zero <= end
            if (predicted and not tried[p] and not cleared[p]) or forced[p]:
                g = s + hh / 2 if forced[p] else zero
                code = _locate(
                    p,
                    g,
                    ua,
                    ub,
                    cols,
                    geo,
                    dense,
                    ws,
                    inv_sk,
                    fopts,
                    iopts,
                    st,
                    pend,
                    flags,
                    rec,
                    t,
                    s_a,
                    ev,
                    sc,
                    u,
                    ui,
                )
                if code == DEFER:
                    ev[2][p] = g  # the guess
                    break
                forced[p] = False
                if code == EVENT:
                    break
                continue
            trials[p] += 1
            cap = 1.0
            ratio = 0.0
            if has_prev[p]:
                ratio = hh / max(dp, 1e-300)
                big = 0.0
                for i in range(n):
                    big = max(big, abs(ratio * (theta[p, i] - theta_prev[p, i])))
                cap = min(0.5 * max_corr / max(big, 1e-300), 1.0)
            for i in range(n):
                start[i] = theta[p, i] + push[p, i]
                if has_prev[p]:
                    start[i] = start[i] + cap * (ratio * (theta[p, i] - theta_prev[p, i]))
                work[i] = start[i]
            _actuation(ua, ub, end, cols, u, ui)
            it, conv, fail = fused.newton(
                work, ui, tol, max_iter, geo, dense, ws, eps, max_step, stab_tol, fused.NO_TANGENT, 1.0, ui,
                unused, FALSE,
            )  # fmt: skip
            rec_iter[p, t] += it
            lam_new, e_new = fused.lowest(work, ui, geo, dense, ws)
            good = conv and not fail and lam_new > stab_tol
            corr = 0.0
            for i in range(n):
                corr = max(corr, abs(work[i] - start[i]))
            fall = math.isfinite(lam) and lam_new < (1 - max_drop) * lam
            was_tried = tried[p]
            if good and corr <= max_corr and not fall:
                p_prev[p] = (t - 1) + s
                _move(p, work, lam_new, e_new, True, st, pend)
                s_a[p] = end
                h_a[p] = min(max(2 * hh, h_a[p]), 1.0)  # a sub-step clipped at the step's end keeps h
                tried[p] = False
                rec_sub[p, t] += 1
            else:
                halved = hh / 2
                small = halved < min_sub
                if not small:
                    h_a[p] = halved
                elif not was_tried:
                    forced[p] = True
                elif good:  # refinement ends at min_substep: an unresolved jump
                    logged = not pending[p]
                    if logged:
                        mid = s + hh / 2
                        _actuation(ua, ub, mid, cols, u, ui)
                        _log(p, _JUMP, t, mid, u, theta[p], work, ev)
                    _move(p, work, lam_new, e_new, False, st, pend)
                    s_a[p] = end
                    h_a[p] = 1.0
                    tried[p] = False
                    rec_jumped[p, t] = True
                    rec_sub[p, t] += 1
                    if logged:
                        code = EVENT
                else:
                    gave_up[p] = True
            if trials[p] >= max_substeps:
                gave_up[p] = True
            if code == EVENT:
                break
        codes[p] = code


# ------------------------------------------------------------------------------------------ interface
@dataclass
class State:
    """A tracer's state as arrays the loop updates in place (views of its tensors, paths first; see
    :class:`morphnet.tracing.trace._Tracer`).

    Attributes:
        path: the actuations ``(B, T, n_u)``.
        point: ``theta (B, N)``, ``theta_prev (B, N)``, ``lam``, ``lam_prev``, ``energy``, ``ok``,
            ``has_prev`` ``(B,)``, ``push (B, N)``.
        flags: ``tried``, ``cleared``, ``forced``, ``gave_up`` ``(B,)``.
        position: ``t``, ``s``, ``h``, ``p_prev``, ``trials`` ``(B,)``.
        records: ``theta (B, T, N)``, ``lam``, ``energy``, ``status``, ``jumped``, ``fold``, ``substeps``,
            ``iterations`` ``(B, T)``.
    """

    path: np.ndarray
    point: tuple[np.ndarray, ...]
    flags: tuple[np.ndarray, ...]
    position: tuple[np.ndarray, ...]
    records: tuple[np.ndarray, ...]


@dataclass
class Advanced:
    """What :func:`advance` hands back per path (rows of paths it did not run are meaningless).

    Attributes:
        codes: :data:`DONE`, :data:`EVENT` or :data:`DEFER` ``(B,)``.
        kind, step, parameter, actuation ``(B, n_u)``, before, after ``(B, N)``: the logged event; for
            :data:`DEFER`, ``parameter`` is the guess of the event's location.
        filled: paths whose pending event got its after-state ``fill (B, N)``.
    """

    codes: np.ndarray
    kind: np.ndarray
    step: np.ndarray
    parameter: np.ndarray
    actuation: np.ndarray
    before: np.ndarray
    after: np.ndarray
    filled: np.ndarray
    fill: np.ndarray


def options(
    opts: TraceOptions, max_step: float, ds: float, dtheta: float, window: int
) -> tuple[np.ndarray, np.ndarray]:
    """The loop's float and integer options from the trace's; ``max_step``: of the sub-step Newton; ``ds``,
    ``dtheta``, ``window``: the tracer's difference steps along the path and along the critical mode and
    the extended-system Newton's contraction window."""
    floats = [
        opts.tol,
        opts.max_correction,
        opts.max_drop,
        opts.min_substep,
        opts.event_eigenvalue,
        opts.event_tol,
        opts.symmetry_tol,
        opts.snap_push,
        opts.snap_max_step,
        opts.stability_tol,
        max_step,
        float(torch.finfo(torch.float64).eps),
        ds,
        dtheta,
    ]
    ints = [opts.max_iter, opts.max_substeps, opts.event_max_iter, opts.snap_max_iter, window]
    return np.array(floats, dtype=np.float64), np.array(ints, dtype=np.int64)


def advance(
    scene: Scene,
    columns: np.ndarray,
    state: State,
    opts: tuple[np.ndarray, np.ndarray],
    rows: np.ndarray,
    pending: np.ndarray,
) -> Advanced:
    """Run the paths ``rows`` of ``state`` (updated in place) until each reaches its last sample, logs an
    event or defers one; ``pending (B,)``: paths whose last event waits for the state after it."""
    geo, _ = fused.kernel_arrays(scene)
    b, n = state.point[0].shape
    pend: Any = (pending.copy(), np.zeros(b, dtype=np.bool_), np.empty((b, n)))
    ev: Any = (
        np.zeros(b, dtype=np.int64),
        np.zeros(b, dtype=np.int64),
        np.zeros(b),
        np.empty((b, state.path.shape[2])),
        np.empty((b, n)),
        np.empty((b, n)),
    )
    codes = np.zeros(b, dtype=np.int64)
    _advance(
        geo,
        fused.dense_form(scene),
        columns,
        state.path,
        rows.astype(np.int64),
        opts[0],
        opts[1],
        state.point,
        pend,
        state.flags,
        state.position,
        state.records,
        ev,
        codes,
    )
    kind, step, parameter, actuation, before, after = ev
    return Advanced(
        codes, kind, step, parameter, actuation, before, after, filled=np.nonzero(pend[1])[0], fill=pend[2]
    )
