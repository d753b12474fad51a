"""Fused execution of the default rule for spatial scenes: one compiled per-sample kernel per static solve.

The spatial counterpart of :mod:`morphnet.physics.fused` (which covers planar scenes): the same rule —
continuation increments sized by the load level and halved on failure, the jump check against the branch
tangent, damped Newton, the negative-curvature step on indefinite iterations, the Armijo line search, the
convergence tests, the final ``λ_min`` and the status rule — for chains with an exp-map rotation vector
per joint (3 DoF with torsion), as one numba function per sample, looped over the batch. Each sample is
computed alone, so its result never depends on the batch.

Per iteration the kernel builds the pose (``R_k = R_{k−1} Exp(θ_k)``, axes ``Z_j = R_j J_r(θ_j)``), the
gradient ``g_j = Z_jᵀ Σ_{e distal of j} [(y_e − q_j) × f_e + m_e × h_e]`` and the Hessian in the generator
form of :class:`~morphnet.physics.hessian.SemiseparableHessian` (diagonal blocks from the exp map's trace
derivatives, ``G_j = Z_j``, ``F_j = (P_j − tr P_j I) Z_j``), and solves the Newton system by the same
tip-to-base elimination with 3 × 3 pivots, whose positive definiteness is the Hessian's.

What it computes differently from the torch path (same quantities, other algorithms): ``λ_min`` of the
scaled Hessian by the torch path's certified bracket (pivot tests of ``H − λK`` and shift-and-invert
Rayleigh quotients, :meth:`SemiseparableHessian.scaled_min_eigenvalue`) at every ``N`` — the torch path
uses a dense ``eigvalsh`` up to :data:`~morphnet.physics.hessian.DENSE_EIGEN_MAX` unknowns; the
indefinite step ``−(H + σK)⁻¹ g`` by one structured solve and the lowest eigenvector by inverse
iteration, where the torch path diagonalises the dense scaled Hessian. Where the lowest eigenvalue is
degenerate (an exactly axisymmetric state) the two may pick different vectors of its eigenspace.

Scope: spatial scenes whose loads are dead loads (uniform field, tip force, gravity; their coefficients
are read from the loads' own torch ``evaluate`` at unit actuations), parallel-routed tendons and point
dipoles (EPM: force and torque; their coupled Hessian terms give generators of rank 6, still O(N)); the
tendon and dipole formulas are written again below and checked against the torch forms by the tests.
Tendons between disks (a dense Hessian), planar scenes (:mod:`morphnet.physics.fused`) and CUDA tensors
are not covered (:func:`supports`). The batch drivers run large batches in chunks on torch's thread count
(:func:`morphnet.util.jit.rowwise`), as the planar ones do. Every function below the workspace and the
batch drivers neither allocates nor returns arrays and is compiled without reference counting
(:func:`morphnet.util.jit.leaf`): with the ~45 arrays of the model and scratch tuples counted at every
call, the kernel ran 1.2–1.3× slower.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from morphnet.physics.fused import (
    ENERGY,
    GRADIENT,
    HESSIAN,
    NO_TANGENT,
    available,
    clamp_step,
    status_code,
    step_sweep,
    tie_broken_move,
)
from morphnet.physics.robot import MU0
from morphnet.util.jit import FALSE, TRUE
from morphnet.util.jit import jit as _jit
from morphnet.util.jit import leaf as _leaf
from morphnet.util.jit import rowwise as _rowwise

if TYPE_CHECKING:
    from morphnet.physics.equilibrium import SolverOptions
    from morphnet.physics.scene import Scene

__all__ = ["SpatialResult", "available", "evaluate_fused", "solve_fused", "supports"]


# --------------------------------------------------------------------------------------------- the model
def supports(scene: Scene) -> str | None:
    """None when the spatial kernel covers ``scene``, else the reason it does not (kept on the scene)."""
    if not hasattr(scene, "_fused_spatial_support"):
        scene._fused_spatial_support = _support(scene)  # type: ignore[attr-defined]
    return scene._fused_spatial_support  # type: ignore[attr-defined]


def _support(scene: Scene) -> str | None:
    from morphnet.physics.loads.field import DipoleField, UniformField
    from morphnet.physics.loads.gravity import Gravity
    from morphnet.physics.loads.tendon import Tendon
    from morphnet.physics.loads.tip import TipForce

    if scene.planar:
        return "planar scene"
    for slot in scene._slots:
        load = slot.load
        if isinstance(load, Tendon) and load.routing != "parallel":
            return "tendon routed between disks"
        if not isinstance(load, UniformField | TipForce | Gravity | Tendon | DipoleField):
            return f"load {type(load).__name__}"
    return None


def _model(scene: Scene) -> tuple[Any, ...]:
    """The scene as flat float64 arrays (non-dimensional): link lengths ``(N+1,)``; ``k``, ``rest``
    ``(3N,)``; points (links, body offsets ``(n_p, 3)``), vectors (links, body components ``(n_v, 3)``) and
    the dead loads' coefficients ``fc (n_p, 3, n_int)``, ``hc (n_v, 3, n_int)`` (``f = fc · u_int``);
    parallel tendons: weights and spans ``(n_t, N)``, offsets ``(n_t, 3)``, column, tension scale; point
    dipoles: (point, vector, first actuation column) per element and ``(L, EI/L, μ0/4π)``."""
    cached = getattr(scene, "_fused_spatial_model", None)
    if cached is not None:
        return cached
    from morphnet.physics.loads.field import DipoleField
    from morphnet.physics.loads.tendon import Tendon

    c = scene.tensors(torch.float64, "cpu")
    n = scene.n_joints
    n_int = scene._internal_width
    pl, po = c.point_links.numpy(), c.point_offsets.numpy()
    vl, vb = c.vector_links.numpy(), c.vector_body.numpy()
    fc = np.zeros((pl.size, 3, n_int))
    hc = np.zeros((vl.size, 3, n_int))
    ten_w, ten_span, ten_r, ten_col, ten_scale = [], [], [], [], []
    dip: list[tuple[int, int, int]] = []
    pose = c.chain.pose(torch.zeros(1, n, 3, dtype=torch.float64), with_axes=False)
    y = c.chain.attach_points(pose, c.point_links, c.point_offsets)
    m = c.chain.attach_vectors(pose, c.vector_links, c.vector_body)
    for slot in scene._slots:
        load = slot.load
        if isinstance(load, DipoleField):
            for e in range(slot.points.stop - slot.points.start):
                dip.append((slot.points.start + e, slot.vectors.start + e, slot.actuation.start))
            continue
        if isinstance(load, Tendon):
            ten_w.append(np.asarray(load._weight, dtype=float))
            ten_span.append(np.asarray(load._span, dtype=float))
            ten_r.append(np.asarray(load._r, dtype=float))
            ten_col.append(slot.actuation.start)
            ten_scale.append(load.ctx.length / load.ctx.energy_scale)
            continue
        cols = range(slot.actuation.start, slot.actuation.stop)
        # a dead load: element gradients linear in its actuation, read from its own evaluate
        for j, col in enumerate(cols):
            unit = torch.zeros(1, len(cols), dtype=torch.float64)
            unit[0, j] = 1.0
            terms = load.evaluate(y[:, slot.points], m[:, slot.vectors], unit, 1)
            if terms.f is not None:
                fc[slot.points, :, col] += terms.f[0].numpy()
            if terms.h is not None:
                hc[slot.vectors, :, col] += terms.h[0].numpy()
    geo = (
        c.chain.link_lengths.numpy().copy(),
        c.stiffness.numpy().copy(),
        c.rest.numpy().copy(),
        pl.astype(np.int64),
        np.ascontiguousarray(po),
        vl.astype(np.int64),
        np.ascontiguousarray(vb),
        fc,
        hc,
        np.array(ten_w).reshape(-1, n),
        np.array(ten_span).reshape(-1, n),
        np.array(ten_r).reshape(-1, 3),
        np.array(ten_col, dtype=np.int64),
        np.array(ten_scale, dtype=float),
        np.array(dip, dtype=np.int64).reshape(-1, 3),
        np.array([scene.length, scene.energy_scale, MU0 / (4 * math.pi)]),
    )
    scene._fused_spatial_model = geo  # type: ignore[attr-defined]
    return geo


# --------------------------------------------------------------------------------------------- kernels
@_jit
def _workspace(nj, n_p, n_v, n_d):
    """Scratch arrays of one sample (``nj`` joints, ``n = 3 nj`` unknowns, ``n_d`` dipole elements: the
    generators then have ``r = 6`` rows, else 3)."""
    n = 3 * nj
    r = 6 if n_d > 0 else 3
    return (
        np.empty((nj + 1, 3, 3)),  # 0: link frames R_k
        np.empty((nj + 2, 3)),  # 1: link end points
        np.empty((nj, 3, 3)),  # 2: axes Z_j
        np.empty((nj, 7)),  # 3: radial coefficients (a0, b0, a1, a2, b1, b2, c0)
        np.empty((n_p, 3)),  # 4: y
        np.empty((n_p, 3)),  # 5: f
        np.empty((n_v, 3)),  # 6: m
        np.empty((n_v, 3)),  # 7: h
        np.empty((nj + 1, 3)),  # 8: per-link moments
        np.empty((nj + 1, 3)),  # 9: per-link forces
        np.empty((nj + 1, 3, 3)),  # 10: per-link Σ y fᵀ + m hᵀ
        np.empty(n),  # 11: gradient
        np.empty((nj, 3, 3)),  # 12: diagonal blocks D_j (with K)
        np.empty((nj, r, 3)),  # 13: row generators G_j
        np.empty((nj, r, 3)),  # 14: column generators F_j
        np.empty(n),  # 15: Newton step
        np.empty(n),  # 16: trial state
        np.empty(n),  # 17: right-hand side
        np.empty(n),  # 18: scratch vector
        np.empty(n),  # 19: 1/√K
        np.empty((nj, 3)),  # 20: sweep y_i
        np.empty((nj, 3, r)),  # 21: sweep Q_i
        np.empty(r),  # 22: quadratic's distal sum
        np.empty(n),  # 23: scratch vector
        np.empty(n),  # 24: scratch vector
        np.empty(n),  # 25: scratch vector
        np.empty((n_d, 3, 3)),  # 26: dipoles' ∂²V/∂y²
        np.empty((n_d, 3, 3)),  # 27: dipoles' ∂²V/∂y∂m
        np.empty((nj + 1, 4, 3, 3)),  # 28: per-link coupled terms (T0, T1, U0, U1)
        np.empty((4, 3, 3)),  # 29: their distal sums
        np.empty((r, r)),  # 30: general sweep M
        np.empty(r),  # 31: general sweep c
        np.empty((3, r)),  # 32: general sweep Gᵀ M
        np.empty((3, r)),  # 33: general sweep E
        np.empty(r),  # 34: general sweep π
        np.empty((4, 3, 3)),  # 35: 3 × 3 scratch
        np.empty((nj, 3, r)),  # 36: general sweep E_i
        np.empty((nj, 6)),  # 37: general sweep pivot inverses (00, 01, 02, 11, 12, 22)
    )


@_leaf
def _series(t2, c0, c1, c2, c3, c4):
    return (((c4 * t2 + c3) * t2 + c2) * t2 + c1) * t2 + c0


@_leaf
def _radial(w0, w1, w2, out):
    """:func:`morphnet.physics.so3.radial_coefficients` of one rotation vector into ``out (7,)``."""
    t2 = w0 * w0 + w1 * w1 + w2 * w2
    t = math.sqrt(t2)
    if t < 0.25:
        out[0] = _series(t2, 1.0, -1 / 6, 1 / 120, -1 / 5040, 1 / 362880)
        out[1] = _series(t2, 1 / 2, -1 / 24, 1 / 720, -1 / 40320, 1 / 3628800)
        out[2] = _series(t2, -1 / 3, 1 / 30, -1 / 840, 1 / 45360, -1 / 3991680)
        out[3] = ((-1 / 498960 * t2 + 1 / 7560) * t2 - 1 / 210) * t2 + 1 / 15
        out[4] = _series(t2, -1 / 12, 1 / 180, -1 / 6720, 1 / 453600, -1 / 47900160)
        out[5] = ((-1 / 5987520 * t2 + 1 / 75600) * t2 - 1 / 1680) * t2 + 1 / 90
        out[6] = ((-1 / 362880 * t2 + 1 / 5040) * t2 - 1 / 120) * t2 + 1 / 6
        return
    s = math.sin(t)
    c = math.cos(t)
    inv = 1.0 / t
    inv2 = inv * inv
    inv3 = inv2 * inv
    out[0] = s * inv
    out[1] = (1 - c) * inv2
    out[2] = (t * c - s) * inv3
    out[3] = (3 * s - 3 * t * c - t * t * s) * inv3 * inv2
    out[4] = (t * s - 2 + 2 * c) * inv2 * inv2
    out[5] = (t * t * c - 5 * t * s + 8 - 8 * c) * inv3 * inv3
    out[6] = (t - s) * inv2 * inv


@_leaf
def _evaluate(theta, ui, order, geo, ws):
    """Energy of ``theta (3N,)`` at internal actuation ``ui``; ``order ≥ 1`` fills the gradient ``ws[11]``,
    ``order 2`` also the Hessian's generators (``ws[12..14]``). Returns the energy."""
    ll, k, rest, pl, po, vl, vb, fc, hc, tw, tspan, tr, tcol, tsc, dip, consts = geo
    rot, pts, ax, rc, y, f, m, h, mom, frc, outer, grad, hd, hg, hf = ws[:15]
    nj = ll.shape[0] - 1
    n = 3 * nj
    n_p = pl.shape[0]
    n_v = vl.shape[0]
    n_u = ui.shape[0]
    r01 = r02 = r10 = r12 = r20 = r21 = 0.0
    r00 = r11 = r22 = 1.0
    rot[0, 0, 0] = r00
    rot[0, 0, 1] = r01
    rot[0, 0, 2] = r02
    rot[0, 1, 0] = r10
    rot[0, 1, 1] = r11
    rot[0, 1, 2] = r12
    rot[0, 2, 0] = r20
    rot[0, 2, 1] = r21
    rot[0, 2, 2] = r22
    for j in range(nj):
        w0, w1, w2 = theta[3 * j], theta[3 * j + 1], theta[3 * j + 2]
        cf = rc[j]
        _radial(w0, w1, w2, cf)
        bx, by, bz = cf[1] * w0, cf[1] * w1, cf[1] * w2
        ax_, ay_, az_ = cf[0] * w0, cf[0] * w1, cf[0] * w2
        bxy, bxz, byz = bx * w1, bx * w2, by * w2
        e00 = 1 - by * w1 - bz * w2
        e01 = bxy - az_
        e02 = bxz + ay_
        e10 = bxy + az_
        e11 = 1 - bx * w0 - bz * w2
        e12 = byz - ax_
        e20 = bxz - ay_
        e21 = byz + ax_
        e22 = 1 - bx * w0 - by * w1
        n00 = r00 * e00 + r01 * e10 + r02 * e20
        n01 = r00 * e01 + r01 * e11 + r02 * e21
        n02 = r00 * e02 + r01 * e12 + r02 * e22
        n10 = r10 * e00 + r11 * e10 + r12 * e20
        n11 = r10 * e01 + r11 * e11 + r12 * e21
        n12 = r10 * e02 + r11 * e12 + r12 * e22
        n20 = r20 * e00 + r21 * e10 + r22 * e20
        n21 = r20 * e01 + r21 * e11 + r22 * e21
        n22 = r20 * e02 + r21 * e12 + r22 * e22
        r00 = n00
        rot[j + 1, 0, 0] = r00
        r01 = n01
        rot[j + 1, 0, 1] = r01
        r02 = n02
        rot[j + 1, 0, 2] = r02
        r10 = n10
        rot[j + 1, 1, 0] = r10
        r11 = n11
        rot[j + 1, 1, 1] = r11
        r12 = n12
        rot[j + 1, 1, 2] = r12
        r20 = n20
        rot[j + 1, 2, 0] = r20
        r21 = n21
        rot[j + 1, 2, 1] = r21
        r22 = n22
        rot[j + 1, 2, 2] = r22
        if order > 0:
            bx, by, bz = cf[6] * w0, cf[6] * w1, cf[6] * w2
            ax_, ay_, az_ = -cf[1] * w0, -cf[1] * w1, -cf[1] * w2
            bxy, bxz, byz = bx * w1, bx * w2, by * w2
            e00 = 1 - by * w1 - bz * w2
            e01 = bxy - az_
            e02 = bxz + ay_
            e10 = bxy + az_
            e11 = 1 - bx * w0 - bz * w2
            e12 = byz - ax_
            e20 = bxz - ay_
            e21 = byz + ax_
            e22 = 1 - bx * w0 - by * w1
            z = ax[j]
            z[0, 0] = r00 * e00 + r01 * e10 + r02 * e20
            z[0, 1] = r00 * e01 + r01 * e11 + r02 * e21
            z[0, 2] = r00 * e02 + r01 * e12 + r02 * e22
            z[1, 0] = r10 * e00 + r11 * e10 + r12 * e20
            z[1, 1] = r10 * e01 + r11 * e11 + r12 * e21
            z[1, 2] = r10 * e02 + r11 * e12 + r12 * e22
            z[2, 0] = r20 * e00 + r21 * e10 + r22 * e20
            z[2, 1] = r20 * e01 + r21 * e11 + r22 * e21
            z[2, 2] = r20 * e02 + r21 * e12 + r22 * e22

    for a in range(3):
        pts[0, a] = 0.0
    for j in range(nj + 1):
        for a in range(3):
            pts[j + 1, a] = pts[j, a] + rot[j, a, 2] * ll[j]
    energy = 0.0
    for i in range(n):
        x = theta[i] - rest[i]
        energy += k[i] * x * x
    energy *= 0.5
    for e in range(n_p):
        lk = pl[e]
        for a in range(3):
            y[e, a] = pts[lk, a] + (
                rot[lk, a, 0] * po[e, 0] + rot[lk, a, 1] * po[e, 1] + rot[lk, a, 2] * po[e, 2]
            )
            acc = 0.0
            for c in range(n_u):
                acc += fc[e, a, c] * ui[c]
            f[e, a] = acc
            energy += acc * y[e, a]
    for e in range(n_v):
        lk = vl[e]
        for a in range(3):
            m[e, a] = rot[lk, a, 0] * vb[e, 0] + rot[lk, a, 1] * vb[e, 1] + rot[lk, a, 2] * vb[e, 2]
            acc = 0.0
            for c in range(n_u):
                acc += hc[e, a, c] * ui[c]
            h[e, a] = acc
            energy += acc * m[e, a]
    if dip.shape[0] > 0:
        energy += _dipoles(ui, order, dip, consts, ws)
    # parallel tendons (local): ℓ_k = |h_k e₃ − r × θ_k|
    for t in range(tw.shape[0]):
        tension = ui[tcol[t]] * tsc[t]
        r0, r1, r2 = tr[t, 0], tr[t, 1], tr[t, 2]
        for j in range(nj):
            th0, th1, th2 = theta[3 * j], theta[3 * j + 1], theta[3 * j + 2]
            c0 = -(r1 * th2 - r2 * th1)
            c1 = -(r2 * th0 - r0 * th2)
            c2 = -(r0 * th1 - r1 * th0) + tspan[t, j]
            size = max(math.sqrt(c0 * c0 + c1 * c1 + c2 * c2), 1e-300)
            energy += tension * tw[t, j] * size
    if order == 0:
        return energy
    for j in range(nj + 1):
        for a in range(3):
            mom[j, a] = 0.0
            frc[j, a] = 0.0
            for b in range(3):
                outer[j, a, b] = 0.0
    for e in range(n_p):
        lk = pl[e]
        mom[lk, 0] += y[e, 1] * f[e, 2] - y[e, 2] * f[e, 1]
        mom[lk, 1] += y[e, 2] * f[e, 0] - y[e, 0] * f[e, 2]
        mom[lk, 2] += y[e, 0] * f[e, 1] - y[e, 1] * f[e, 0]
        for a in range(3):
            frc[lk, a] += f[e, a]
        if order > 1:
            for a in range(3):
                for b in range(3):
                    outer[lk, a, b] += y[e, a] * f[e, b]
    for e in range(n_v):
        lk = vl[e]
        mom[lk, 0] += m[e, 1] * h[e, 2] - m[e, 2] * h[e, 1]
        mom[lk, 1] += m[e, 2] * h[e, 0] - m[e, 0] * h[e, 2]
        mom[lk, 2] += m[e, 0] * h[e, 1] - m[e, 1] * h[e, 0]
        if order > 1:
            for a in range(3):
                for b in range(3):
                    outer[lk, a, b] += m[e, a] * h[e, b]
    nd = dip.shape[0]
    if order > 1 and nd > 0:
        _coupled_per_link(pl, dip, ws)
    # suffix sums over the links distal of each joint, from the tip
    dm0 = dm1 = dm2 = df0 = df1 = df2 = do00 = do01 = do02 = do10 = do11 = do12 = do20 = do21 = do22 = 0.0
    for j in range(nj, 0, -1):  # joint j (1..N) at pts[j], between links j − 1 and j
        dm0 += mom[j, 0]
        df0 += frc[j, 0]
        dm1 += mom[j, 1]
        df1 += frc[j, 1]
        dm2 += mom[j, 2]
        df2 += frc[j, 2]
        q0, q1, q2 = pts[j, 0], pts[j, 1], pts[j, 2]
        cv0 = dm0 - (q1 * df2 - q2 * df1)
        cv1 = dm1 - (q2 * df0 - q0 * df2)
        cv2 = dm2 - (q0 * df1 - q1 * df0)
        z = ax[j - 1]
        z00, z01, z02 = z[0, 0], z[0, 1], z[0, 2]
        z10, z11, z12 = z[1, 0], z[1, 1], z[1, 2]
        z20, z21, z22 = z[2, 0], z[2, 1], z[2, 2]
        i0 = 3 * (j - 1)
        grad[i0 + 0] = k[i0 + 0] * (theta[i0 + 0] - rest[i0 + 0]) + (z00 * cv0 + z10 * cv1 + z20 * cv2)
        grad[i0 + 1] = k[i0 + 1] * (theta[i0 + 1] - rest[i0 + 1]) + (z01 * cv0 + z11 * cv1 + z21 * cv2)
        grad[i0 + 2] = k[i0 + 2] * (theta[i0 + 2] - rest[i0 + 2]) + (z02 * cv0 + z12 * cv1 + z22 * cv2)
        if order < 2:
            continue
        do00 += outer[j, 0, 0]
        do01 += outer[j, 0, 1]
        do02 += outer[j, 0, 2]
        do10 += outer[j, 1, 0]
        do11 += outer[j, 1, 1]
        do12 += outer[j, 1, 2]
        do20 += outer[j, 2, 0]
        do21 += outer[j, 2, 1]
        do22 += outer[j, 2, 2]
        p00 = do00 - q0 * df0
        p01 = do01 - q0 * df1
        p02 = do02 - q0 * df2
        p10 = do10 - q1 * df0
        p11 = do11 - q1 * df1
        p12 = do12 - q1 * df2
        p20 = do20 - q2 * df0
        p21 = do21 - q2 * df1
        p22 = do22 - q2 * df2
        trp = p00 + p11 + p22
        g = hg[j - 1]
        fo = hf[j - 1]
        g[0, 0] = z00
        fo[0, 0] = p00 * z00 + p01 * z10 + p02 * z20 - trp * z00
        g[0, 1] = z01
        fo[0, 1] = p00 * z01 + p01 * z11 + p02 * z21 - trp * z01
        g[0, 2] = z02
        fo[0, 2] = p00 * z02 + p01 * z12 + p02 * z22 - trp * z02
        g[1, 0] = z10
        fo[1, 0] = p10 * z00 + p11 * z10 + p12 * z20 - trp * z10
        g[1, 1] = z11
        fo[1, 1] = p10 * z01 + p11 * z11 + p12 * z21 - trp * z11
        g[1, 2] = z12
        fo[1, 2] = p10 * z02 + p11 * z12 + p12 * z22 - trp * z12
        g[2, 0] = z20
        fo[2, 0] = p20 * z00 + p21 * z10 + p22 * z20 - trp * z20
        g[2, 1] = z21
        fo[2, 1] = p20 * z01 + p21 * z11 + p22 * z21 - trp * z21
        g[2, 2] = z22
        fo[2, 2] = p20 * z02 + p21 * z12 + p22 * z22 - trp * z22
        # A = R_jᵀ P R_{j−1}: the diagonal block is the Hessian of tr(Exp(θ_j) A)
        ra = rot[j]
        rb = rot[j - 1]
        u00 = p00 * rb[0, 0] + p01 * rb[1, 0] + p02 * rb[2, 0]
        u01 = p00 * rb[0, 1] + p01 * rb[1, 1] + p02 * rb[2, 1]
        u02 = p00 * rb[0, 2] + p01 * rb[1, 2] + p02 * rb[2, 2]
        u10 = p10 * rb[0, 0] + p11 * rb[1, 0] + p12 * rb[2, 0]
        u11 = p10 * rb[0, 1] + p11 * rb[1, 1] + p12 * rb[2, 1]
        u12 = p10 * rb[0, 2] + p11 * rb[1, 2] + p12 * rb[2, 2]
        u20 = p20 * rb[0, 0] + p21 * rb[1, 0] + p22 * rb[2, 0]
        u21 = p20 * rb[0, 1] + p21 * rb[1, 1] + p22 * rb[2, 1]
        u22 = p20 * rb[0, 2] + p21 * rb[1, 2] + p22 * rb[2, 2]
        a00 = ra[0, 0] * u00 + ra[1, 0] * u10 + ra[2, 0] * u20
        a01 = ra[0, 0] * u01 + ra[1, 0] * u11 + ra[2, 0] * u21
        a02 = ra[0, 0] * u02 + ra[1, 0] * u12 + ra[2, 0] * u22
        a10 = ra[0, 1] * u00 + ra[1, 1] * u10 + ra[2, 1] * u20
        a11 = ra[0, 1] * u01 + ra[1, 1] * u11 + ra[2, 1] * u21
        a12 = ra[0, 1] * u02 + ra[1, 1] * u12 + ra[2, 1] * u22
        a20 = ra[0, 2] * u00 + ra[1, 2] * u10 + ra[2, 2] * u20
        a21 = ra[0, 2] * u01 + ra[1, 2] * u11 + ra[2, 2] * u21
        a22 = ra[0, 2] * u02 + ra[1, 2] * u12 + ra[2, 2] * u22
        w0, w1, w2 = theta[i0], theta[i0 + 1], theta[i0 + 2]
        cf = rc[j - 1]
        b0, a1, a2, b1, b2 = cf[1], cf[2], cf[3], cf[4], cf[5]
        c0, c1, c2 = a12 - a21, a20 - a02, a01 - a10
        tra = a00 + a11 + a22
        wc = w0 * c0 + w1 * c1 + w2 * c2
        aw0 = a00 * w0 + a01 * w1 + a02 * w2
        at0 = a00 * w0 + a10 * w1 + a20 * w2
        aw1 = a10 * w0 + a11 * w1 + a12 * w2
        at1 = a01 * w0 + a11 * w1 + a21 * w2
        aw2 = a20 * w0 + a21 * w1 + a22 * w2
        at2 = a02 * w0 + a12 * w1 + a22 * w2
        qq = (w0 * aw0 + w1 * aw1 + w2 * aw2) - (w0 * w0 + w1 * w1 + w2 * w2) * tra
        dq0 = aw0 + at0 - 2 * tra * w0
        dq1 = aw1 + at1 - 2 * tra * w1
        dq2 = aw2 + at2 - 2 * tra * w2
        blk = hd[j - 1]
        blk[0, 0] = (
            a1 * (c0 * w0 + w0 * c0)
            + wc * (a1 + a2 * w0 * w0)
            + b0 * (a00 + a00 - 2 * tra)
            + b1 * (dq0 * w0 + w0 * dq0)
            + qq * (b1 + b2 * w0 * w0)
            + k[i0 + 0]
        )
        blk[0, 1] = (
            a1 * (c0 * w1 + w0 * c1)
            + wc * (a2 * w0 * w1)
            + b0 * (a01 + a10)
            + b1 * (dq0 * w1 + w0 * dq1)
            + qq * (b2 * w0 * w1)
        )
        blk[0, 2] = (
            a1 * (c0 * w2 + w0 * c2)
            + wc * (a2 * w0 * w2)
            + b0 * (a02 + a20)
            + b1 * (dq0 * w2 + w0 * dq2)
            + qq * (b2 * w0 * w2)
        )
        blk[1, 0] = blk[0, 1]
        blk[1, 1] = (
            a1 * (c1 * w1 + w1 * c1)
            + wc * (a1 + a2 * w1 * w1)
            + b0 * (a11 + a11 - 2 * tra)
            + b1 * (dq1 * w1 + w1 * dq1)
            + qq * (b1 + b2 * w1 * w1)
            + k[i0 + 1]
        )
        blk[1, 2] = (
            a1 * (c1 * w2 + w1 * c2)
            + wc * (a2 * w1 * w2)
            + b0 * (a12 + a21)
            + b1 * (dq1 * w2 + w1 * dq2)
            + qq * (b2 * w1 * w2)
        )
        blk[2, 0] = blk[0, 2]
        blk[2, 1] = blk[1, 2]
        blk[2, 2] = (
            a1 * (c2 * w2 + w2 * c2)
            + wc * (a1 + a2 * w2 * w2)
            + b0 * (a22 + a22 - 2 * tra)
            + b1 * (dq2 * w2 + w2 * dq2)
            + qq * (b1 + b2 * w2 * w2)
            + k[i0 + 2]
        )
        if nd > 0:
            _coupled_joint(j, ws)

    for t in range(tw.shape[0]):
        tension = ui[tcol[t]] * tsc[t]
        r0, r1, r2 = tr[t, 0], tr[t, 1], tr[t, 2]
        for j in range(nj):
            wt = tension * tw[t, j]
            th0, th1, th2 = theta[3 * j], theta[3 * j + 1], theta[3 * j + 2]
            c0 = -(r1 * th2 - r2 * th1)
            c1 = -(r2 * th0 - r0 * th2)
            c2 = -(r0 * th1 - r1 * th0) + tspan[t, j]
            size = max(math.sqrt(c0 * c0 + c1 * c1 + c2 * c2), 1e-300)
            u0, u1, u2 = c0 / size, c1 / size, c2 / size
            grad[3 * j] += wt * (r1 * u2 - r2 * u1)  # ∂|c|/∂θ = r × ĉ
            grad[3 * j + 1] += wt * (r2 * u0 - r0 * u2)
            grad[3 * j + 2] += wt * (r0 * u1 - r1 * u0)
            if order < 2:
                continue
            # [r]×ᵀ (I − ĉĉᵀ) [r]× wt/|c| = (|r|² I − r rᵀ − v vᵀ) wt/|c|, v = ĉ × r
            v0 = u1 * r2 - u2 * r1
            v1 = u2 * r0 - u0 * r2
            v2 = u0 * r1 - u1 * r0
            rr = r0 * r0 + r1 * r1 + r2 * r2
            rv = (r0, r1, r2)
            vv = (v0, v1, v2)
            cw = wt / size
            blk = hd[j]
            for a in range(3):
                for b in range(3):
                    blk[a, b] += cw * ((rr if a == b else 0.0) - rv[a] * rv[b] - vv[a] * vv[b])
    return energy


@_leaf
def _dipoles(ui, order, dip, consts, ws):
    """Point dipoles ``U = −m·B(yL − p)``, ``B = c (3 r̂ (r̂·s) − s)/|r|³`` on the elements ``dip``: returns
    their energy; ``order ≥ 1`` adds ``∂V/∂y`` to ``f`` and ``∂V/∂m`` to ``h``, ``order 2`` fills the
    element Hessians ``∂²V/∂y²`` (ws[26]) and ``∂²V/∂y∂m`` (ws[27]) (see
    :mod:`morphnet.physics.loads.field`)."""
    y, f, m, h, qyy, qym = ws[4], ws[5], ws[6], ws[7], ws[26], ws[27]
    length, escale, cmu = consts[0], consts[1], consts[2]
    energy = 0.0
    for d in range(dip.shape[0]):
        ip, iv, col = dip[d, 0], dip[d, 1], dip[d, 2]
        r = (y[ip, 0] * length - ui[col], y[ip, 1] * length - ui[col + 1], y[ip, 2] * length - ui[col + 2])
        sv = (ui[col + 3], ui[col + 4], ui[col + 5])
        mv = (m[iv, 0], m[iv, 1], m[iv, 2])
        d2 = r[0] * r[0] + r[1] * r[1] + r[2] * r[2]
        dist = math.sqrt(d2)
        rs = r[0] * sv[0] + r[1] * sv[1] + r[2] * sv[2]
        inv3 = 1.0 / (d2 * dist)
        bf = (
            cmu * inv3 * (3.0 * r[0] * rs / d2 - sv[0]),
            cmu * inv3 * (3.0 * r[1] * rs / d2 - sv[1]),
            cmu * inv3 * (3.0 * r[2] * rs / d2 - sv[2]),
        )
        energy -= (mv[0] * bf[0] + mv[1] * bf[1] + mv[2] * bf[2]) / escale
        if order == 0:
            continue
        # G = 3c/|r|⁵ (r sᵀ + s rᵀ + (r·s) I − 5 (r·s) r rᵀ/|r|²), force ∇(m·B) = G m
        inv5 = inv3 / d2
        g0 = 3.0 * cmu * inv5
        inv7 = inv5 / d2
        inv9 = inv7 / d2
        am = r[0] * mv[0] + r[1] * mv[1] + r[2] * mv[2]
        ab = mv[0] * sv[0] + mv[1] * sv[1] + mv[2] * sv[2]
        for a in range(3):
            gm = 0.0
            for b in range(3):
                eye = 1.0 if a == b else 0.0
                gab = g0 * (r[a] * sv[b] + sv[a] * r[b] + rs * eye - 5.0 * rs * r[a] * r[b] / d2)
                gm += gab * mv[b]
                qym[d, a, b] = -gab * (length / escale)
                if order > 1:  # −∇∇(m·B) (m held fixed)
                    ma = am * sv[a] + rs * mv[a]
                    mb = am * sv[b] + rs * mv[b]
                    hab = 3.0 * cmu * inv5 * (sv[a] * mv[b] + mv[a] * sv[b] + ab * eye)
                    hab -= 15.0 * cmu * inv7 * ((ma + ab * r[a]) * r[b] + r[a] * mb)
                    hab -= 15.0 * cmu * inv7 * am * rs * eye
                    hab += 105.0 * cmu * inv9 * am * rs * r[a] * r[b]
                    qyy[d, a, b] = -hab * (length * length / escale)
            f[ip, a] += -gm * (length / escale)
            h[iv, a] += -bf[a] / escale
    return energy


@_leaf
def _mat3(a, b, out, ta, tb, scale):
    """``out += scale · op(a) op(b)`` for 3 × 3 ``a``, ``b`` (``op`` the transpose where ``ta``/``tb``)."""
    for i in range(3):
        for j in range(3):
            acc = 0.0
            for c in range(3):
                x = a[c, i] if ta else a[i, c]
                z = b[j, c] if tb else b[c, j]
                acc += x * z
            out[i, j] += scale * acc


@_leaf
def _skew(v, out):
    out[0, 0] = out[1, 1] = out[2, 2] = 0.0
    out[0, 1], out[0, 2], out[1, 2] = -v[2], v[1], -v[0]
    out[1, 0], out[2, 0], out[2, 1] = v[2], -v[1], v[0]


@_leaf
def _coupled_per_link(pl, dip, ws):
    """The dipoles' ``JᵀQJ`` terms of :meth:`morphnet.physics.chain.Chain.structured_hessian` per link:
    ``T0 = [y]×ᵀ Qyy [y]× + C + Cᵀ`` (``C = [y]×ᵀ Qym [m]×``), ``T1 = −[y]×ᵀ Qyy − [m]×ᵀ Qymᵀ``,
    ``U0 = −Qyy [y]× − Qym [m]×``, ``U1 = Qyy``; their distal sums are zeroed."""
    y, m, qyy, qym, cpl, run, tmp = ws[4], ws[6], ws[26], ws[27], ws[28], ws[29], ws[35]
    cpl[:] = 0.0
    run[:] = 0.0
    yx, mx, t, c = tmp[0], tmp[1], tmp[2], tmp[3]
    for d in range(dip.shape[0]):
        ip, iv = dip[d, 0], dip[d, 1]
        lk = pl[ip]
        _skew(y[ip], yx)
        _skew(m[iv], mx)
        t[:] = 0.0
        _mat3(qyy[d], yx, t, False, False, 1.0)  # Qyy [y]×
        _mat3(yx, t, cpl[lk, 0], True, False, 1.0)
        c[:] = 0.0
        _mat3(qym[d], mx, c, False, False, 1.0)  # Qym [m]×
        _mat3(yx, c, cpl[lk, 0], True, False, 1.0)
        _mat3(c, yx, cpl[lk, 0], True, False, 1.0)  # Cᵀ = [m]×ᵀ Qymᵀ [y]×
        _mat3(yx, qyy[d], cpl[lk, 1], True, False, -1.0)
        _mat3(mx, qym[d], cpl[lk, 1], True, True, -1.0)
        for a in range(3):
            for b in range(3):
                cpl[lk, 2, a, b] -= t[a, b] + c[a, b]
                cpl[lk, 3, a, b] += qyy[d, a, b]


@_leaf
def _coupled_joint(j, ws):
    """Joint ``j``'s share of the dipoles' terms: with the distal sums ``T0, T1, U0, U1`` and
    ``q = [q_j]×``, ``top = (T0 + T1 q) Z``, ``bottom = (U0 + U1 q) Z``: ``G_j = [Z; q Z]``,
    ``F_j = [W + top; bottom]`` and ``D_j += sym(Zᵀ top + (q Z)ᵀ bottom)``."""
    pts, ax, hd, hg, hf, cpl, run, tmp = ws[1], ws[2], ws[12], ws[13], ws[14], ws[28], ws[29], ws[35]
    z = ax[j - 1]
    for s in range(4):
        for a in range(3):
            for b in range(3):
                run[s, a, b] += cpl[j, s, a, b]
    qx, w, top, bottom = tmp[0], tmp[1], tmp[2], tmp[3]
    _skew(pts[j], qx)
    qz = hg[j - 1, 3:]
    fo = hf[j - 1]
    qz[:] = 0.0
    _mat3(qx, z, qz, False, False, 1.0)
    for half in range(2):
        for a in range(3):
            for b in range(3):
                w[a, b] = run[2 * half, a, b]
        _mat3(run[2 * half + 1], qx, w, False, False, 1.0)
        out = top if half == 0 else bottom
        out[:] = 0.0
        _mat3(w, z, out, False, False, 1.0)
    blk = hd[j - 1]
    w[:] = 0.0
    _mat3(z, top, w, True, False, 1.0)
    _mat3(qz, bottom, w, True, False, 1.0)
    for a in range(3):
        for b in range(3):
            blk[a, b] += 0.5 * (w[a, b] + w[b, a])
            fo[a, b] += top[a, b]
            fo[3 + a, b] = bottom[a, b]


@_leaf
def _finite(energy, nj, order, ws):
    if not math.isfinite(energy):
        return False
    grad, hd, hg, hf = ws[11], ws[12], ws[13], ws[14]
    acc = 0.0
    for i in range(3 * nj):
        acc += grad[i] * 0.0
    if order > 1:
        for j in range(nj):
            for b in range(3):
                for a in range(3):
                    acc += hd[j, a, b] * 0.0
                for a in range(hg.shape[1]):
                    acc += (hg[j, a, b] + hf[j, a, b]) * 0.0
    return acc == 0.0


@_leaf
def _solve_shifted(rhs, shift, k, ws, x, want):
    """``(H + shift K) x = rhs`` from the last evaluated Hessian by the elimination of
    :func:`morphnet.physics.hessian._semiseparable_sweep`; returns whether every pivot is positive
    definite. ``want`` False: the verdict only (``x`` untouched); a failed pivot ends the sweep."""
    if ws[13].shape[1] == 3:
        return _sweep3(rhs, shift, k, ws, x, want)
    return _sweep(rhs, shift, k, ws, x, want)


@_leaf
def _inverse3(s00, s10, s20, s11, s21, s22):
    """``(ok, S⁻¹)`` of a symmetric 3 × 3 through its Cholesky factor (the entries 00, 01, 02, 11, 12, 22)."""
    if not s00 > 0:
        return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    l00 = math.sqrt(s00)
    l10 = s10 / l00
    l20 = s20 / l00
    d1 = s11 - l10 * l10
    if not d1 > 0:
        return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    l11 = math.sqrt(d1)
    l21 = (s21 - l20 * l10) / l11
    d2 = s22 - l20 * l20 - l21 * l21
    if not d2 > 0:
        return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    l22 = math.sqrt(d2)
    i00, i11, i22 = 1.0 / l00, 1.0 / l11, 1.0 / l22
    i10 = -l10 * i00 * i11
    i21 = -l21 * i11 * i22
    i20 = -(l20 * i00 + l21 * i10) * i22
    return (
        True,
        i00 * i00 + i10 * i10 + i20 * i20,
        i10 * i11 + i20 * i21,
        i20 * i22,
        i11 * i11 + i21 * i21,
        i21 * i22,
        i22 * i22,
    )


@_leaf
def _sweep(rhs, shift, k, ws, x, want):
    """The elimination for generators of any rank ``r`` (the dipoles' ``r = 6``), in loops: the
    factorisation (:func:`_factor`), then, ``want``, the solve (:func:`_solve_factored`)."""
    if not _factor(shift, k, ws):
        return False
    if want:
        _solve_factored(rhs, ws, x)
    return True


@_leaf
def _factor(shift, k, ws):
    """The tip-to-base elimination of ``H + shift K`` (generators of any rank ``r``): per joint the pivot
    inverse (ws[37]), ``E_i`` (ws[36]) and ``Q_i`` (ws[21]); False at the first pivot that is not positive
    definite."""
    hd, hg, hf, qs, es, vs = ws[12], ws[13], ws[14], ws[21], ws[36], ws[37]
    mm, gtm, piv = ws[30], ws[32], ws[35][0]
    nj, nr = hg.shape[0], hg.shape[1]
    mm[:] = 0.0
    for i in range(nj - 1, -1, -1):
        g = hg[i]
        fo = hf[i]
        for d in range(3):
            for r in range(nr):
                acc = 0.0
                for a in range(nr):
                    acc += g[a, d] * mm[a, r]
                gtm[d, r] = acc
        for d in range(3):
            for d2 in range(3):
                acc = hd[i, d, d2]
                for r in range(nr):
                    acc += gtm[d, r] * g[r, d2]
                piv[d, d2] = acc
            piv[d, d] += shift * k[3 * i + d]
        ok, v00, v01, v02, v11, v12, v22 = _inverse3(
            piv[0, 0],
            0.5 * (piv[1, 0] + piv[0, 1]),
            0.5 * (piv[2, 0] + piv[0, 2]),
            piv[1, 1],
            0.5 * (piv[2, 1] + piv[1, 2]),
            piv[2, 2],
        )
        if not ok:
            return False
        v = vs[i]
        v[0], v[1], v[2], v[3], v[4], v[5] = v00, v01, v02, v11, v12, v22
        e = es[i]
        for d in range(3):
            for r in range(nr):
                e[d, r] = fo[r, d] + gtm[d, r]
        q = qs[i]
        for r in range(nr):
            q[0, r] = v00 * e[0, r] + v01 * e[1, r] + v02 * e[2, r]
            q[1, r] = v01 * e[0, r] + v11 * e[1, r] + v12 * e[2, r]
            q[2, r] = v02 * e[0, r] + v12 * e[1, r] + v22 * e[2, r]
        for r in range(nr):
            for r2 in range(nr):
                mm[r, r2] -= e[0, r] * q[0, r2] + e[1, r] * q[1, r2] + e[2, r] * q[2, r2]
    return True


@_leaf
def _solve_factored(rhs, ws, x):
    """``x = (H + shift K)⁻¹ rhs`` from the factors of the last :func:`_factor`: from the tip
    ``y_i = V_i (rhs_i − G_iᵀ c)``, ``c += E_iᵀ y_i``; then from the base ``x_i = y_i − Q_i π``,
    ``π += G_i x_i``."""
    hg, ys, qs, es, vs = ws[13], ws[20], ws[21], ws[36], ws[37]
    cc, pi = ws[31], ws[34]
    nj, nr = hg.shape[0], hg.shape[1]
    cc[:] = 0.0
    for i in range(nj - 1, -1, -1):
        g = hg[i]
        e = es[i]
        v = vs[i]
        z0 = rhs[3 * i]
        z1 = rhs[3 * i + 1]
        z2 = rhs[3 * i + 2]
        for a in range(nr):
            z0 -= g[a, 0] * cc[a]
            z1 -= g[a, 1] * cc[a]
            z2 -= g[a, 2] * cc[a]
        y0 = v[0] * z0 + v[1] * z1 + v[2] * z2
        y1 = v[1] * z0 + v[3] * z1 + v[4] * z2
        y2 = v[2] * z0 + v[4] * z1 + v[5] * z2
        ys[i, 0] = y0
        ys[i, 1] = y1
        ys[i, 2] = y2
        for r in range(nr):
            cc[r] += e[0, r] * y0 + e[1, r] * y1 + e[2, r] * y2
    pi[:] = 0.0
    for i in range(nj):
        q = qs[i]
        g = hg[i]
        for d in range(3):
            acc = ys[i, d]
            for a in range(nr):
                acc -= q[d, a] * pi[a]
            x[3 * i + d] = acc
        for a in range(nr):
            pi[a] += g[a, 0] * x[3 * i] + g[a, 1] * x[3 * i + 1] + g[a, 2] * x[3 * i + 2]


@_leaf
def _sweep3(rhs, shift, k, ws, x, want):
    """The elimination for ``r = 3`` (no dipoles), written out in scalars."""
    hd, hg, hf, ys, qs = ws[12], ws[13], ws[14], ws[20], ws[21]
    nj = hd.shape[0]
    m00 = m01 = m02 = m10 = m11 = m12 = m20 = m21 = m22 = 0.0
    c0 = c1 = c2 = 0.0
    for i in range(nj - 1, -1, -1):
        g = hg[i]
        fo = hf[i]
        dg = hd[i]
        q = qs[i]
        g00, g01, g02 = g[0, 0], g[0, 1], g[0, 2]
        g10, g11, g12 = g[1, 0], g[1, 1], g[1, 2]
        g20, g21, g22 = g[2, 0], g[2, 1], g[2, 2]
        t00 = g00 * m00 + g10 * m10 + g20 * m20
        t01 = g00 * m01 + g10 * m11 + g20 * m21
        t02 = g00 * m02 + g10 * m12 + g20 * m22
        t10 = g01 * m00 + g11 * m10 + g21 * m20
        t11 = g01 * m01 + g11 * m11 + g21 * m21
        t12 = g01 * m02 + g11 * m12 + g21 * m22
        t20 = g02 * m00 + g12 * m10 + g22 * m20
        t21 = g02 * m01 + g12 * m11 + g22 * m21
        t22 = g02 * m02 + g12 * m12 + g22 * m22
        p00 = dg[0, 0] + (t00 * g00 + t01 * g10 + t02 * g20) + shift * k[3 * i + 0]
        p01 = dg[0, 1] + (t00 * g01 + t01 * g11 + t02 * g21)
        p02 = dg[0, 2] + (t00 * g02 + t01 * g12 + t02 * g22)
        p10 = dg[1, 0] + (t10 * g00 + t11 * g10 + t12 * g20)
        p11 = dg[1, 1] + (t10 * g01 + t11 * g11 + t12 * g21) + shift * k[3 * i + 1]
        p12 = dg[1, 2] + (t10 * g02 + t11 * g12 + t12 * g22)
        p20 = dg[2, 0] + (t20 * g00 + t21 * g10 + t22 * g20)
        p21 = dg[2, 1] + (t20 * g01 + t21 * g11 + t22 * g21)
        p22 = dg[2, 2] + (t20 * g02 + t21 * g12 + t22 * g22) + shift * k[3 * i + 2]
        ok, v00, v01, v02, v11, v12, v22 = _inverse3(
            p00, 0.5 * (p10 + p01), 0.5 * (p20 + p02), p11, 0.5 * (p21 + p12), p22
        )
        if not ok:
            return False
        v10, v20, v21 = v01, v02, v12
        e00 = fo[0, 0] + t00
        e01 = fo[1, 0] + t01
        e02 = fo[2, 0] + t02
        e10 = fo[0, 1] + t10
        e11 = fo[1, 1] + t11
        e12 = fo[2, 1] + t12
        e20 = fo[0, 2] + t20
        e21 = fo[1, 2] + t21
        e22 = fo[2, 2] + t22
        q00 = v00 * e00 + v01 * e10 + v02 * e20
        q[0, 0] = q00
        q01 = v00 * e01 + v01 * e11 + v02 * e21
        q[0, 1] = q01
        q02 = v00 * e02 + v01 * e12 + v02 * e22
        q[0, 2] = q02
        q10 = v10 * e00 + v11 * e10 + v12 * e20
        q[1, 0] = q10
        q11 = v10 * e01 + v11 * e11 + v12 * e21
        q[1, 1] = q11
        q12 = v10 * e02 + v11 * e12 + v12 * e22
        q[1, 2] = q12
        q20 = v20 * e00 + v21 * e10 + v22 * e20
        q[2, 0] = q20
        q21 = v20 * e01 + v21 * e11 + v22 * e21
        q[2, 1] = q21
        q22 = v20 * e02 + v21 * e12 + v22 * e22
        q[2, 2] = q22
        m00 -= e00 * q00 + e10 * q10 + e20 * q20
        m01 -= e00 * q01 + e10 * q11 + e20 * q21
        m02 -= e00 * q02 + e10 * q12 + e20 * q22
        m10 -= e01 * q00 + e11 * q10 + e21 * q20
        m11 -= e01 * q01 + e11 * q11 + e21 * q21
        m12 -= e01 * q02 + e11 * q12 + e21 * q22
        m20 -= e02 * q00 + e12 * q10 + e22 * q20
        m21 -= e02 * q01 + e12 * q11 + e22 * q21
        m22 -= e02 * q02 + e12 * q12 + e22 * q22
        if want:
            z0 = rhs[3 * i + 0] - (g00 * c0 + g10 * c1 + g20 * c2)
            z1 = rhs[3 * i + 1] - (g01 * c0 + g11 * c1 + g21 * c2)
            z2 = rhs[3 * i + 2] - (g02 * c0 + g12 * c1 + g22 * c2)
            y0 = v00 * z0 + v01 * z1 + v02 * z2
            ys[i, 0] = y0
            y1 = v10 * z0 + v11 * z1 + v12 * z2
            ys[i, 1] = y1
            y2 = v20 * z0 + v21 * z1 + v22 * z2
            ys[i, 2] = y2
            c0 += e00 * y0 + e10 * y1 + e20 * y2
            c1 += e01 * y0 + e11 * y1 + e21 * y2
            c2 += e02 * y0 + e12 * y1 + e22 * y2
    if not want:
        return True
    p0 = p1 = p2 = 0.0
    for i in range(nj):
        q = qs[i]
        g = hg[i]
        x0 = ys[i, 0] - (q[0, 0] * p0 + q[0, 1] * p1 + q[0, 2] * p2)
        x[3 * i + 0] = x0
        x1 = ys[i, 1] - (q[1, 0] * p0 + q[1, 1] * p1 + q[1, 2] * p2)
        x[3 * i + 1] = x1
        x2 = ys[i, 2] - (q[2, 0] * p0 + q[2, 1] * p1 + q[2, 2] * p2)
        x[3 * i + 2] = x2
        p0 += g[0, 0] * x0 + g[0, 1] * x1 + g[0, 2] * x2
        p1 += g[1, 0] * x0 + g[1, 1] * x1 + g[1, 2] * x2
        p2 += g[2, 0] * x0 + g[2, 1] * x1 + g[2, 2] * x2
    return True


@_leaf
def _quadratic(v, ws):
    """``vᵀ H v`` of the last evaluated Hessian (its diagonal blocks include ``K``)."""
    hd, hg, hf = ws[12], ws[13], ws[14]
    nj = hd.shape[0]
    acc = ws[22]
    nr = acc.shape[0]
    for a in range(nr):
        acc[a] = 0.0
    out = 0.0
    own = 0.0
    for i in range(nj - 1, -1, -1):
        v0, v1, v2 = v[3 * i], v[3 * i + 1], v[3 * i + 2]
        for a in range(3):
            own += (hd[i, a, 0] * v0 + hd[i, a, 1] * v1 + hd[i, a, 2] * v2) * v[3 * i + a]
        g = hg[i]
        fo = hf[i]
        for r in range(nr):
            out += (g[r, 0] * v0 + g[r, 1] * v1 + g[r, 2] * v2) * acc[r]
        for r in range(nr):
            acc[r] += fo[r, 0] * v0 + fo[r, 1] * v1 + fo[r, 2] * v2
    return own + 2.0 * out


@_leaf
def _dense_hessian(ws, out):
    hd, hg, hf = ws[12], ws[13], ws[14]
    nj = hd.shape[0]
    for i in range(nj):
        for j in range(nj):
            for a in range(3):
                for b in range(3):
                    if i == j:
                        v = hd[i, a, b]
                    else:
                        lo, up, c, e = (i, j, a, b) if i < j else (j, i, b, a)
                        v = 0.0
                        for r in range(hg.shape[1]):
                            v += hg[lo, r, c] * hf[up, r, e]
                    out[3 * i + a, 3 * j + b] = v


@_leaf
def _scaled_min_eigenvalue(k, ws):
    """``λ_min(K^{-1/2} H K^{-1/2})`` of the last evaluated Hessian: the certified bracket of
    :meth:`morphnet.physics.hessian.SemiseparableHessian.scaled_min_eigenvalue` (pivot tests of
    ``H − λK``, shift-and-invert Rayleigh quotients, then bisection)."""
    hd = ws[12]
    nj = hd.shape[0]
    n = 3 * nj
    xv, yv, kx = ws[23], ws[24], ws[25]
    hi = math.inf
    for i in range(nj):
        for d in range(3):
            hi = min(hi, hd[i, d, d] / k[3 * i + d])
    width = 1.0
    lo = hi - width
    for _ in range(64):
        if _solve_shifted(kx, -lo, k, ws, yv, FALSE):
            break
        width = 4 * width
        lo = hi - width
    for i in range(n):
        xv[i] = 1.0 / math.sqrt(k[i])
    gamma = 0.5
    for _ in range(24):
        if hi - lo <= 1e-13 * max(abs(hi), 1.0):
            break
        for i in range(n):
            kx[i] = k[i] * xv[i]
        _solve_shifted(kx, -lo, k, ws, yv, TRUE)
        norm = 0.0
        for i in range(n):
            norm += k[i] * yv[i] * yv[i]
        norm = math.sqrt(norm)
        for i in range(n):
            yv[i] = yv[i] / norm
        rho = _quadratic(yv, ws)
        if math.isfinite(rho):
            hi = min(hi, rho)
            for i in range(n):
                xv[i] = yv[i]
        trial = hi - gamma * (hi - lo)
        if _solve_shifted(kx, -trial, k, ws, yv, FALSE):
            lo = trial
            gamma = max(gamma * 1e-3, 1e-9)
        else:
            hi = trial
            gamma = min(gamma * 30, 0.5)
    for _ in range(60):
        if hi - lo <= 1e-13 * max(abs(hi), 1.0):
            break
        mid = 0.5 * (lo + hi)
        if _solve_shifted(kx, -mid, k, ws, yv, FALSE):
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


@_leaf
def _negative_curvature_step(theta, mu, k, inv_sk, eps, ws, step):
    """The step of :func:`morphnet.physics.equilibrium._negative_curvature_step` for an indefinite sample
    (``step`` filled), and ``λ_min(Ĥ)``: the shifted Newton step ``−(H + σK)⁻¹ g`` by one structured solve,
    the lowest eigenvector by inverse iteration with ``H − μK``, ``μ`` just below ``λ_min``."""
    n = k.shape[0]
    grad = ws[11]
    rhs, vec, y = ws[18], ws[23], ws[24]
    l0 = _scaled_min_eigenvalue(k, ws)
    shift = max(mu, -l0 + max(0.1 * abs(l0), 1e-3))
    for i in range(n):
        rhs[i] = -grad[i]
    _solve_shifted(rhs, shift, k, ws, step, TRUE)
    delta = 1e-8 * max(1.0, abs(l0))
    for i in range(n):
        vec[i] = 1.0 + 0.01 * i
    rounds = 0
    while rounds < 4:
        for i in range(n):
            rhs[i] = vec[i] / inv_sk[i]
        if not _solve_shifted(rhs, -(l0 - delta), k, ws, y, TRUE):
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
    theta, ui, tol, max_iter, geo, ws, eps, max_step, stab_tol, rhs_mode, target, u_off, tangent, contract
):
    """Damped Newton from ``theta`` (updated in place) as :func:`morphnet.physics.equilibrium.newton` does
    for one sample. ``rhs_mode`` 0: no tangent, 1: elastic rhs ``K(θ − θ̄)/target``, 2: ``g(θ, u_off)/target``.
    ``contract``: also stop on the contraction estimate (see :func:`morphnet.physics.equilibrium.newton`).
    Returns ``(iterations, converged, failed)``; ``tangent`` gets ``H⁻¹ rhs`` at convergence."""
    k, rest = geo[1], geo[2]
    n = k.shape[0]
    nj = n // 3
    grad = ws[11]
    dth, trial, rhs, inv_sk = ws[15], ws[16], ws[17], ws[19]
    mu = 0.0
    it = 0
    last = 0.0  # the size of the last full Newton step (0: none)
    for _ in range(max_iter):
        energy = _evaluate(theta, ui, HESSIAN, geo, ws)
        if not _finite(energy, nj, 2, ws):
            return it, False, True
        it += 1
        for i in range(n):
            rhs[i] = -grad[i]
        pd = _solve_shifted(rhs, mu, k, ws, dth, TRUE)
        newton = pd and mu == 0.0
        big, gmax, slope = step_sweep(dth, grad, k)
        small_gradient = gmax <= 1e-3 * tol
        polish = newton and big <= tol
        done = polish or (pd and small_gradient)
        if not pd:
            lowest = _negative_curvature_step(theta, mu, k, inv_sk, eps, ws, dth)
            done = small_gradient and lowest > -stab_tol
            big = 0.0
            for i in range(n):
                big = max(big, abs(dth[i]))
        scale = min(max_step / max(big, 1e-300), 1.0)
        if scale != 1.0 or not pd:  # else the sweep above computed the slope of the step taken
            slope, big = clamp_step(dth, grad, scale)
        curvature = min(_quadratic(dth, ws), 0.0)
        noise = 1e3 * eps * (1.0 + abs(energy))
        alpha = 1.0
        accepted = newton and scale == 1.0 and (-slope <= noise or big <= 1e-2)
        if contract and accepted and not done and last > 0.0 and big <= 1e-2:
            rate = big / last  # the contraction of the last two full steps
            if rate < 1.0 and rate * big <= tol * (1.0 - rate):
                done = True
                polish = True
        if not accepted and not done:
            for _ls in range(30):
                for i in range(n):
                    trial[i] = theta[i] + alpha * dth[i]
                e_new = _evaluate(trial, ui, ENERGY, geo, ws)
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
                else:  # the Hessian of this iteration (order 1 keeps it), the gradient at u_off
                    _evaluate(theta, u_off, GRADIENT, geo, ws)
                    for i in range(n):
                        rhs[i] = grad[i] / target
                if not _solve_shifted(rhs, 0.0, k, ws, tangent, TRUE):
                    for i in range(n):
                        tangent[i] = 0.0
            return it, True, False
    return it, False, False


@_leaf
def _initial_tangent(theta, u0, u1, geo, ws, out):
    """``dθ/dλ = −H⁻¹ ∂g/∂λ`` at the start of a ramp stage (zero where ``H`` is not positive definite)."""
    k = geo[1]
    n = k.shape[0]
    rhs, g1 = ws[17], ws[18]
    _evaluate(theta, u1, GRADIENT, geo, ws)
    for i in range(n):
        g1[i] = ws[11][i]
    _evaluate(theta, u0, HESSIAN, geo, ws)
    for i in range(n):
        rhs[i] = ws[11][i] - g1[i]
    ok = _solve_shifted(rhs, 0.0, k, ws, out, TRUE)
    for i in range(n):
        if not math.isfinite(out[i]):
            ok = False
    if not ok:
        for i in range(n):
            out[i] = 0.0


@_rowwise(
    "ua", "ub", "uc", "level_act", "level_fix", "theta0", "theta_out", "iters_out", "status_out",
    "energy_out", "resid_out", "eig_out", "frames_out", "points_out",
)
@_jit
def _solve_batch(
    geo,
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
    nj = n // 3
    n_u = ua.shape[1]
    ws = _workspace(nj, geo[3].shape[0], geo[5].shape[0], geo[14].shape[0])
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
                        u1[a] = ua[b, a] + uc[b, a]
                else:
                    for a in range(n_u):
                        u0[a] = ua[b, a] + uc[b, a]
                        u1[a] = ua[b, a] + ub[b, a] + uc[b, a]
                _initial_tangent(theta, u0, u1, geo, ws, initial)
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
                    u_off[a] = ua[b, a] + uc[b, a]
                while lam < 1.0:
                    target = min(lam + dlam, 1.0)
                    for a in range(n_u):
                        if fixed_stage:
                            ui[a] = ua[b, a] + target * uc[b, a]
                        else:
                            ui[a] = ua[b, a] + target * ub[b, a] + uc[b, a]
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
            ui[a] = ua[b, a] + ub[b, a] + uc[b, a]
        if not converged:
            it, conv, fl = _newton(
                theta, ui, tol, max_iter, geo, ws, eps, max_step, stab_tol, NO_TANGENT, 1.0, u_off,
                new_tangent, FALSE,
            )  # fmt: skip
            iters += it
            converged = conv
            failed = fl
        energy = _evaluate(theta, ui, HESSIAN, geo, ws)
        finite = _finite(energy, nj, 2, ws)
        lmin = math.nan
        if finite:
            lmin = _scaled_min_eigenvalue(k, ws)
        status = status_code(theta, converged, failed, finite, lmin, stab_tol)
        r2 = 0.0
        for i in range(n):
            r2 += ws[11][i] * ws[11][i]
            theta_out[b, i] = theta[i]
        iters_out[b] = iters
        status_out[b] = status
        energy_out[b] = energy
        resid_out[b] = math.sqrt(r2)
        eig_out[b] = lmin
        frames_out[b] = ws[0]  # the final state's kinematics
        points_out[b] = ws[1]


# --------------------------------------------------------------------------------------------- python side
@dataclass
class SpatialResult:
    """Per-sample outputs of :func:`solve_fused` (numpy, float64): ``theta (B, 3N)``, ``iterations``,
    ``status``, non-dimensional ``energy``, ``residual`` and ``min_eigenvalue`` ``(B,)``, and the
    kinematics of the returned states: link ``frames (B, N + 1, 3, 3)`` and link end ``points
    (B, N + 2, 3)`` (units of L)."""

    theta: np.ndarray
    iterations: np.ndarray
    status: np.ndarray
    energy: np.ndarray
    residual: np.ndarray
    min_eigenvalue: np.ndarray
    frames: np.ndarray
    points: np.ndarray


def solve_fused(
    scene: Scene, u: torch.Tensor, theta0: torch.Tensor | None, opts: SolverOptions
) -> SpatialResult:
    """The solve of :func:`morphnet.physics.equilibrium.solve` for actuations ``u (B, n_u)`` (checked), in
    the spatial kernel (``supports(scene)`` must be None)."""
    assert opts.tol is not None
    geo = _model(scene)
    u64 = u.detach().to(device="cpu", dtype=torch.float64)
    b = u64.shape[0]
    # the ramps are linear: u_int(λ, f) = ua + λ ub + f uc, from one call on the three corners
    corner = torch.tensor([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]], dtype=torch.float64).repeat_interleave(b, 0)
    both = scene.internal_actuation(u64.repeat(3, 1), lam=corner[:, 0], fixed=corner[:, 1])
    ua = both[:b]
    ub, uc = both[b : 2 * b] - ua, both[2 * b :] - ua
    with np.errstate(all="ignore"):  # a degenerate load's level is inf or NaN, as in torch: most increments
        level_act = scene.intensity(u64.numpy())
        level_fix = scene.intensity(u64.numpy(), fixed=True) if scene.has_fixed_loads else np.zeros(b)
    nj = scene.n_joints
    n = 3 * nj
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
    out = SpatialResult(
        theta=np.empty((b, n)),
        iterations=np.empty(b, dtype=np.int64),
        status=np.empty(b, dtype=np.uint8),
        energy=np.empty(b),
        residual=np.empty(b),
        min_eigenvalue=np.empty(b),
        frames=np.empty((b, nj + 1, 3, 3)),
        points=np.empty((b, nj + 2, 3)),
    )
    _solve_batch(
        geo,
        np.ascontiguousarray(ua.numpy()),
        np.ascontiguousarray(ub.numpy()),
        np.ascontiguousarray(uc.numpy()),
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
        out.points,
    )
    return out


@_rowwise("theta", "ui", "energy", "grad", "hess")
@_jit
def _evaluate_batch(geo, theta, ui, energy, grad, hess):
    nj = geo[0].shape[0] - 1
    ws = _workspace(nj, geo[3].shape[0], geo[5].shape[0], geo[14].shape[0])
    for b in range(theta.shape[0]):
        energy[b] = _evaluate(theta[b], ui[b], HESSIAN, geo, ws)
        for i in range(3 * nj):
            grad[b, i] = ws[11][i]
        _dense_hessian(ws, hess[b])


def evaluate_fused(scene: Scene, theta: torch.Tensor, u_internal: torch.Tensor) -> tuple[np.ndarray, ...]:
    """The kernel's non-dimensional energy ``(B,)``, gradient ``(B, 3N)`` and dense Hessian ``(B, 3N, 3N)``
    at ``theta (B, N, 3)`` and internal actuation ``u_internal`` (the form the tests check against
    :meth:`Scene.evaluate`)."""
    geo = _model(scene)
    b, n = theta.shape[0], 3 * scene.n_joints
    th = np.ascontiguousarray(theta.detach().double().reshape(b, n).numpy())
    ui = np.ascontiguousarray(u_internal.detach().double().numpy())
    energy, grad, hess = np.empty(b), np.empty((b, n)), np.empty((b, n, n))
    _evaluate_batch(geo, th, ui, energy, grad, hess)
    return energy, grad, hess


# the kernels the spatial dynamics (morphnet.dynamics.fused_spatial) builds on: one source of the loads
model = _model
workspace = _workspace
evaluate_loads = _evaluate
dense_hessian = _dense_hessian
factor_structured = _factor
solve_factored = _solve_factored
