"""Compiled kernels of the labeller and the certificate (:mod:`morphnet.morphology.morse`,
:mod:`morphnet.morphology.certify`; docs/physics.md §6): CPU, float64, numba (:func:`compiled`).

The torch forms in those modules are the reference (other devices and dtypes, no numba; the tests compare
the two). These kernels compute the same quantities one curve at a time in the same floating-point order,
including the fused multiply-adds of torch's vectorised vector norms and cross products on AVX2 and later
(:func:`_norm`, :func:`_cross`; on other CPUs they agree to rounding); sines and cosines stay torch's. The
one exception is the margin ascent, whose ``exp`` and softmax round differently from torch's: its
directions agree to rounding.

- :func:`planar_sweep`: the largest τ-count over the in-plane directions of a planar curve (the cells
  between the ``2K`` breakpoints where a link changes between strong and weak), with the first maximising
  cell's midpoint. The count of the first cell is evaluated at its midpoint from the dot products; every
  later one by updating it for the one link whose status changes at the breakpoint crossed (``O(K log K)``
  per tolerance, not ``O(K²)``). Where two breakpoints are closer than :data:`GAP_SAFE` (a cell so thin
  that a midpoint's dot product and the status rule could disagree by rounding) every cell is counted from
  its midpoint's dot products instead, as the torch scan does.
- :func:`planar_robust`: the whole robust label of a planar curve: its plane (the most spread link pair),
  the base tangent's counts, the sweeps at the bracketing tolerances, the choice between the base tangent
  and the in-plane maximiser, and the margin ascent (``morse._refine_margin``) of the chosen direction.
- :func:`label_fields`: a robust label's counts along its direction, holding-radius minima and critical
  joints; :func:`distal_directions`: the ``"distal"`` direction.
- :func:`companion_rotations`, :func:`companion_tangents`: the companion chain's tangent field at the
  scene's link arc lengths (``certify._companion_tangents``).

Each is a :func:`morphnet.util.jit.rowwise` driver: a large batch runs in contiguous chunks on torch's thread
count, every curve computed alone, so the outputs do not depend on the thread count.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

from morphnet.util.jit import fma, jit, leaf, numba, rowwise

__all__ = [
    "GAP_SAFE",
    "companion_rotations",
    "companion_tangents",
    "compiled",
    "distal_directions",
    "label_fields",
    "planar_robust",
    "planar_sweep",
]

GAP_SAFE = 1e-9
"""Smallest gap (rad) between consecutive breakpoints for the incremental count: every cell's midpoint is
then at least ``GAP_SAFE / 2`` from each link's status change, where ``|v·t_k| − τ`` is far above the
rounding of a dot product (1e-15), so the status rule and the dot product agree."""


def compiled(x: Any) -> bool:
    """Whether the kernels take the tensor ``x``: numba is installed, ``x`` is a CPU float64 tensor."""
    return numba is not None and x.device.type == "cpu" and x.dtype == torch.float64


_BETA_MAX = 1.5  # asin τ above this (τ close to 1): the status change is too flat in ψ to trust the rule
_REFINE_ITERS = 4  # the ascent steps of morse._refine_margin
_TINY = 2.2250738585072014e-308  # torch.finfo(float64).tiny


@leaf
def _norm(x, y, z):
    """``|(x, y, z)|`` as ``torch.linalg.vector_norm`` computes it on the CPU."""
    return math.sqrt(fma(z, z, fma(y, y, x * x)))


@leaf
def _cross(ax, ay, az, bx, by, bz):
    """``a × b`` as ``torch.linalg.cross`` computes it on the CPU."""
    return fma(ay, bz, -(az * by)), fma(az, bx, -(ax * bz)), fma(ax, by, -(ay * bx))


@leaf
def _midpoint(breaks, order, m, n2):
    """Angle ``ψ`` of the midpoint of cell ``m`` (between sorted breakpoints ``m`` and ``m + 1``, the last
    cell wrapping to the first breakpoint plus π)."""
    lo = breaks[order[m]]
    nxt = breaks[order[m + 1]] if m + 1 < n2 else breaks[order[0]] + math.pi
    return lo + (nxt - lo) / 2


@leaf
def _cell_direction(e1, e2, b, breaks, order, m, n2):
    """The in-plane direction ``cos ψ e1 + sin ψ e2`` at the midpoint ``ψ`` of cell ``m`` of curve ``b``."""
    psi = _midpoint(breaks, order, m, n2)
    c, s = math.cos(psi), math.sin(psi)
    return c * e1[b, 0] + s * e2[b, 0], c * e1[b, 1] + s * e2[b, 1], c * e1[b, 2] + s * e2[b, 2]


@leaf
def _scan(e1, e2, t, b, tj, breaks, order, dirs, db, j):
    """The direct count: every cell's midpoint against every link (the torch scan's order)."""
    n_k = t.shape[1]
    n2 = 2 * n_k
    top = -1
    for m in range(n2):
        ux, uy, uz = _cell_direction(e1, e2, b, breaks, order, m, n2)
        count = 0
        last = 0
        for k in range(n_k):
            d = ux * t[b, k, 0] + uy * t[b, k, 1] + uz * t[b, k, 2]
            sign = 1 if d > tj else (-1 if d < -tj else 0)
            if sign != 0:
                if sign == -last:
                    count += 1
                last = sign
        if count > top:
            top = count
            dirs[db, j, 0], dirs[db, j, 1], dirs[db, j, 2] = ux, uy, uz
    return top


@leaf
def _flip(sign, k, new):
    """Sets ``sign[k] = new`` and returns the change of the number of sign changes between consecutive
    strong links (``sign``: −1, 0 weak, 1)."""
    n_k = sign.shape[0]
    p = k - 1
    while p >= 0 and sign[p] == 0:
        p -= 1
    sp = sign[p] if p >= 0 else 0
    n = k + 1
    while n < n_k and sign[n] == 0:
        n += 1
    sn = sign[n] if n < n_k else 0
    old = sign[k]
    before = (1 if sp * sn == -1 else 0) if old == 0 else (1 if sp == -old else 0) + (1 if sn == -old else 0)
    after = (1 if sp * sn == -1 else 0) if new == 0 else (1 if sp == -new else 0) + (1 if sn == -new else 0)
    sign[k] = new
    return after - before


@leaf
def _mod_pi(x):
    """``x % π`` (Python's float rule, bit for bit), without the division where ``−π < x < 2π``."""
    if 0.0 <= x < math.pi:
        return x
    if math.pi <= x < 2.0 * math.pi:
        return x - math.pi  # exact (Sterbenz)
    if -math.pi < x < 0.0:
        return x + math.pi
    return x % math.pi


@leaf
def _sweep(phi, e1, e2, t, b, tj, breaks, order, sign, pre, dirs, db, j):
    """Largest τ-count of curve ``b`` at tolerance ``tj`` over its in-plane cells; the first maximising
    cell's midpoint direction goes to ``dirs[db, j]``. Scratch: ``breaks (2K)``, ``order (2K)`` (a
    permutation; the previous call's order, nearly sorted for a nearby tolerance), ``sign``, ``pre (K)``."""
    n_k = t.shape[1]
    n2 = 2 * n_k
    beta = math.asin(min(tj, 1.0))
    for k in range(n_k):
        base = phi[b, k] + math.pi / 2
        breaks[k] = _mod_pi(base + beta)
        breaks[n_k + k] = _mod_pi(base - beta)
    for i in range(1, n2):  # insertion sort of the permutation
        o = order[i]
        x = breaks[o]
        m = i - 1
        while m >= 0 and breaks[order[m]] > x:
            order[m + 1] = order[m]
            m -= 1
        order[m + 1] = o
    gap = breaks[order[0]] + math.pi - breaks[order[n2 - 1]]
    for m in range(n2 - 1):
        gap = min(gap, breaks[order[m + 1]] - breaks[order[m]])
    if not (gap > GAP_SAFE and beta < _BETA_MAX):
        return _scan(e1, e2, t, b, tj, breaks, order, dirs, db, j)
    ux, uy, uz = _cell_direction(e1, e2, b, breaks, order, 0, n2)
    count = 0
    last = 0
    for k in range(n_k):
        d = ux * t[b, k, 0] + uy * t[b, k, 1] + uz * t[b, k, 2]
        sg = 1 if d > tj else (-1 if d < -tj else 0)
        sign[k] = sg
        pre[k] = 0
        if sg != 0:
            if sg == -last:
                count += 1
            last = sg
    top = count
    cell = 0
    for m in range(1, n2):
        idx = order[m]
        k = idx % n_k
        if idx >= n_k:  # base − β: strong → weak
            if sign[k] == 0:
                return _scan(e1, e2, t, b, tj, breaks, order, dirs, db, j)
            pre[k] = sign[k]
            new = 0
        else:  # base + β: weak → strong, with the sign opposite to the one before the band
            if sign[k] != 0:
                return _scan(e1, e2, t, b, tj, breaks, order, dirs, db, j)
            if pre[k] != 0:
                new = -pre[k]
            else:  # weak since the first cell: its sign from this cell's midpoint
                ux, uy, uz = _cell_direction(e1, e2, b, breaks, order, m, n2)
                d = ux * t[b, k, 0] + uy * t[b, k, 1] + uz * t[b, k, 2]
                if not abs(d) > tj:
                    return _scan(e1, e2, t, b, tj, breaks, order, dirs, db, j)
                new = 1 if d > 0 else -1
        count += _flip(sign, k, new)
        if count > top:
            top = count
            cell = m
    dirs[db, j, 0], dirs[db, j, 1], dirs[db, j, 2] = _cell_direction(e1, e2, b, breaks, order, cell, n2)
    return top


@rowwise("phi", "e1", "e2", "t", "tau", "best", "dirs")
@jit
def planar_sweep(phi, e1, e2, t, tau, best, dirs):
    """``morse._planar_maxima`` compiled: ``phi (B, K)`` in-plane angles of the unit tangents ``t (B, K, 3)``
    in the basis ``e1``, ``e2 (B, 3)``; fills ``best (B, J)`` with the largest τ-count at each tolerance of
    ``tau (B, J)`` and ``dirs (B, J, 3)`` with the first maximising cell's midpoint."""
    n_b, n_k = phi.shape
    breaks = np.empty(2 * n_k)
    order = np.empty(2 * n_k, dtype=np.int64)
    sign = np.empty(n_k, dtype=np.int64)
    pre = np.empty(n_k, dtype=np.int64)
    for b in range(n_b):
        for i in range(2 * n_k):
            order[i] = i
        for j in range(tau.shape[1]):
            best[b, j] = _sweep(phi, e1, e2, t, b, tau[b, j], breaks, order, sign, pre, dirs, b, j)


@leaf
def _spread_normal(t, b, normal, eps, sq):
    """Writes into ``normal (3,)`` the normal ``t_a × t_b / max(|t_a × t_b|, eps)`` of curve ``b``'s link pair
    ``a < b`` with the largest ``|t_a × t_b|`` (the first in row-major pair order on ties), and returns that
    largest norm (the arithmetic of ``morse._robust_chunk``). The squared norms of a row of pairs are
    computed in one loop (scratch ``sq (K)``); the square root only where one may reach the best norm."""
    n_k = t.shape[1]
    best = -1.0
    best_sq = -1.0
    pa = pc = 0
    for a in range(n_k):
        ax, ay, az = t[b, a, 0], t[b, a, 1], t[b, a, 2]
        for c in range(a + 1, n_k):
            cx = ay * t[b, c, 2] - az * t[b, c, 1]
            cy = az * t[b, c, 0] - ax * t[b, c, 2]
            cz = ax * t[b, c, 1] - ay * t[b, c, 0]
            sq[c] = cx * cx + cy * cy + cz * cz
        for c in range(a + 1, n_k):
            if sq[c] >= best_sq * (1.0 - 1e-12):
                size = math.sqrt(sq[c])
                if size > best:
                    best, best_sq, pa, pc = size, sq[c], a, c
    bx = t[b, pa, 1] * t[b, pc, 2] - t[b, pa, 2] * t[b, pc, 1]
    by = t[b, pa, 2] * t[b, pc, 0] - t[b, pa, 0] * t[b, pc, 2]
    bz = t[b, pa, 0] * t[b, pc, 1] - t[b, pa, 1] * t[b, pc, 0]
    scale = max(best, eps)
    normal[0], normal[1], normal[2] = bx / scale, by / scale, bz / scale
    return best


@leaf
def _changes_at(t, b, vx, vy, vz, tau):
    """τ-count of curve ``b`` along ``v``."""
    count = 0
    last = 0
    for k in range(t.shape[1]):
        d = t[b, k, 0] * vx + t[b, k, 1] * vy + t[b, k, 2] * vz
        sg = 1 if d > tau else (-1 if d < -tau else 0)
        if sg != 0:
            if sg == -last:
                count += 1
            last = sg
    return count


@leaf
def _strong_margin(t, b, vx, vy, vz, tau):
    """Smallest ``|v·t_k|`` over the strong links (``> tau``) of curve ``b``, 1 if none."""
    low = math.inf
    for k in range(t.shape[1]):
        d = abs(t[b, k, 0] * vx + t[b, k, 1] * vy + t[b, k, 2] * vz)
        low = min(low, d if d > tau else 1.0)
    return low


@leaf
def _masked_min(st, mask, ux, uy, uz):
    """``min_k st_k·u`` over the links of ``mask`` (inf if none)."""
    low = math.inf
    for k in range(st.shape[0]):
        if mask[k]:
            low = min(low, st[k, 0] * ux + st[k, 1] * uy + st[k, 2] * uz)
    return low


@leaf
def _refine(t, b, v, tau, st, mask, d, w):
    """``morse._refine_margin`` of curve ``b`` from ``v (3,)`` (updated in place), the links strong at ``tau``
    entering the minimum. Scratch: ``st (K, 3)``, ``mask``, ``d``, ``w (K)``."""
    n_k = t.shape[1]
    for k in range(n_k):
        dv = t[b, k, 0] * v[0] + t[b, k, 1] * v[1] + t[b, k, 2] * v[2]
        mask[k] = abs(dv) > tau
        sg = 1.0 if dv > 0 else (-1.0 if dv < 0 else 0.0)
        st[k, 0], st[k, 1], st[k, 2] = sg * t[b, k, 0], sg * t[b, k, 1], sg * t[b, k, 2]
    m = _masked_min(st, mask, v[0], v[1], v[2])
    if m == math.inf:  # no strong link: the ascent never moves
        return
    step = min(max(m, 1e-12), 1.0)
    for _ in range(_REFINE_ITERS):
        scale = max(0.25 * m, _TINY)
        top = -math.inf
        for k in range(n_k):
            dk = st[k, 0] * v[0] + st[k, 1] * v[1] + st[k, 2] * v[2] if mask[k] else math.inf
            d[k] = -min((dk - m) / scale, 30.0)
            top = max(top, d[k])
        floor = math.exp(-30.0 - top)  # the weight of every link clamped at z = 30
        total = 0.0
        for k in range(n_k):
            w[k] = floor if d[k] == -30.0 else math.exp(d[k] - top)
            total += w[k]
        gx = gy = gz = 0.0
        for k in range(n_k):
            wk = w[k] / total
            gx += wk * st[k, 0]
            gy += wk * st[k, 1]
            gz += wk * st[k, 2]
        gv = gx * v[0] + gy * v[1] + gz * v[2]
        gx, gy, gz = gx - gv * v[0], gy - gv * v[1], gz - gv * v[2]
        gn = max(_norm(gx, gy, gz), _TINY)
        ux, uy, uz = v[0] + step * (gx / gn), v[1] + step * (gy / gn), v[2] + step * (gz / gn)
        un = _norm(ux, uy, uz)
        ux, uy, uz = ux / un, uy / un, uz / un
        mu = _masked_min(st, mask, ux, uy, uz)
        if mu > m:
            v[0], v[1], v[2] = ux, uy, uz
            m = mu
            step = 1.5 * step
        else:
            step = 0.5 * step


@leaf
def _base_order(phi, order, key, idx):
    """A starting permutation of the breakpoints for :func:`_sweep`: the links in the order of their zero
    angles ``φ_k + π/2 (mod π)``, each link's breakpoint below the zero before the one above (nearly sorted:
    the insertion sort then moves only links within two band widths of each other or of the wrap).
    Scratch: ``key``, ``idx (K)``."""
    n_k = phi.shape[1]
    for k in range(n_k):
        key[k] = _mod_pi(phi[0, k] + math.pi / 2)
        idx[k] = k
        i = k
        while i > 0 and key[idx[i - 1]] > key[k]:
            idx[i] = idx[i - 1]
            i -= 1
        idx[i] = k
    for i in range(n_k):
        order[2 * i] = n_k + idx[i]
        order[2 * i + 1] = idx[i]


@rowwise("t", "levels", "maxima", "direction", "found", "done")
@jit
def planar_robust(t, levels, parallel, fraction, maxima, direction, found, done):
    """The robust maximum of the (nearly) planar curves (``morse._robust_chunk`` on its planar rows): the
    plane of the most spread link pair, the sweeps of the projected curve at the levels widened and
    narrowed by its distance to the plane, the base tangent's counts, the choice between the base tangent
    and the in-plane maximiser, and the margin ascent of the chosen direction.

    A narrowed sweep is skipped where it provably equals the widened one: the widened sweep took the
    incremental count (no two breakpoints closer than :data:`GAP_SAFE`) and narrowing moves each
    breakpoint by less than an eighth of that, so every cell keeps its links' statuses.

    Args:
        t: ``(B, K, 3)`` unit float64 tangents.
        levels: ``(B, 3)`` tolerances ``(τ/2, τ, τ + ρ)``.
        parallel: ``morse.PARALLEL_EPS``; fraction: ``morse._PLANAR_FRACTION``.
        maxima, direction, found, done: outputs ``(B, 3)`` long, ``(B, 3)``, ``(B,)`` bool, ``(B,)`` bool —
            ``done`` False where the curve is not planar enough or the widened and narrowed maxima differ
            (it needs the general path; the other outputs are then unset).
    """
    n_b, n_k = t.shape[:2]
    breaks = np.empty(2 * n_k)
    order = np.empty(2 * n_k, dtype=np.int64)
    sign = np.empty(n_k, dtype=np.int64)
    pre = np.empty(n_k, dtype=np.int64)
    dirs = np.empty((1, 6, 3))
    top = np.empty(6, dtype=np.int64)
    base = np.empty(3, dtype=np.int64)
    v = np.empty(3)
    normal = np.empty(3)
    st = np.empty((n_k, 3))
    mask = np.empty(n_k, dtype=np.bool_)
    d = np.empty(n_k)
    w = np.empty(n_k)
    tp = np.empty((1, n_k, 3))
    phi = np.empty((1, n_k))
    e1 = np.empty((1, 3))
    e2 = np.empty((1, 3))
    for b in range(n_b):
        done[b] = False
        size = _spread_normal(t, b, normal, parallel, w)
        nx, ny, nz = normal[0], normal[1], normal[2]
        off = 0.0
        for k in range(n_k):
            off = max(off, abs(t[b, k, 0] * nx + t[b, k, 1] * ny + t[b, k, 2] * nz))
        if not (size > parallel and off <= fraction * levels[b, 0]):
            continue
        for k in range(n_k):  # the projection on the plane, normalised
            dk = t[b, k, 0] * nx + t[b, k, 1] * ny + t[b, k, 2] * nz
            px, py, pz = t[b, k, 0] - dk * nx, t[b, k, 1] - dk * ny, t[b, k, 2] - dk * nz
            r = _norm(px, py, pz)
            tp[0, k, 0], tp[0, k, 1], tp[0, k, 2] = px / r, py / r, pz / r
        d0 = tp[0, 0, 0] * nx + tp[0, 0, 1] * ny + tp[0, 0, 2] * nz
        ax, ay, az = tp[0, 0, 0] - d0 * nx, tp[0, 0, 1] - d0 * ny, tp[0, 0, 2] - d0 * nz
        r = _norm(ax, ay, az)
        ax, ay, az = ax / r, ay / r, az / r
        e1[0, 0], e1[0, 1], e1[0, 2] = ax, ay, az
        e2[0, 0], e2[0, 1], e2[0, 2] = _cross(nx, ny, nz, ax, ay, az)
        for k in range(n_k):
            y = tp[0, k, 0] * e2[0, 0] + tp[0, k, 1] * e2[0, 1] + tp[0, k, 2] * e2[0, 2]
            x = tp[0, k, 0] * ax + tp[0, k, 1] * ay + tp[0, k, 2] * az
            phi[0, k] = math.atan2(y, x)
        delta = 1.0001 * off + 1e-15
        _base_order(phi, order, d, sign)
        for j in range(3):
            wide, narrow = levels[b, j] + delta, max(levels[b, j] - delta, 0.0)
            top[j] = _sweep(phi, e1, e2, tp, 0, wide, breaks, order, sign, pre, dirs, 0, j)
            gap = breaks[order[0]] + math.pi - breaks[order[2 * n_k - 1]]
            for m in range(2 * n_k - 1):
                gap = min(gap, breaks[order[m + 1]] - breaks[order[m]])
            shift = math.asin(min(wide, 1.0)) - math.asin(min(narrow, 1.0))
            if gap > GAP_SAFE and math.asin(min(wide, 1.0)) < _BETA_MAX and shift < GAP_SAFE / 8:
                top[j + 3] = top[j]
            else:
                top[j + 3] = _sweep(phi, e1, e2, tp, 0, narrow, breaks, order, sign, pre, dirs, 0, j + 3)
        if not (top[0] == top[3] and top[1] == top[4] and top[2] == top[5]):
            continue
        done[b] = True
        t0x, t0y, t0z = t[b, 0, 0], t[b, 0, 1], t[b, 0, 2]
        for j in range(3):
            base[j] = _changes_at(t, b, t0x, t0y, t0z, levels[b, j])
            maxima[b, j] = max(base[j], top[j])
        level = 2 if maxima[b, 2] == maxima[b, 1] else 1
        target, tau = maxima[b, level], levels[b, level]
        key = _strong_margin(t, b, t0x, t0y, t0z, tau) if base[level] == target else -1.0
        v[0], v[1], v[2] = t0x, t0y, t0z
        if top[level] == target:
            other = _strong_margin(t, b, dirs[0, level, 0], dirs[0, level, 1], dirs[0, level, 2], tau)
            if other > key:
                key = other
                v[0], v[1], v[2] = dirs[0, level, 0], dirs[0, level, 1], dirs[0, level, 2]
        found[b] = key >= 0
        if found[b]:
            _refine(t, b, v, tau, st, mask, d, w)
        direction[b, 0], direction[b, 1], direction[b, 2] = v[0], v[1], v[2]


@rowwise("t", "v", "levels", "tau", "here", "low", "critical")
@jit
def label_fields(t, v, levels, tau, here, low, critical):
    """The per-link fields of a robust label along its direction (``morse._robust_result``).

    Args:
        t: ``(B, K, 3)`` unit float64 tangents; ``v (B, 3)`` the label's directions.
        levels: ``(B, 3)`` tolerances ``(τ/2, τ, τ + ρ)``; ``tau (B,)`` the label's τ.
        here, low, critical: outputs — ``(B, 3)`` the τ-counts along ``v`` at the levels, ``(B, 2)`` the
            smallest ``|v·t_k|`` over the links strong at ``levels[:, 1:]`` (1 if none; the holding radius),
            ``(B, K − 1)`` bool ``morse._strong_critical`` at ``tau``.
    """
    n_b, n_k = t.shape[:2]
    s = np.empty(n_k)
    sg = np.empty(n_k, dtype=np.int64)
    nxt = np.empty(n_k + 1, dtype=np.int64)
    for b in range(n_b):
        for k in range(n_k):
            s[k] = t[b, k, 0] * v[b, 0] + t[b, k, 1] * v[b, 1] + t[b, k, 2] * v[b, 2]
        for j in range(3):
            cut = levels[b, j]
            count = 0
            last = 0
            for k in range(n_k):
                g = 1 if s[k] > cut else (-1 if s[k] < -cut else 0)
                if g != 0:
                    if g == -last:
                        count += 1
                    last = g
            here[b, j] = count
        for j in range(2):
            cut = levels[b, j + 1]
            lo = math.inf
            for k in range(n_k):
                a = abs(s[k])
                lo = min(lo, a if a > cut else 1.0)
            low[b, j] = lo
        tb = tau[b]
        for k in range(n_k):
            sg[k] = 1 if s[k] > tb else (-1 if s[k] < -tb else 0)
        nxt[n_k] = n_k
        for k in range(n_k - 1, -1, -1):
            nxt[k] = k if sg[k] != 0 else nxt[k + 1]
        prev = -1
        before = -1
        for i in range(1, n_k):
            if sg[i - 1] != 0:
                prev = i - 1
            ps = sg[prev] if prev >= 0 else 0
            ns = sg[nxt[i]] if nxt[i] < n_k else 0
            off = ps * s[i] <= 0
            critical[b, i - 1] = ps * ns < 0 and off and before <= prev
            if off:
                before = i


_A0 = (1.0, -1 / 6, 1 / 120, -1 / 5040, 1 / 362880)  # so3's Taylor series of sin t / t in t²
_B0 = (1 / 2, -1 / 24, 1 / 720, -1 / 40320, 1 / 3628800)  # and of (1 − cos t) / t²


@rowwise("u", "w", "size")
@jit
def companion_rotations(u, h, prev, nxt, dist, joint, offset, w, size):
    """The rotation vectors of ``certify._companion_tangents``: from the companion's joint coordinates
    ``u (B, N_c, 3)`` (planar ones as ``(0, θ, 0)``), spans ``h (N_c,)``, slope neighbours ``prev``, ``nxt``
    and distances ``dist (N_c,)``, and per scene link the companion joint ``joint (K,)`` and offset
    ``offset (K,)``: fills ``w (B, K, 3)`` (``∫ u ds`` over the offset) and ``size (B, K)`` = ``|w|``."""
    n_b = u.shape[0]
    n_k = joint.shape[0]
    for b in range(n_b):
        for k in range(n_k):
            jk = joint[k]
            x = offset[k]
            quad = x * x / 2 - x * h[jk] / 2
            pj, nj = prev[jk], nxt[jk]
            dj = dist[jk]
            for c in range(3):
                uj = u[b, jk, c] / h[jk]
                slope = (u[b, nj, c] / h[nj] - u[b, pj, c] / h[pj]) / dj if dj > 0 else 0.0
                w[b, k, c] = uj * x + slope * quad
            size[b, k] = _norm(w[b, k, 0], w[b, k, 1], w[b, k, 2])


@leaf
def _series(t2, c):
    """``so3._series``: Horner's rule in ``t²``, from the highest coefficient."""
    out = c[4]
    for i in range(3, -1, -1):
        out = out * t2 + c[i]
    return out


@rowwise("w", "size", "sin", "cos", "frames", "out")
@jit
def companion_tangents(w, size, sin, cos, below, frames, joint, out):
    """``frames[:, joint] · Exp(w) e3`` ``(B, K, 3)`` into ``out``: the tangent column of ``so3.exp_map``
    (:func:`so3.exp_tangent` with :func:`so3.rotation_coefficients`) of ``w (B, K, 3)``, with
    ``size = |w|`` and ``sin``, ``cos (B, K)`` of ``size`` (of 1 where ``size < below``, torch's)."""
    n_b, n_k = size.shape
    for b in range(n_b):
        for k in range(n_k):
            t = size[b, k]
            t2 = t * t
            if t < below:
                a0, b0 = _series(t2, _A0), _series(t2, _B0)
            else:
                inv = 1.0 / t
                a0, b0 = sin[b, k] * inv, (1 - cos[b, k]) * (inv * inv)
            x, y, z = w[b, k, 0], w[b, k, 1], w[b, k, 2]
            bx, by = b0 * x, b0 * y
            c0, c1, c2 = bx * z + a0 * y, by * z - a0 * x, 1 - bx * x - by * y
            jk = joint[k]
            for i in range(3):
                out[b, k, i] = frames[b, jk, i, 0] * c0 + frames[b, jk, i, 1] * c1 + frames[b, jk, i, 2] * c2


@rowwise("t", "out")
@jit
def distal_directions(t, eps, out):
    """``morse.distal_direction`` of unit tangents ``t (B, K, 3)`` into ``out (B, 3)`` (the same arithmetic,
    torch's norms included): the projection of ``t_0`` orthogonal to the tip tangent, else of the link with
    the largest such projection (the first), else of the world axis least aligned with the tip; ``eps``:
    ``morse.DISTAL_EPS``."""
    n_b, n_k = t.shape[:2]
    for b in range(n_b):
        tx, ty, tz = t[b, n_k - 1, 0], t[b, n_k - 1, 1], t[b, n_k - 1, 2]
        best = -math.inf
        first = 0.0
        ux = uy = uz = fx = fy = fz = 0.0
        for k in range(n_k):
            d = t[b, k, 0] * tx + t[b, k, 1] * ty + t[b, k, 2] * tz
            px, py, pz = t[b, k, 0] - d * tx, t[b, k, 1] - d * ty, t[b, k, 2] - d * tz
            size = _norm(px, py, pz)
            if k == 0:
                first, ux, uy, uz = size, px, py, pz
            if size > best:
                best, fx, fy, fz = size, px, py, pz
        if not first > eps:
            if best > eps:
                ux, uy, uz = fx, fy, fz
            else:
                ax, ay, az = abs(tx), abs(ty), abs(tz)
                ex = 1.0 if ax <= ay and ax <= az else 0.0
                ey = 1.0 if ex == 0.0 and ay <= az else 0.0
                ez = 1.0 if ex == 0.0 and ey == 0.0 else 0.0
                d = ex * tx + ey * ty + ez * tz
                ux, uy, uz = ex - d * tx, ey - d * ty, ez - d * tz
        r = _norm(ux, uy, uz)
        out[b, 0], out[b, 1], out[b, 2] = ux / r, uy / r, uz / r
