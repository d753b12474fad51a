"""Fused execution of the default rule: one compiled per-sample kernel for the whole static solve.

The batched torch solver (:mod:`morphnet.physics.equilibrium`) spends most of its time in per-operation
overhead and in the bookkeeping of active subsets, not in arithmetic. This module runs exactly the same
rule — continuation increments sized by the load level and halved on failure, the jump check against the
branch tangent, damped Newton with the structured step, the dense eigen-step with its tie-break on
indefinite iterations, the Armijo line search, the convergence tests, the final ``λ_min`` (Laguerre's
iteration on the chain's pivots, or the Householder tridiagonal of a dense Hessian) and the status rule —
as one numba function per sample, looped over the batch. Each sample is computed alone, so its result
never depends on the batch.

Scope: planar scenes (one DoF per joint) whose loads are dead loads (uniform field, tip force, gravity:
element gradients linear in the actuation and independent of the state), point dipoles (EPM) and
parallel-routed tendons; both layouts and rigid segments (they only change the discretisation arrays).
Every other scene, CUDA tensors and a missing numba use the torch path (:func:`supports`).

One physics source: the dead loads' coefficients are read from the loads' own torch ``evaluate`` at unit
actuations; the dipole and tendon formulas are written again below and checked against the torch forms on
every shipped scene by the tests (energy, gradient, Hessian, equilibria, status).

The functions that neither allocate nor return arrays are compiled without reference counting
(:func:`morphnet.util.jit.leaf`): numba would otherwise count every array unpacked from the model and
scratch tuples at each call, about a quarter of an evaluation's time.

Compilation: ``cache=True``, so the first call of a fresh install compiles (tens of seconds, once) and later
processes load the machine code from numba's cache.

Threads: the batch drivers (``_solve_batch``, ``_newton_batch``, ``_lowest_batch``, ``_evaluate_batch``) are
:func:`morphnet.util.jit.rowwise`: a batch of at least two chunks' rows runs as contiguous chunks on
``torch.get_num_threads()`` threads, each chunk by the same serial loop, so the results are the same bits.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from morphnet.physics.robot import MU0
from morphnet.util.jit import ERROR as _NUMBA_ERROR
from morphnet.util.jit import FALSE
from morphnet.util.jit import jit as _jit
from morphnet.util.jit import leaf as _leaf
from morphnet.util.jit import numba as _numba
from morphnet.util.jit import rowwise as _rowwise

if TYPE_CHECKING:
    from morphnet.physics.equilibrium import SolverOptions
    from morphnet.physics.scene import Scene

__all__ = [
    "DENSE_JOINTS_MAX",
    "FusedResult",
    "available",
    "dense_form",
    "evaluate_fused",
    "lowest_fused",
    "newton_fused",
    "solve_fused",
    "supports",
]

_WARNED = {"numba": False}


ENERGY, GRADIENT, HESSIAN = np.int64(0), np.int64(1), np.int64(2)
"""Orders of an evaluation (energy; and gradient with the kinematics; and Hessian), typed as plain
``int64``: a literal order would make numba compile the evaluation once per value
(:data:`morphnet.util.jit.TRUE`)."""
NO_TANGENT = np.int64(0)
"""The ``rhs_mode`` of a Newton solve without a branch tangent."""


def available() -> bool:
    """Whether the fused kernels can run (numba imports); warns once, in one line, when it does not."""
    if _numba is None and not _WARNED["numba"]:
        _WARNED["numba"] = True
        warnings.warn(f"morphnet: numba unavailable ({_NUMBA_ERROR}); using the torch solver", stacklevel=3)
    return _numba is not None


# --------------------------------------------------------------------------------------------- the model
@dataclass
class _Model:
    """A scene as flat float64 arrays (non-dimensional, planar x–z components).

    ``geo``: link lengths ``(N+1,)``; ``k``, ``rest`` ``(N,)``; points: links, body offsets ``(n_p, 2)`` and
    dead-load coefficients ``fc (n_p, 2, n_int)`` (``f = fc · u_int``); vectors likewise with ``hc``;
    dipole elements (point, vector, first actuation column); tendons (weights and spans ``(n_t, N)``,
    ``r_x``, column, tension scale); the dead loads summed per link (:func:`_link_loads`: the loaded links,
    force and moment coefficients ``(n_l, 2, n_int)``), which the kernels evaluate (``fc`` and ``hc`` serve
    the bench's per-element numpy baseline). ``fixed_columns (n_int,)``: the internal actuation per unit
    factor of the fixed loads; ``fixed_level`` their load level. ``ramp_start``, ``ramp_slope``
    ``(n_u, n_int)``: the internal actuation ``u_int(λ, 0) = u (ramp_start + λ ramp_slope)`` (every load's
    ramp is a selection of its actuation scaled by λ, so these products are exact).
    """

    geo: tuple[Any, ...]
    dense: bool  # a coupled load (dipole): dense Newton system and eigvalsh λ_min
    n_internal: int
    fixed_columns: np.ndarray
    fixed_level: float
    ramp_start: np.ndarray
    ramp_slope: np.ndarray


def supports(scene: Scene) -> str | None:
    """None when the fused kernel covers ``scene``, else the reason it does not (kept on the scene)."""
    if not hasattr(scene, "_fused_support"):
        scene._fused_support = _support(scene)  # type: ignore[attr-defined]
    return scene._fused_support  # type: ignore[attr-defined]


def _support(scene: Scene) -> str | None:
    from morphnet.physics.loads.field import DipoleField, UniformField
    from morphnet.physics.loads.gravity import Gravity
    from morphnet.physics.loads.tendon import Tendon
    from morphnet.physics.loads.tip import TipForce

    if not scene.planar:
        return "spatial scene"
    for slot in scene._slots:
        load = slot.load
        if isinstance(load, Tendon) and load.routing != "parallel":
            return "tendon routed between disks"
        if not isinstance(load, UniformField | TipForce | Gravity | DipoleField | Tendon):
            return f"load {type(load).__name__}"
    return None


DENSE_JOINTS_MAX = 96
"""Most joints for which ``backend="auto"`` takes the fused path on a scene with a coupled load (an EPM):
the kernel factors that system densely (O(N³)), the torch path by O(N) sweeps; measured on epm_planar the
fused path was 5.8× faster at N = 40, 1.2× at N = 80 and 0.85× at N = 160."""


def dense_form(scene: Scene) -> bool:
    """Whether the kernel's Newton system for ``scene`` is dense (a coupled load: point dipoles)."""
    return _model(scene).dense


def _model(scene: Scene) -> _Model:
    cached = getattr(scene, "_fused_model", None)
    if cached is not None:
        return cached
    from morphnet.physics.loads.field import DipoleField
    from morphnet.physics.loads.tendon import Tendon

    c = scene.tensors(torch.float64, "cpu")
    n = scene.n_joints
    n_int = scene._internal_width
    pl, po = c.point_links.numpy(), c.point_offsets.numpy()
    vl, vb = c.vector_links.numpy(), c.vector_body.numpy()
    n_p, n_v = pl.size, vl.size
    fc = np.zeros((n_p, 2, n_int))
    hc = np.zeros((n_v, 2, n_int))
    dip: list[tuple[int, int, int]] = []
    ten_w, ten_span, ten_rx, ten_col, ten_scale = [], [], [], [], []
    straight = torch.zeros(1, n, 1, dtype=torch.float64)
    y = c.chain.attach_points(c.chain.pose(straight), c.point_links, c.point_offsets)
    m = c.chain.attach_vectors(c.chain.pose(straight), c.vector_links, c.vector_body)
    for slot in scene._slots:
        load = slot.load
        cols = range(slot.actuation.start, slot.actuation.stop)
        if isinstance(load, DipoleField):
            for e in range(slot.points.stop - slot.points.start):
                dip.append((slot.points.start + e, slot.vectors.start + e, slot.actuation.start))
            continue
        if isinstance(load, Tendon):
            ten_w.append(np.asarray(load._weight, dtype=float))
            ten_span.append(np.asarray(load._span, dtype=float))
            ten_rx.append(float(load._r[0]))
            ten_col.append(slot.actuation.start)
            ten_scale.append(load.ctx.length / load.ctx.energy_scale)
            continue
        # a dead load: element gradients linear in its actuation, read from its own evaluate
        for j, col in enumerate(cols):
            unit = torch.zeros(1, len(cols), dtype=torch.float64)
            unit[0, j] = 1.0
            terms = load.evaluate(y[:, slot.points], m[:, slot.vectors], unit, 1)
            if terms.f is not None:
                fc[slot.points, :, col] += terms.f[0][:, [0, 2]].numpy()
            if terms.h is not None:
                hc[slot.vectors, :, col] += terms.h[0][:, [0, 2]].numpy()
    dip_arr = np.array(dip, dtype=np.int64).reshape(-1, 3)
    links, lf, lh = _link_loads(pl, po[:, [0, 2]], fc, vl, vb[:, [0, 2]], hc, n)
    geo = (
        c.chain.link_lengths.numpy().copy(),
        c.stiffness.numpy().copy(),
        c.rest.numpy().copy(),
        pl.astype(np.int64),
        np.ascontiguousarray(po[:, [0, 2]]),
        vl.astype(np.int64),
        np.ascontiguousarray(vb[:, [0, 2]]),
        fc,
        hc,
        dip_arr,
        np.array([scene.length, scene.energy_scale, MU0 / (4 * math.pi)]),
        np.array(ten_w).reshape(-1, n),
        np.array(ten_span).reshape(-1, n),
        np.array(ten_rx, dtype=float),
        np.array(ten_col, dtype=np.int64),
        np.array(ten_scale, dtype=float),
        links,
        lf,
        lh,
    )
    # the fixed loads' internal columns: their factor ``f`` enters as ``u_int = … + f uc`` for any actuation
    u0 = torch.zeros(1, scene.actuation_dim, dtype=torch.float64)
    uc = (scene.internal_actuation(u0, 0.0, 1.0) - scene.internal_actuation(u0, 0.0, 0.0))[0].numpy()
    # the fixed loads' level does not depend on the actuation
    level = float(scene.intensity(u0, fixed=True)[0]) if scene.has_fixed_loads else 0.0
    eye = torch.eye(scene.actuation_dim, dtype=torch.float64)
    start = scene.internal_actuation(eye, 0.0, 0.0)
    model = _Model(
        geo=geo,
        dense=dip_arr.shape[0] > 0,
        n_internal=n_int,
        fixed_columns=uc.copy(),
        fixed_level=level,
        ramp_start=start.numpy().copy(),
        ramp_slope=(scene.internal_actuation(eye, 1.0, 0.0) - start).numpy().copy(),
    )
    scene._fused_model = model  # type: ignore[attr-defined]
    return model


def _link_loads(
    pl: np.ndarray, po: np.ndarray, fc: np.ndarray, vl: np.ndarray, vb: np.ndarray, hc: np.ndarray, n: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The dead loads summed per link: the links that carry any ``(n_l,)``, and per unit actuation their
    force ``F = Σ f`` and moment coefficients ``(A, B) = Σ (f·o, f_x o_z − f_z o_x)`` over their points (body
    offsets ``o``) and vectors (body vectors ``o``, no force) ``(n_l, 2, n_int)``."""
    lf = np.zeros((n + 1, 2, fc.shape[2]))
    lh = np.zeros((n + 1, 2, fc.shape[2]))
    for links, offsets, coef, force in ((pl, po, fc, True), (vl, vb, hc, False)):
        for lk, (ox, oz), (cx, cz) in zip(links, offsets, coef, strict=True):
            if force:
                lf[lk] += (cx, cz)
            lh[lk, 0] += cx * ox + cz * oz
            lh[lk, 1] += cx * oz - cz * ox
    used = np.flatnonzero(np.any(lf != 0, axis=(1, 2)) | np.any(lh != 0, axis=(1, 2)))
    return used.astype(np.int64), np.ascontiguousarray(lf[used]), np.ascontiguousarray(lh[used])


# --------------------------------------------------------------------------------------------- kernels
@_jit
def _workspace(n, n_p, n_v, n_d, n_u=0):
    """Scratch arrays of one sample: kinematics, elements, per-link sums, gradient, s, dense Hessian; with
    ``n_u`` (the internal actuation's size) the evaluation keeps its element loads between calls at the
    same actuation."""
    return (
        np.empty(n + 1),  # cos φ
        np.empty(n + 1),  # sin φ
        np.empty(n + 2),  # p_x
        np.empty(n + 2),  # p_z
        np.empty((n_p, 2)),  # y (dipole points)
        np.empty((n + 1, 2)),  # f: dead force per loaded link
        np.empty((n_v, 2)),  # m (dipole vectors)
        np.empty((n + 1, 2)),  # h: dead moment coefficients (A, B) per loaded link
        np.empty((4, n + 1)),  # per-link sums
        np.empty(n),  # gradient
        np.empty(n),  # s
        np.empty((n, n)),  # dense Hessian
        np.empty((n_d, 2, 2)),  # dipole Qyy
        np.empty((n_d, 2, 2)),  # dipole Qym
        np.empty(n),  # 14: Newton step
        np.empty(n),  # 15: trial state
        np.empty(n),  # 16: right-hand side
        np.empty((n, n + 4)),  # 17: factor / sweep scratch
        np.empty(n),  # 18: saved gradient or s
        np.empty(n),  # 19: 1/√K
        np.empty((3, n)),  # 20: negative-curvature step scratch
        np.empty((n, n)),  # 21: scaled dense Hessian
        np.empty((4, n)),  # 22: tridiagonal reduction scratch
        np.zeros(n_u + 1),  # 23: the actuation of the link loads in f, h (entry 0: set)
    )


@_leaf
def _linear_loads(coef, ui, out):
    """Element loads linear in the actuation: ``out[e] = coef[e] · ui`` for ``coef (n_e, 2, n_u)``."""
    for e in range(coef.shape[0]):
        for d in range(2):
            acc = 0.0
            for a in range(ui.shape[0]):
                acc += coef[e, d, a] * ui[a]
            out[e, d] = acc


@_leaf
def _joint_cos_sin(theta, cs, sn):
    """``cs[j] = cos θ_{j−1}``, ``sn[j] = sin θ_{j−1}`` for ``j = 1…N``: Taylor polynomials to the rounding
    level for ``|θ| ≤ 0.8`` (a joint's angle; a loop without branches, which the compiler vectorises,
    several times cheaper than the library's calls), the library beyond."""
    n = theta.shape[0]
    for j in range(n):
        x = theta[j]
        x2 = x * x
        s = 1.0 / 1307674368000.0
        s = 1.0 / 6227020800.0 - x2 * s
        s = 1.0 / 39916800.0 - x2 * s
        s = 1.0 / 362880.0 - x2 * s
        s = 1.0 / 5040.0 - x2 * s
        s = 1.0 / 120.0 - x2 * s
        s = 1.0 / 6.0 - x2 * s
        s = x - x * x2 * s
        c = 1.0 / 20922789888000.0
        c = 1.0 / 87178291200.0 - x2 * c
        c = 1.0 / 479001600.0 - x2 * c
        c = 1.0 / 3628800.0 - x2 * c
        c = 1.0 / 40320.0 - x2 * c
        c = 1.0 / 720.0 - x2 * c
        c = 1.0 / 24.0 - x2 * c
        c = 0.5 - x2 * c
        c = 1.0 - x2 * c
        cs[j + 1] = c
        sn[j + 1] = s
    for j in range(n):
        if abs(theta[j]) > 0.8:
            cs[j + 1] = math.cos(theta[j])
            sn[j + 1] = math.sin(theta[j])


def _evaluation(theta, ui, order, geo, dense, ws):
    """Energy of ``theta (N,)`` at internal actuation ``ui``; ``order ≥ 1`` fills the gradient ``ws[9]``,
    ``order 2`` also ``s`` (``ws[10]``, chain form) or the dense Hessian ``ws[11]``. Returns the energy."""
    ll, k, rest, pl, po, vl, vb, _fc, _hc, dip, consts, tw, tspan, trx, tcol, tsc, links, lf, lh = geo
    cs, sn, px, pz, y, f, m, h, per, grad, s, hd, qyy, qym = ws[:14]
    n = k.shape[0]
    n_l = links.shape[0]
    n_u = ui.shape[0]
    _joint_cos_sin(theta, cs, sn)
    cs[0] = 1.0
    sn[0] = 0.0
    px[0] = 0.0
    pz[0] = 0.0
    px[1] = 0.0
    pz[1] = ll[0]
    c_prev = 1.0
    s_prev = 0.0
    accx = 0.0
    accz = ll[0]
    energy = 0.0
    # φ_j = φ_{j−1} + θ_j by the angle-addition formulas; link end points; the elastic energy (three
    # independent recurrences in one sweep)
    for j in range(1, n + 1):
        ct, st = cs[j], sn[j]
        c_prev, s_prev = c_prev * ct - s_prev * st, s_prev * ct + c_prev * st
        cs[j] = c_prev
        sn[j] = s_prev
        accx += s_prev * ll[j]
        accz += c_prev * ll[j]
        px[j + 1] = accx
        pz[j + 1] = accz
        x = theta[j - 1] - rest[j - 1]
        energy += k[j - 1] * x * x
    energy *= 0.5
    # the dead loads per link, f = lf·u and h = lh·u, are kept from the last call at the same actuation
    kept = ws[23]
    same = kept.shape[0] == n_u + 1 and kept[0] == 1.0
    a = 0
    while same and a < n_u:
        same = kept[a + 1] == ui[a]
        a += 1
    if not same:
        _linear_loads(lf, ui, f)
        _linear_loads(lh, ui, h)
        if kept.shape[0] == n_u + 1:
            kept[0] = 1.0
            for a in range(n_u):
                kept[a + 1] = ui[a]
    # a link's dead loads F (force), A, B (its elements' f·o and f × o, body offsets o) give its energy
    # F·p + A cos φ + B sin φ, moment about its start B cos φ − A sin φ and the dot product of its loads
    # with their points: the energy term again (docs/physics.md §1.4)
    if order > 0:
        for r in range(4):
            for j in range(n + 1):
                per[r, j] = 0.0
    for e in range(n_l):
        lk = links[e]
        fx, fz, la, lb = f[e, 0], f[e, 1], h[e, 0], h[e, 1]
        c, sj = cs[lk], sn[lk]
        qx, qz = px[lk], pz[lk]
        dot = (qx * fx + qz * fz) + (c * la + sj * lb)
        energy += dot
        if order > 0:
            per[0, lk] += (qz * fx - qx * fz) + (c * lb - sj * la)
            per[1, lk] += fx
            per[2, lk] += fz
            per[3, lk] += dot
    # point dipoles: U = −m·B(y L − p), B = c (3 r̂ (r̂·s) − s)/|r|³
    length, escale, cmu = consts[0], consts[1], consts[2]
    for d in range(dip.shape[0]):
        ip, iv, col = dip[d, 0], dip[d, 1], dip[d, 2]
        lp, lv = pl[ip], vl[iv]
        ox, oz = po[ip, 0], po[ip, 1]
        y[ip, 0] = px[lp] + (ox * cs[lp] + oz * sn[lp])
        y[ip, 1] = pz[lp] + (oz * cs[lp] - ox * sn[lp])
        ex, ez = vb[iv, 0], vb[iv, 1]
        m[iv, 0] = ex * cs[lv] + ez * sn[lv]
        m[iv, 1] = ez * cs[lv] - ex * sn[lv]
        rx = y[ip, 0] * length - ui[col]
        rz = y[ip, 1] * length - ui[col + 1]
        sx, sz = ui[col + 2], ui[col + 3]
        mx, mz = m[iv, 0], m[iv, 1]
        d2 = rx * rx + rz * rz
        dist = math.sqrt(d2)
        rs = rx * sx + rz * sz
        inv3 = 1.0 / (d2 * dist)
        bx = cmu * inv3 * (3.0 * rx * rs / d2 - sx)
        bz = cmu * inv3 * (3.0 * rz * rs / d2 - sz)
        energy -= (mx * bx + mz * bz) / escale
        if order == 0:
            continue
        # G = 3c/|r|⁵ (r sᵀ + s rᵀ + (r·s) I − 5 (r·s) r rᵀ/|r|²), force ∇(m·B) = G m
        inv5 = inv3 / d2
        g0 = 3.0 * cmu * inv5
        gxx = g0 * (2.0 * rx * sx + rs - 5.0 * rs * rx * rx / d2)
        gzz = g0 * (2.0 * rz * sz + rs - 5.0 * rs * rz * rz / d2)
        gxz = g0 * (rx * sz + sx * rz - 5.0 * rs * rx * rz / d2)
        fx = -(gxx * mx + gxz * mz) * (length / escale)  # the dipole's force and field on its link
        fz = -(gxz * mx + gzz * mz) * (length / escale)
        hx, hz = -bx / escale, -bz / escale
        yx, yz = y[ip, 0], y[ip, 1]
        per[0, lp] += yz * fx - yx * fz
        per[1, lp] += fx
        per[2, lp] += fz
        per[3, lp] += yx * fx + yz * fz
        per[0, lv] += mz * hx - mx * hz
        per[3, lv] += mx * hx + mz * hz
        if order < 2:
            continue
        inv7 = inv5 / d2
        inv9 = inv7 / d2
        am = rx * mx + rz * mz
        ab = mx * sx + mz * sz
        mixx = am * sx + rs * mx + ab * rx
        mixz = am * sz + rs * mz + ab * rz
        q = length * length / escale
        for a in range(2):
            ra = rx if a == 0 else rz
            sa = sx if a == 0 else sz
            ma = mx if a == 0 else mz
            ca = mixx if a == 0 else mixz
            for b in range(2):
                rb = rx if b == 0 else rz
                sb = sx if b == 0 else sz
                mb = mx if b == 0 else mz
                cb = mixx if b == 0 else mixz
                eye = 1.0 if a == b else 0.0
                hab = 3.0 * cmu * inv5 * (sa * mb + ma * sb + ab * eye)
                hab -= 15.0 * cmu * inv7 * (ca * rb + ra * (cb - ab * rb))
                hab -= 15.0 * cmu * inv7 * am * rs * eye
                hab += 105.0 * cmu * inv9 * am * rs * ra * rb
                qyy[d, a, b] = -hab * q
        qym[d, 0, 0] = -gxx * (length / escale)
        qym[d, 0, 1] = -gxz * (length / escale)
        qym[d, 1, 0] = -gxz * (length / escale)
        qym[d, 1, 1] = -gzz * (length / escale)
    # parallel tendons (local): ℓ_k = |h_k − r_x θ_k|
    for t in range(tw.shape[0]):
        tension = ui[tcol[t]] * tsc[t]
        for i in range(n):
            wt = tension * tw[t, i]
            cc = tspan[t, i] - trx[t] * theta[i]
            energy += wt * abs(cc)
    if order == 0:
        return energy
    # the per-link sums (moment, f_x, f_z, dot) summed from the tip
    d0 = 0.0
    d1 = 0.0
    d2s = 0.0
    d3 = 0.0
    for j in range(n, 0, -1):
        d0 += per[0, j]
        d1 += per[1, j]
        d2s += per[2, j]
        d3 += per[3, j]
        qx, qz = px[j], pz[j]
        grad[j - 1] = k[j - 1] * (theta[j - 1] - rest[j - 1]) + (d0 - (qz * d1 - qx * d2s))
        s[j - 1] = -(d3 - (qx * d1 + qz * d2s))
    for t in range(tw.shape[0]):
        tension = ui[tcol[t]] * tsc[t]
        for i in range(n):
            cc = tspan[t, i] - trx[t] * theta[i]
            grad[i] += -trx[t] * tension * tw[t, i] * np.sign(cc)
    if order < 2 or not dense:
        return energy
    for i in range(n):
        for j in range(n):
            hd[i, j] = s[max(i, j)]
        hd[i, i] += k[i]
    # coupled dipole terms Σ_e J_iᵀ Q J_j, J_y,j = e_y × (y_e − q_j) = (r_z, −r_x), J_m = (m_z, −m_x)
    for d in range(dip.shape[0]):
        ip, iv = dip[d, 0], dip[d, 1]
        lk = pl[ip]
        jmx, jmz = m[iv, 1], -m[iv, 0]
        # Q_ym J_m (shared by every joint)
        wx = qym[d, 0, 0] * jmx + qym[d, 0, 1] * jmz
        wz = qym[d, 1, 0] * jmx + qym[d, 1, 1] * jmz
        for i in range(lk):
            aix, aiz = y[ip, 1] - pz[i + 1], -(y[ip, 0] - px[i + 1])
            ux = qyy[d, 0, 0] * aix + qyy[d, 0, 1] * aiz
            uz = qyy[d, 1, 0] * aix + qyy[d, 1, 1] * aiz
            ci = aix * wx + aiz * wz
            for j in range(lk):
                ajx, ajz = y[ip, 1] - pz[j + 1], -(y[ip, 0] - px[j + 1])
                cj = ajx * wx + ajz * wz
                hd[i, j] += ux * ajx + uz * ajz + ci + cj
    return energy


_evaluate = _leaf(_evaluation)
_evaluate_inline = _leaf(_evaluation, inline=True)  # the Newton iteration's evaluation, compiled into it


@_leaf
def _finite(energy, n, order, dense, grad, s, hd):
    """Whether the energy, the gradient and (order 2) the Hessian of the last evaluation are finite."""
    if not math.isfinite(energy):
        return False
    acc = 0.0  # x·0 is 0 for a finite x, NaN otherwise
    if order > 1:
        for i in range(n):
            acc += grad[i] * 0.0 + s[i] * 0.0
    else:
        for i in range(n):
            acc += grad[i] * 0.0
    if order > 1 and dense:
        for i in range(n):
            for j in range(n):
                acc += hd[i, j] * 0.0
    return acc == 0.0


@_leaf
def _solve_shifted(rhs, shift, k, dense, s, hd, x, tmp):
    """``(H + shift K) x = rhs`` from the last evaluated Hessian; returns positive definiteness.

    Chain form: ``z = L x`` turns ``H`` into a tridiagonal whose LDLᵀ pivots decide definiteness. Dense
    form: Cholesky. ``s``, ``hd``: the chain form's ``s`` or the dense Hessian (``ws[10]``, ``ws[11]``, passed
    alone: numba copies every array of a tuple argument at each call). ``tmp (N, N+4)`` keeps the factor for
    :func:`_substitute`."""
    n = k.shape[0]
    if not dense:
        # tridiagonal: diag_i = st_i + st_{i+1} + σ_i, off_i = −st_{i+1}, rhs_i − rhs_{i+1}
        # the leading minors D_i = d_i D_{i−1} − o_i² D_{i−2} carry the recurrence (no division on its
        # path); pivots D_i/D_{i−1} and multipliers o_i D_{i−2}/D_{i−1} from one reciprocal per joint. The
        # minors are rescaled by powers of two (exact) to stay in range. H ≻ 0 iff every D_i > 0.
        pd = True
        d_prev2 = 1.0
        d_prev = 1.0
        q_prev = 1.0  # 1/D_{i−1}
        y = 0.0
        for i in range(n):
            st = k[i] + shift * k[i]
            nxt = k[i + 1] + shift * k[i + 1] if i + 1 < n else 0.0
            sig = s[i] - (s[i + 1] if i + 1 < n else 0.0)
            dg = st + nxt + sig
            r = rhs[i] - (rhs[i + 1] if i + 1 < n else 0.0)
            if i == 0:
                d = dg
                y = r
            else:
                off = -st
                d = dg * d_prev - (off * off) * d_prev2
                ratio = off * (d_prev2 * q_prev)
                tmp[i - 1, 0] = ratio
                y = r - ratio * y
            if not d > 0:
                pd = False
            q = 1.0 / d
            tmp[i, 1] = d_prev * q
            tmp[i, 2] = y
            big = abs(d)
            if big > 1e150 or big < 1e-150:
                e = 2.0**-500 if big > 1e150 else 2.0**500
                d *= e
                d_prev *= e
                q /= e
            d_prev2, d_prev, q_prev = d_prev, d, q
        _back_substitute(n, tmp, x)
        return pd
    if not _cholesky(hd, shift, k, tmp, x):
        return False
    _cholesky_substitute(rhs, n, tmp, x)
    return True


@_leaf
def _cholesky(a, shift, k, c, x):
    """Cholesky factor of ``a + shift diag(k)`` (``a (n, n)`` symmetric, read below the diagonal) into the
    lower triangle of ``c``; False, and ``x`` NaN, where it is not positive definite."""
    n = k.shape[0]
    for i in range(n):
        for j in range(i + 1):
            v = a[i, j] + (shift * k[i] if i == j else 0.0)
            for p in range(j):
                v -= c[i, p] * c[j, p]
            if i == j:
                if not v > 0:
                    for q in range(n):
                        x[q] = math.nan
                    return False
                c[i, i] = math.sqrt(v)
            else:
                c[i, j] = v / c[j, j]
    return True


@_leaf
def _cholesky_substitute(rhs, n, c, x):
    """``x = (c cᵀ)⁻¹ rhs`` for the Cholesky factor ``c`` of :func:`_cholesky`."""
    for i in range(n):
        v = rhs[i]
        for p in range(i):
            v -= c[i, p] * x[p]
        x[i] = v / c[i, i]
    for i in range(n - 1, -1, -1):
        v = x[i]
        for p in range(i + 1, n):
            v -= c[p, i] * x[p]
        x[i] = v / c[i, i]


@_leaf
def _substitute(rhs, n, dense, tmp, x):
    """``x = A⁻¹ rhs`` for the matrix ``A`` that :func:`_solve_shifted` factored last into ``tmp``: the
    chain form's LDLᵀ of the tridiagonal (multipliers in column 0, inverse pivots in column 1), or the
    dense Cholesky factor."""
    if not dense:  # the recurrences carry their values in scalars (array stores would be reloaded)
        y = rhs[0] - (rhs[1] if n > 1 else 0.0)
        tmp[0, 2] = y
        for i in range(1, n):
            y = (rhs[i] - (rhs[i + 1] if i + 1 < n else 0.0)) - tmp[i - 1, 0] * y
            tmp[i, 2] = y
        _back_substitute(n, tmp, x)
        return
    _cholesky_substitute(rhs, n, tmp, x)


@_leaf
def _back_substitute(n, tmp, x):
    """The chain form's back substitution: ``x`` from the forward-substituted ``tmp[:, 2]`` (column 0: the
    LDLᵀ multipliers, 1: the inverse pivots) and ``x = L⁻¹ z``."""
    z = tmp[n - 1, 2] * tmp[n - 1, 1]
    for i in range(n - 2, -1, -1):
        z_next = z
        z = tmp[i, 2] * tmp[i, 1] - tmp[i, 0] * z_next
        x[i + 1] = z_next - z
    x[0] = z


@_leaf
def _quadratic(v, k, dense, ws):
    n = k.shape[0]
    s, hd = ws[10], ws[11]
    out = 0.0
    if not dense:
        z = 0.0
        for i in range(n):
            z += v[i]
            sig = s[i] - (s[i + 1] if i + 1 < n else 0.0)
            out += k[i] * v[i] * v[i] + sig * z * z
        return out
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += hd[i, j] * v[j]
        out += v[i] * acc
    return out


@_leaf
def _dense_hessian(k, dense, ws, out):
    n = k.shape[0]
    s, hd = ws[10], ws[11]
    for i in range(n):
        for j in range(n):
            out[i, j] = hd[i, j] if dense else s[max(i, j)] + (k[i] if i == j else 0.0)


@_leaf
def _tridiagonal_min(a, scratch):
    """Smallest eigenvalue of the symmetric ``a (n, n)`` (overwritten; ``scratch (4, n)``): Householder
    reduction to a tridiagonal matrix, then bisection on its Sturm counts inside the Gershgorin bracket."""
    n = a.shape[0]
    d, e, v, w = scratch[0], scratch[1], scratch[2], scratch[3]
    for i in range(n):
        e[i] = 0.0
    for c in range(n - 2):
        norm = 0.0
        for i in range(c + 1, n):
            norm += a[i, c] * a[i, c]
        norm = math.sqrt(norm)
        alpha = -norm if a[c + 1, c] >= 0 else norm
        d[c] = a[c, c]
        e[c] = alpha
        vn = 0.0
        for i in range(c + 1, n):
            v[i] = a[i, c]
        v[c + 1] -= alpha
        for i in range(c + 1, n):
            vn += v[i] * v[i]
        if vn == 0.0:
            e[c] = a[c + 1, c]
            continue
        vn = math.sqrt(vn)
        for i in range(c + 1, n):
            v[i] /= vn
        vp = 0.0
        for i in range(c + 1, n):
            acc = 0.0
            for j in range(c + 1, n):
                acc += a[i, j] * v[j]
            w[i] = acc
            vp += v[i] * acc
        for i in range(c + 1, n):
            w[i] = 2.0 * (w[i] - vp * v[i])
        for i in range(c + 1, n):
            for j in range(c + 1, n):
                a[i, j] -= v[i] * w[j] + w[i] * v[j]
    if n >= 2:
        d[n - 2] = a[n - 2, n - 2]
        e[n - 2] = a[n - 1, n - 2]
    d[n - 1] = a[n - 1, n - 1]
    lo = math.inf
    hi = math.inf
    for i in range(n):
        r = abs(e[i]) + (abs(e[i - 1]) if i > 0 else 0.0)
        lo = min(lo, d[i] - r)
        hi = min(hi, d[i])
    for _ in range(200):
        if hi - lo <= 2e-16 * max(1.0, abs(lo) + abs(hi)):
            break
        mid = 0.5 * (lo + hi)
        q = d[0] - mid
        below = q < 0
        i = 1
        while i < n and not below:
            q = d[i] - mid - e[i - 1] * e[i - 1] / q
            below = q < 0
            i += 1
        if below:
            hi = mid
        else:
            lo = mid
    return 0.5 * (lo + hi)


@_leaf
def _scaled_min_eigenvalue(k, dense, ws):
    """``λ_min(K^{-1/2} H K^{-1/2})`` of the last evaluated Hessian: Laguerre's iteration on the chain
    form's pivots (:func:`_chain_min`), or the tridiagonal reduction of the dense form."""
    if not dense:
        return _chain_min(ws[10], k)
    n = k.shape[0]
    hs = ws[21]
    _dense_hessian(k, dense, ws, hs)
    for i in range(n):
        for j in range(n):
            hs[i, j] = hs[i, j] / math.sqrt(k[i]) / math.sqrt(k[j])
    return _tridiagonal_min(hs, ws[22])


@_leaf
def tie_break_sign(gv, pref, first, noise):
    """:func:`morphnet.physics.equilibrium.tie_break_sign` of one direction ``v`` from its slope ``gv``, its
    preference ``pref = Σ v_i/√K_i`` and its largest entry ``first``: downhill where ``|gv| > noise``, else
    the sign of ``pref`` (beyond 1e-12), else of ``first``."""
    if abs(gv) > noise:
        return -np.sign(gv)
    if abs(pref) > 1e-12:
        return np.sign(pref)
    return np.sign(first)


@_leaf
def step_sweep(step, grad, k):
    """``(max |step|, max |grad|/k, grad·step)`` of a Newton step: one sweep (both kernels' iterations)."""
    big = 0.0
    gmax = 0.0
    slope = 0.0
    for i in range(k.shape[0]):
        big = max(big, abs(step[i]))
        gmax = max(gmax, abs(grad[i]) / k[i])
        slope += grad[i] * step[i]
    return big, gmax, slope


@_leaf
def clamp_step(step, grad, scale):
    """``step`` scaled by ``scale`` in place; returns its slope ``grad·step`` and ``max |step|``."""
    slope = 0.0
    big = 0.0
    for i in range(step.shape[0]):
        step[i] *= scale
        slope += grad[i] * step[i]
        big = max(big, abs(step[i]))
    return slope, big


@_leaf
def tie_broken_move(theta, grad, vec, inv_sk, eps, step):
    """Near a stationary point (``step`` below 0.1 rad everywhere) add a move of 0.1 rad (largest joint) along
    the lowest scaled eigenvector ``vec``: downhill, unless the slope along it is round-off — then toward the
    sign of ``Σ v_i/√K_i``, or of its largest entry (:func:`morphnet.physics.equilibrium.tie_break_sign`).
    Shared by the planar and the spatial kernel."""
    n = vec.shape[0]
    big = 0.0
    pref = 0.0
    terms = 0.0
    vmax = 0.0
    first = 0.0
    big_v = -1.0
    gv = 0.0
    for i in range(n):
        big = max(big, abs(step[i]))
        v = vec[i]
        gv += v * (grad[i] * inv_sk[i])
        pref += v * inv_sk[i]
        terms += (abs(theta[i]) / inv_sk[i] + abs(grad[i] * inv_sk[i])) * abs(v)
        vmax = max(vmax, abs(v * inv_sk[i]))
        if abs(v) > big_v:
            big_v = abs(v)
            first = v
    sign = tie_break_sign(gv, pref, first, min(64.0 * eps * terms, 1e-12))
    if big < 0.1:
        radius = 0.1 / vmax
        for i in range(n):
            step[i] += sign * radius * vec[i] * inv_sk[i]


@_leaf
def _negative_curvature_step(theta, mu, k, inv_sk, eps, dense, ws, step, tmp):
    """The step of :func:`morphnet.physics.equilibrium._negative_curvature_step` for an indefinite sample
    (``step`` filled), and ``λ_min(Ĥ)``, without a full eigendecomposition: the shifted Newton step
    ``−V (Λ + σ)⁻¹ Vᵀ ĝ`` is ``−(H + σK)⁻¹ g`` (one structured solve), and only the lowest pair is
    needed — ``λ_min`` by bisection, its eigenvector by inverse iteration with ``H − μK``, ``μ`` just
    below ``λ_min`` (positive definite, so the same solve)."""
    n = k.shape[0]
    grad = ws[9]
    l0 = _scaled_min_eigenvalue(k, dense, ws)
    shift = max(mu, -l0 + max(0.1 * abs(l0), 1e-3))
    rhs, vec, y = ws[20][0], ws[20][1], ws[20][2]
    for i in range(n):
        rhs[i] = -grad[i]
    _solve_shifted(rhs, shift, k, dense, ws[10], ws[11], step, tmp)
    # inverse iteration in the scaled variables: v ← K^{1/2} (H − μK)⁻¹ K^{1/2} v
    delta = 1e-8 * max(1.0, abs(l0))
    for i in range(n):
        vec[i] = 1.0 + 0.01 * i
    rounds = 0
    while rounds < 4:
        for i in range(n):
            rhs[i] = vec[i] / inv_sk[i]
        if not _solve_shifted(rhs, -(l0 - delta), k, dense, ws[10], ws[11], y, tmp):
            delta *= 16.0
            if delta > 1.0 + abs(l0):
                break
            continue
        norm = 0.0
        for i in range(n):
            vec[i] = y[i] / inv_sk[i]
            norm += vec[i] * vec[i]
        norm = math.sqrt(norm)
        for i in range(n):
            vec[i] /= norm
        rounds += 1
    tie_broken_move(theta, grad, vec, inv_sk, eps, step)
    return l0


@_leaf
def _newton(
    theta, ui, tol, max_iter, geo, dense, ws, eps, max_step, stab_tol, rhs_mode, target, u_off, tangent,
    contract,
):  # fmt: skip
    """Damped Newton from ``theta`` (updated in place) as :func:`morphnet.physics.equilibrium.newton` does
    for one sample. ``rhs_mode`` 0: no tangent, 1: elastic rhs ``K(θ − θ̄)/target``, 2: ``g(θ, u_off)/target``.
    ``contract``: also stop on the contraction estimate (see :func:`morphnet.physics.equilibrium.newton`).
    Returns ``(iterations, converged, failed)``; ``tangent`` gets ``H⁻¹ rhs`` at convergence."""
    k, rest = geo[1], geo[2]
    n = k.shape[0]
    grad = ws[9]
    dth, trial, rhs, tmp, inv_sk = ws[14], ws[15], ws[16], ws[17], ws[19]
    mu = 0.0
    it = 0
    last = 0.0  # the size of the last full Newton step (0: none)
    for _ in range(max_iter):
        energy = _evaluate_inline(theta, ui, 2, geo, dense, ws)
        if not _finite(energy, n, 2, dense, ws[9], ws[10], ws[11]):
            return it, False, True
        it += 1
        for i in range(n):
            rhs[i] = -grad[i]
        pd = _solve_shifted(rhs, mu, k, dense, ws[10], ws[11], dth, tmp)
        newton = pd and mu == 0.0
        big, gmax, slope = step_sweep(dth, grad, k)
        small_gradient = gmax <= 1e-3 * tol
        polish = newton and big <= tol
        done = polish or (pd and small_gradient)
        if not pd:
            lowest = _negative_curvature_step(theta, mu, k, inv_sk, eps, dense, ws, dth, tmp)
            done = small_gradient and lowest > -stab_tol
            big = 0.0
            for i in range(n):
                big = max(big, abs(dth[i]))
        scale = min(max_step / max(big, 1e-300), 1.0)
        if scale != 1.0 or not pd:  # else the sweep above computed the slope of the step taken
            slope, big = clamp_step(dth, grad, scale)
        noise = 1e3 * eps * (1.0 + abs(energy))
        alpha = 1.0
        accepted = newton and scale == 1.0 and (-slope <= noise or big <= 1e-2)
        if contract and accepted and not done and last > 0.0 and big <= 1e-2:
            rate = big / last  # the contraction of the last two full steps
            if rate < 1.0 and rate * big <= tol * (1.0 - rate):
                done = True
                polish = True
        if not accepted and not done:
            curvature = min(_quadratic(dth, k, dense, ws), 0.0)
            for _ls in range(30):
                for i in range(n):
                    trial[i] = theta[i] + alpha * dth[i]
                e_new = _evaluate(trial, ui, ENERGY, geo, dense, ws)
                if e_new <= energy + 1e-4 * (alpha * slope + 0.5 * alpha * alpha * curvature) + noise and (
                    math.isfinite(e_new)
                ):
                    accepted = True
                    break
                alpha *= 0.5
        move = (accepted and not done) or polish
        a = alpha if move else 0.0
        for i in range(n):
            theta[i] = theta[i] + a * dth[i]
        last = big if (move and newton and scale == 1.0 and alpha == 1.0) else 0.0
        if accepted:
            mu = mu * 0.25 if alpha == 1.0 else mu
        else:
            mu = max(mu * 4.0, 1e-4)
        if mu < 1e-8:
            mu = 0.0
        if done:
            if rhs_mode > 0:
                if rhs_mode == 1:
                    for i in range(n):
                        rhs[i] = k[i] * (theta[i] - rest[i]) / target
                # the Hessian of this iteration, the gradient of the new state at u_off (2)
                if rhs_mode == 2:  # order 1 overwrites s, not the dense Hessian
                    s_save = ws[18]
                    for i in range(n):
                        s_save[i] = ws[10][i]
                    _evaluate(theta, u_off, GRADIENT, geo, dense, ws)
                    for i in range(n):
                        rhs[i] = grad[i] / target
                    for i in range(n):
                        ws[10][i] = s_save[i]
                if newton:  # this iteration factored H itself
                    tpd = True
                    _substitute(rhs, n, dense, tmp, tangent)
                else:
                    tpd = _solve_shifted(rhs, 0.0, k, dense, ws[10], ws[11], tangent, tmp)
                if not tpd:
                    for i in range(n):
                        tangent[i] = 0.0
            return it, True, False
    return it, False, False


@_leaf
def _initial_tangent(theta, u0, u1, geo, dense, ws, out):
    """``dθ/dλ = −H⁻¹ ∂g/∂λ`` at the start of a ramp stage (zero where ``H`` is not positive definite)."""
    k = geo[1]
    n = k.shape[0]
    rhs, tmp, g1 = ws[16], ws[17], ws[18]
    _evaluate(theta, u1, GRADIENT, geo, dense, ws)
    for i in range(n):
        g1[i] = ws[9][i]
    _evaluate(theta, u0, HESSIAN, geo, dense, ws)
    for i in range(n):
        rhs[i] = ws[9][i] - g1[i]
    pd = _solve_shifted(rhs, 0.0, k, dense, ws[10], ws[11], out, tmp)
    ok = pd
    for i in range(n):
        if not math.isfinite(out[i]):
            ok = False
    if not ok:
        for i in range(n):
            out[i] = 0.0


@_leaf
def _pivot_logs(s, k, x):
    """The pivots ``d_i(x)`` of ``(1 − x) A + diag(σ)`` (the chain form's ``H − xK`` after ``z = L θ``):
    ``(positive, Σ d_i'/d_i, Σ (d_i'/d_i)² − d_i''/d_i)``, by the recursion ``d_i = a_i − b_i²/d_{i−1}``
    (``a_i``, ``b_i`` linear in ``x``) and its first two derivatives; the sums stop at the first pivot
    that is not positive."""
    n = k.shape[0]
    g = 0.0
    curv = 0.0
    inv = 1.0  # 1/d_{i−1}
    d1 = 0.0
    d2 = 0.0
    scale = 1.0 - x
    for i in range(n):
        nxt = k[i + 1] if i + 1 < n else 0.0
        sig = s[i] - (s[i + 1] if i + 1 < n else 0.0)
        a = scale * (k[i] + nxt) + sig
        a1 = -(k[i] + nxt)
        if i == 0:
            e, e1, e2 = a, a1, 0.0
        else:  # q = b²/d with b = −(1 − x) k_i, b' = k_i
            b = -scale * k[i]
            b1 = k[i]
            num = (2.0 * b * b1 - b * b * d1 * inv) * inv  # q'
            e = a - b * b * inv
            e1 = a1 - num
            e2 = -((2.0 * b1 * b1 - b * b * d2 * inv) - 2.0 * d1 * num) * inv
        if not e > 0:
            return False, g, curv
        inv = 1.0 / e
        r = e1 * inv
        g += r
        curv += r * r - e2 * inv
        d1, d2 = e1, e2
    return True, g, curv


@_leaf
def _chain_min(s, k):
    """``λ_min(K^{-1/2} H K^{-1/2})`` of the chain form (see
    :meth:`morphnet.physics.hessian.ChainHessian.scaled_min_eigenvalue`, which bisects on the same pivots):
    Laguerre's iteration on ``p(λ) = det((1 − λ) A + diag(σ)) = Π_i d_i(λ)``, a polynomial with real roots
    only (:func:`_pivot_logs` gives ``p'/p`` and ``−(p'/p)'``), from the lower end of the bracket. With
    ``r`` nonzero ``σ_i`` (loads on ``r`` links only, as magnets in a uniform field), ``p`` holds the
    factor ``(1 − λ)^{N−r}`` exactly (``A`` is definite, ``diag(σ)`` of rank ``r``): the iteration runs on
    the rest, of degree ``r``, so the multiple eigenvalue 1 neither slows it nor hides a lower root.
    Left of the smallest root the iterates increase monotonically without passing it, cubically near a
    simple root; where rounding puts a step on or past it (a pivot that is not positive) the point just
    below is tested, then the bracket halved. Returns the largest point whose pivots are all positive (a
    lower bound), once the bracket is below 1e-13 (relative) or a step no longer moves it."""
    n = k.shape[0]
    lo = 1.0
    hi = math.inf
    cum = 0.0
    rank = 0
    for i in range(n):
        sig = s[i] - (s[i + 1] if i + 1 < n else 0.0)
        cum += 1.0 / k[i]
        lo -= abs(sig) * cum
        hi = min(hi, 1.0 + s[i] / k[i])
        if sig != 0.0:
            rank += 1
    ones = n - rank  # the multiplicity of the factor (1 − λ)
    if ones > 0:
        hi = min(hi, 1.0)
        x = hi - 1e-13 * max(1.0, abs(hi))
        if _pivot_logs(s, k, x)[0]:  # no eigenvalue below 1
            return x
    x = lo
    back = 0.0
    for _ in range(100):
        if hi - lo <= 1e-13 * max(1.0, abs(lo)):
            break
        positive, g, curv = _pivot_logs(s, k, x)
        if not positive:  # x is at or past λ_min (a converged step lands on the root up to rounding)
            hi = x
            x = max(hi - back, 0.5 * (lo + hi))
            back *= 1e3
            continue
        lo = x
        back = 1e-13 * max(1.0, abs(x))
        if ones > 0:
            g -= ones / (x - 1.0)
            curv -= ones / ((x - 1.0) * (x - 1.0))
        step = -rank / (g - math.sqrt(max((rank - 1) * (rank * curv - g * g), 0.0)))
        new = x + step
        if not new < hi:
            new = 0.5 * (x + hi)
        if not new > x:
            break
        x = new
    return lo


@_leaf
def settle(theta, ui, converged, failed, geo, dense, ws, stab_tol):
    """The status rule at the end of a solve: ``(status, energy, λ_min)`` of the state ``theta`` at ``ui``
    (:class:`morphnet.physics.equilibrium.Status` codes: 0 converged and stable, 1 converged, not stable,
    2 not converged, 3 failed or not finite). Leaves the state's order-2 evaluation in ``ws``."""
    k = geo[1]
    n = k.shape[0]
    energy = _evaluate(theta, ui, HESSIAN, geo, dense, ws)
    finite = _finite(energy, n, 2, dense, ws[9], ws[10], ws[11])
    lmin = math.nan
    if finite:
        lmin = _scaled_min_eigenvalue(k, dense, ws)
    return status_code(theta, converged, failed, finite, lmin, stab_tol), energy, lmin


@_leaf
def status_code(theta, converged, failed, finite, lmin, stab_tol):
    """:class:`morphnet.physics.equilibrium.Status` of a solve's end state ``theta`` (its evaluation
    ``finite``, its ``λ_min``): shared by the planar and the spatial kernel."""
    for i in range(theta.shape[0]):
        if not math.isfinite(theta[i]):
            finite = False
    if failed or not finite:
        return 3
    stable = lmin > stab_tol
    if converged and stable:
        return 0
    if converged:
        return 1
    return 2


@_rowwise(
    "ua", "ub", "level_act", "level_fix", "theta0", "theta_out", "iters_out", "status_out", "energy_out",
    "resid_out", "eig_out", "frames_out", "tangents_out", "points_out",
)
@_jit
def _solve_batch(
    geo,
    dense,
    ua,
    ub,
    uc,
    level_act,
    level_fix,
    theta0,
    warm,
    continuation,
    has_fixed,
    fopts,
    iopts,
    theta_out,
    iters_out,
    status_out,
    energy_out,
    resid_out,
    eig_out,
    frames_out,
    tangents_out,
    points_out,
):
    """The default rule (or a direct / warm-started solve) for each sample of the batch, one at a time."""
    tol, step_tol, max_step, min_substep, stab_tol, step_load, eps = (
        fopts[0],
        fopts[1],
        fopts[2],
        fopts[3],
        fopts[4],
        fopts[5],
        fopts[6],
    )
    steps, max_iter, step_max_iter = iopts[0], iopts[1], iopts[2]
    k, rest = geo[1], geo[2]
    n = k.shape[0]
    n_u = ua.shape[1]
    ws = _workspace(n, geo[3].shape[0], geo[5].shape[0], geo[9].shape[0], n_u)
    for i in range(n):
        ws[19][i] = 1.0 / math.sqrt(k[i])
    theta = np.empty(n)
    start = np.empty(n)
    tangent = np.empty(n)
    new_tangent = np.empty(n)
    initial = np.empty(n)
    ui = np.empty(n_u)
    u0 = np.empty(n_u)
    u1 = np.empty(n_u)
    u_off = np.empty(n_u)
    for b in range(ua.shape[0]):
        iters = 0
        converged = False
        failed = False
        if warm:
            for i in range(n):
                theta[i] = theta0[b, i]
        else:
            for i in range(n):
                theta[i] = rest[i]
        if continuation and not warm:
            for stage in range(2):
                fixed_stage = stage == 0
                if fixed_stage and not has_fixed:
                    continue
                if fixed_stage:
                    for a in range(n_u):
                        u0[a] = ua[b, a]
                        u1[a] = ua[b, a] + uc[a]
                else:
                    for a in range(n_u):
                        u0[a] = ua[b, a] + uc[a]
                        u1[a] = ua[b, a] + ub[b, a] + uc[a]
                _initial_tangent(theta, u0, u1, geo, dense, ws, initial)
                for i in range(n):
                    tangent[i] = 0.0
                rate = 0.0
                lam = 0.0
                level = level_fix[b] if fixed_stage else level_act[b]
                if math.isnan(level):
                    level = math.inf
                first = 1.0 / min(max(np.ceil(level / step_load), 1.0), float(steps))
                dlam = first
                rhs_mode = 2 if (not fixed_stage and has_fixed) else 1
                for a in range(n_u):
                    u_off[a] = ua[b, a] + uc[a]
                while lam < 1.0:
                    target = min(lam + dlam, 1.0)
                    for a in range(n_u):
                        if fixed_stage:
                            ui[a] = ua[b, a] + target * uc[a]
                        else:
                            ui[a] = ua[b, a] + target * ub[b, a] + uc[a]
                    final = (not fixed_stage) and target == 1.0
                    tl = tol if final else step_tol
                    dl = target - lam
                    size = 0.0
                    for i in range(n):
                        start[i] = dl * tangent[i]
                        size = max(size, abs(start[i]))
                    limit = min(dl * rate, max_step)
                    fac = limit / size if size > limit else 1.0
                    for i in range(n):
                        start[i] = theta[i] + start[i] * fac
                    it, conv, _f = _newton(
                        start,
                        ui,
                        tl,
                        step_max_iter,
                        geo,
                        dense,
                        ws,
                        eps,
                        max_step,
                        stab_tol,
                        rhs_mode,
                        target,
                        u_off,
                        new_tangent,
                        not final,
                    )
                    iters += it
                    mm = 0.0
                    pp = 0.0
                    mp = 0.0
                    turn = 0.0
                    moved = 0.0
                    for i in range(n):
                        pr = (initial[i] if rate == 0.0 else tangent[i]) * dl
                        mv = start[i] - theta[i]
                        mm += mv * mv
                        pp += pr * pr
                        mp += mv * pr
                        turn += abs(mv)
                        moved = max(moved, abs(mv))
                    cosine = mp / max(math.sqrt(mm) * math.sqrt(pp), 1e-300)
                    jumped = cosine < -0.5 and turn > 0.05
                    ok = conv and not (jumped and dlam * 0.5 >= min_substep)
                    if ok:
                        rate = moved / (target - lam)
                        for i in range(n):
                            theta[i] = start[i]
                            tangent[i] = new_tangent[i]
                        lam = target
                        if final:
                            converged = True
                        dlam = min(dlam * 1.5, first)
                    else:
                        dlam *= 0.5
                        if dlam < min_substep:
                            for i in range(n):
                                theta[i] = start[i]
                            lam = 1.0
        for a in range(n_u):
            ui[a] = ua[b, a] + ub[b, a] + uc[a]
        if not converged:
            it, conv, fl = _newton(
                theta, ui, tol, max_iter, geo, dense, ws, eps, max_step, stab_tol, NO_TANGENT, 1.0, u_off,
                new_tangent, FALSE,
            )  # fmt: skip
            iters += it
            converged = conv
            failed = fl
        status, energy, lmin = settle(theta, ui, converged, failed, geo, dense, ws, stab_tol)
        r2 = 0.0
        for i in range(n):
            r2 += ws[9][i] * ws[9][i]
            theta_out[b, i] = theta[i]
        iters_out[b] = iters
        status_out[b] = status
        energy_out[b] = energy
        resid_out[b] = math.sqrt(r2)
        eig_out[b] = lmin
        length = geo[10][0]
        # the final state's kinematics, every entry written (the arrays are not cleared): link frames (x–z
        # rotations), their tangents (third columns), end points (m)
        for j in range(n + 2):
            if j < n + 1:
                c, sj = ws[0][j], ws[1][j]
                fr = frames_out[b, j]
                fr[0, 0], fr[0, 1], fr[0, 2] = c, 0.0, sj
                fr[1, 0], fr[1, 1], fr[1, 2] = 0.0, 1.0, 0.0
                fr[2, 0], fr[2, 1], fr[2, 2] = -sj, 0.0, c
                tangents_out[b, j, 0], tangents_out[b, j, 1], tangents_out[b, j, 2] = sj, 0.0, c
            points_out[b, j, 0] = ws[2][j] * length
            points_out[b, j, 1] = 0.0
            points_out[b, j, 2] = ws[3][j] * length


# --------------------------------------------------------------------------------------------- python side
@dataclass
class FusedResult:
    """Per-sample outputs of :func:`solve_fused` (numpy, float64): ``theta (B, N)``, ``iterations``,
    ``status``, non-dimensional ``energy``, ``residual`` and ``min_eigenvalue`` ``(B,)``, and the
    kinematics of the returned states: link ``frames (B, N + 1, 3, 3)``, their ``tangents (B, N + 1, 3)``
    and link end ``positions (B, N + 2, 3)`` in metres."""

    theta: np.ndarray
    iterations: np.ndarray
    status: np.ndarray
    energy: np.ndarray
    residual: np.ndarray
    min_eigenvalue: np.ndarray
    frames: np.ndarray
    tangents: np.ndarray
    positions: np.ndarray


def solve_fused(
    scene: Scene, u: torch.Tensor, theta0: torch.Tensor | None, opts: SolverOptions
) -> FusedResult:
    """The solve of :func:`morphnet.physics.equilibrium.solve` for actuations ``u (B, n_u)`` (checked), in
    the fused kernel (``supports(scene)`` must be None)."""
    assert opts.tol is not None
    model = _model(scene)
    u64 = u.detach().to(device="cpu", dtype=torch.float64)
    b = u64.shape[0]
    # the ramps are linear: u_int(λ, f) = ua + λ ub + f uc (uc: the fixed loads' columns)
    ua = u64.numpy() @ model.ramp_start
    ub = u64.numpy() @ model.ramp_slope
    with np.errstate(all="ignore"):  # a degenerate load's level is inf or NaN, as in torch: most increments
        level_act = scene.intensity(u64.numpy())
    level_fix = np.full(b, model.fixed_level)
    n = scene.n_joints
    warm = theta0 is not None
    th0 = (
        theta0.detach().to(device="cpu", dtype=torch.float64).reshape(b, n).numpy()
        if theta0 is not None
        else np.zeros((b, n))  # unread: a row per sample only for the driver's chunks
    )
    eps = float(torch.finfo(opts.dtype).eps)
    fopts = np.array(
        [opts.tol, opts.step_tol, opts.max_step, opts.min_substep, opts.stability_tol, opts.step_load, eps]
    )
    iopts = np.array([opts.steps, opts.max_iter, opts.step_max_iter], dtype=np.int64)
    out = FusedResult(
        theta=np.empty((b, n)),
        iterations=np.empty(b, dtype=np.int64),
        status=np.empty(b, dtype=np.uint8),
        energy=np.empty(b),
        residual=np.empty(b),
        min_eigenvalue=np.empty(b),
        frames=np.empty((b, n + 1, 3, 3)),
        tangents=np.empty((b, n + 1, 3)),
        positions=np.empty((b, n + 2, 3)),
    )
    _solve_batch(
        model.geo,
        model.dense,
        ua,
        ub,
        model.fixed_columns,
        level_act,
        level_fix,
        th0,
        warm,
        opts.method == "continuation",
        scene.has_fixed_loads,
        fopts,
        iopts,
        out.theta,
        out.iterations,
        out.status,
        out.energy,
        out.residual,
        out.min_eigenvalue,
        out.frames,
        out.tangents,
        out.positions,
    )
    return out


@_rowwise("theta", "ui", "energy", "grad", "hess")
@_jit
def _evaluate_batch(geo, dense, theta, ui, energy, grad, hess):
    n = geo[1].shape[0]
    ws = _workspace(n, geo[3].shape[0], geo[5].shape[0], geo[9].shape[0])
    for b in range(theta.shape[0]):
        energy[b] = _evaluate(theta[b], ui[b], HESSIAN, geo, dense, ws)
        for i in range(n):
            grad[b, i] = ws[9][i]
        _dense_hessian(geo[1], dense, ws, hess[b])


def evaluate_fused(scene: Scene, theta: torch.Tensor, u_internal: torch.Tensor) -> tuple[np.ndarray, ...]:
    """The kernel's non-dimensional energy ``(B,)``, gradient ``(B, N)`` and dense Hessian ``(B, N, N)`` at
    ``theta (B, N, 1)`` and internal actuation ``u_internal`` (the form the tests check against
    :meth:`Scene.evaluate`)."""
    model = _model(scene)
    b, n = theta.shape[0], scene.n_joints
    th = np.ascontiguousarray(theta.detach().double().reshape(b, n).numpy())
    ui = np.ascontiguousarray(u_internal.detach().double().numpy())
    energy, grad, hess = np.empty(b), np.empty((b, n)), np.empty((b, n, n))
    _evaluate_batch(model.geo, model.dense, th, ui, energy, grad, hess)
    return energy, grad, hess


@_rowwise("theta", "ui", "tol", "iters", "converged", "failed")
@_jit
def _newton_batch(geo, dense, theta, ui, tol, max_iter, eps, max_step, stab_tol, iters, converged, failed):
    """:func:`_newton` from each row of ``theta (B, N)`` (updated in place) at ``ui (B, n_int)``."""
    k = geo[1]
    n = k.shape[0]
    ws = _workspace(n, geo[3].shape[0], geo[5].shape[0], geo[9].shape[0], ui.shape[1])
    for i in range(n):
        ws[19][i] = 1.0 / math.sqrt(k[i])
    unused = np.empty(n)
    for b in range(theta.shape[0]):
        it, conv, fl = _newton(
            theta[b], ui[b], tol[b], max_iter, geo, dense, ws, eps, max_step, stab_tol, NO_TANGENT, 1.0,
            ui[b], unused, FALSE,
        )  # fmt: skip
        iters[b] = it
        converged[b] = conv
        failed[b] = fl


def newton_fused(
    scene: Scene,
    theta: torch.Tensor,
    u_internal: torch.Tensor,
    tol: torch.Tensor,
    max_iter: int,
    opts: SolverOptions,
) -> tuple[torch.Tensor, ...]:
    """:func:`morphnet.physics.equilibrium.newton` (without a tangent) in the kernel: damped Newton from
    ``theta (B, N, 1)`` at ``u_internal (B, n_int)`` with tolerances ``tol (B,)``; returns ``theta``,
    ``iterations``, ``converged`` and ``failed`` as tensors."""
    model = _model(scene)
    b, n = theta.shape[0], scene.n_joints
    th = np.array(theta.detach().to(dtype=torch.float64).reshape(b, n).numpy(), order="C")
    ui = np.ascontiguousarray(u_internal.detach().to(dtype=torch.float64).numpy())
    tl = np.ascontiguousarray(np.broadcast_to(tol.detach().to(dtype=torch.float64).numpy(), (b,)))
    iters = np.empty(b, dtype=np.int64)
    conv, failed = np.empty(b, dtype=np.bool_), np.empty(b, dtype=np.bool_)
    eps = float(torch.finfo(opts.dtype).eps)
    _newton_batch(
        model.geo,
        model.dense,
        th,
        ui,
        tl,
        max_iter,
        eps,
        opts.max_step,
        opts.stability_tol,
        iters,
        conv,
        failed,
    )
    as_t = torch.from_numpy
    return as_t(th).reshape(theta.shape), as_t(iters), as_t(conv), as_t(failed)


@_leaf
def _lowest(theta, ui, geo, dense, ws):
    """``(λ_min(K^-½ H K^-½), energy)`` of the state ``theta (N,)`` at ``ui``, NaN where it is not finite;
    leaves the order-2 evaluation in ``ws``."""
    k = geo[1]
    n = k.shape[0]
    e = _evaluate(theta, ui, HESSIAN, geo, dense, ws)
    ok = _finite(e, n, 2, dense, ws[9], ws[10], ws[11])
    for i in range(n):
        ok = ok and math.isfinite(theta[i])
    if not ok:
        return math.nan, math.nan
    return _scaled_min_eigenvalue(k, dense, ws), e


@_rowwise("theta", "ui", "lam", "energy")
@_jit
def _lowest_batch(geo, dense, theta, ui, lam, energy):
    ws = _workspace(geo[1].shape[0], geo[3].shape[0], geo[5].shape[0], geo[9].shape[0])
    for b in range(theta.shape[0]):
        lam[b], energy[b] = _lowest(theta[b], ui[b], geo, dense, ws)


def lowest_fused(
    scene: Scene, theta: torch.Tensor, u_internal: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """``λ_min(K^-½ H K^-½)`` and the non-dimensional energy ``(B,)`` at ``theta (B, N, 1)`` and
    ``u_internal (B, n_int)``, NaN where the state is not finite."""
    model = _model(scene)
    b, n = theta.shape[0], scene.n_joints
    th = np.ascontiguousarray(theta.detach().to(dtype=torch.float64).reshape(b, n).numpy())
    ui = np.ascontiguousarray(u_internal.detach().to(dtype=torch.float64).numpy())
    lam, energy = np.empty(b), np.empty(b)
    _lowest_batch(model.geo, model.dense, th, ui, lam, energy)
    return torch.from_numpy(lam), torch.from_numpy(energy)


# --------------------------------------------------------------------------------------------- shared
# The kernels that the fused dynamics (morphnet.dynamics.fused), the fused fit (morphnet.sensing.fused) and
# the fused tracer (morphnet.tracing.fused) build on: the loads' evaluation, its workspace, dense Hessian and
# structured solve, a dense Cholesky solve, damped Newton, the stability test.
workspace = _workspace
evaluate_loads = _evaluate
dense_hessian = _dense_hessian
solve_shifted = _solve_shifted
cholesky = _cholesky
cholesky_substitute = _cholesky_substitute
newton = _newton
lowest = _lowest


def kernel_arrays(scene: Scene) -> tuple[tuple[Any, ...], np.ndarray]:
    """The kernels' arrays of ``scene`` (``geo``, see :class:`_Model`) and the fixed loads' internal columns
    (``u_int = … + uc`` at full load), built once per scene."""
    model = _model(scene)
    return model.geo, model.fixed_columns
