"""Continuum rods with loads inside the robot (conventions in :mod:`morphnet.references`).

1. :func:`point_magnets_planar` — **exact**: point magnets anywhere along a planar rod in a uniform field.
   A uniform field applies couples only, so the bending moment is piecewise constant and the centreline
   is a chain of circular arcs between the magnets. For tangent angles ``φ_j`` at the magnets the
   minimum of the elastic energy over each section is its arc, so the equilibria are the stationary
   points of the reduced energy

       E(φ) = Σ_k EI (φ_k − φ_{k−1})² / (2 h_k) − Σ_j m_j(φ_j)·B       (h_k: section lengths, φ_0 = 0)

   and their stability is that of its Hessian (the energy is convex in the arcs' interiors). The branch
   is followed quasi-statically from B = 0, the default branch rule of docs/physics.md §5.
2. :func:`kirchhoff_rod` — a spatial Kirchhoff rod (inextensible, unshearable, bending stiffness EI,
   torsion GJ) clamped at the base along +z, with point magnets in a uniform field, tendons and a dead tip
   force and couple, by shooting on the base wrench. Tendons are frictionless with constant tension and
   routed either parallel to the backbone at a body-frame offset ``r`` (Rucker & Webster 2011) or straight
   between holes on disks. The state carries the wrench ``(n, m)`` of all loads distal to ``s`` (moment
   about ``p(s)``); a parallel-routed tendon is internal to the rod-plus-tendon body, so it enters only the
   constitutive law, solved for the body curvature ``u`` at every ``s``:

       K u + Σ_i T_i r_i × w_i/|w_i| = Rᵀ m,      w_i = e₃ + u × r_i        (K = diag(EI, EI, GJ))

   (the stationarity of ``½uᵀKu + Σ T_i|w_i| − uᵀRᵀm``: the tendon path ``p + R r_i`` has length element
   ``|w_i| ds``). A disk-routed tendon pulls each disk hole toward its neighbours,
   ``F_k = T (û_k − û_{k−1})``; the distal neighbours are fixed-point iterated. Point loads make the
   distal wrench jump; the tip wrench closes the boundary value problem.

Pure numpy + scipy: nothing from the PRB code (``morphnet.physics.robot``, ``scene``, ``loads``) is used.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import integrate

from morphnet.references.tip_loads import dipole_field, dipole_force, finite_array, positive

__all__ = ["RodMagnet", "RodTendon", "arcs_position", "arcs_theta", "kirchhoff_rod", "point_magnets_planar"]


# ----------------------------------------------------------------------------------------------------------
# 1. point magnets in a uniform field, planar (exact)
# ----------------------------------------------------------------------------------------------------------
def _magnet_terms(
    phi: np.ndarray, mu: np.ndarray, field: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``m_j·B``, its first and second derivatives in ``φ_j`` for body moments ``mu (K, 2)`` = (x, tangent)
    rotated by ``φ`` (B, K) in fields ``field (B, 2)`` = (B_x, B_z): ``m = (μx c + μz s, μz c − μx s)``."""
    c, s = np.cos(phi), np.sin(phi)
    bx, bz = field[:, :1], field[:, 1:2]
    mx, mz = mu[:, 0], mu[:, 1]
    dot = bx * (mx * c + mz * s) + bz * (mz * c - mx * s)
    d1 = bx * (-mx * s + mz * c) + bz * (-mz * s - mx * c)
    return dot, d1, -dot


def point_magnets_planar(
    L: float,
    EI: float,
    s: Sequence[float],
    moments: Any,
    field: Any,
    steps: int = 64,
    tol: float = 1e-13,
) -> dict[str, Any]:
    """Equilibria of a planar rod with point magnets in uniform fields, reached by ramping each field from 0.

    Args:
        L, EI: length (m) and bending stiffness (N·m²).
        s: magnet arc lengths ``(K,)`` in ``(0, L]``, strictly increasing.
        moments: body-frame moments ``(K, 2)`` = (x, tangent) components, A·m² (or ``(K, 3)``: x, y, tangent,
            y ignored).
        field: uniform fields ``(B, 2)`` = (B_x, B_z) in T (or ``(2,)``).
        steps: quasi-static increments of the ramp; an increment whose Newton solve fails is halved.
        tol: convergence of the node angles (rad).

    Returns:
        ``node_s (K + 1,)`` (0 and the magnets, m), ``node_angle (B, K + 1)`` (tangent angles there; the rod
        beyond the last magnet is straight), ``theta_L``, ``x_L``, ``z_L`` ``(B,)`` (tip angle and position),
        ``min_eigenvalue (B,)`` of the reduced Hessian scaled by the section stiffnesses (> 0: stable) and
        ``converged (B,)``. :func:`arcs_theta` evaluates the tangent angle anywhere.
    """
    L = positive("L", L)
    EI = positive("EI", EI)
    node = np.asarray(s, dtype=float).reshape(-1)
    mu = finite_array("moments", moments)
    mu = mu.reshape(node.size, -1)
    mu = mu[:, [0, 2]] if mu.shape[1] == 3 else mu
    if mu.shape != (node.size, 2) or node.size == 0:
        raise ValueError(f"moments must have shape (K, 2) or (K, 3) for K = {node.size} magnets")
    if not (np.all(np.diff(node) > 0) and node[0] > 0 and node[-1] <= L * (1 + 1e-12)):
        raise ValueError("s must be strictly increasing inside (0, L]")
    b_full = finite_array("field", field).reshape(-1, 2)
    h = np.diff(np.r_[0.0, node])
    k = EI / h  # section stiffnesses (N·m/rad)
    n_b, n_k = b_full.shape[0], node.size

    def grad_hess(phi: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        d = np.diff(np.concatenate((np.zeros((phi.shape[0], 1)), phi), axis=1), axis=1)
        m = k * d  # section moments
        g = m - np.concatenate((m[:, 1:], np.zeros((phi.shape[0], 1))), axis=1)
        _, d1, d2 = _magnet_terms(phi, mu, b)
        g = g - d1
        hess = np.zeros((phi.shape[0], n_k, n_k))
        idx = np.arange(n_k)
        hess[:, idx, idx] = k + np.r_[k[1:], 0.0] - d2
        hess[:, idx[:-1], idx[1:]] = -k[1:]
        hess[:, idx[1:], idx[:-1]] = -k[1:]
        return g, hess

    def energy(phi: np.ndarray, b: np.ndarray) -> np.ndarray:
        d = np.diff(np.concatenate((np.zeros((phi.shape[0], 1)), phi), axis=1), axis=1)
        return 0.5 * (k * d * d).sum(-1) - _magnet_terms(phi, mu, b)[0].sum(-1)

    scale = 1.0 / np.sqrt(k)

    def minimise(phi: np.ndarray, b: np.ndarray, max_iter: int = 200) -> tuple[np.ndarray, np.ndarray]:
        """Damped Newton descent (eigen-shifted where the Hessian is indefinite): a minimiser, so past a
        fold it falls to the next stable equilibrium."""
        phi = phi.copy()
        done = np.zeros(phi.shape[0], dtype=bool)
        for _ in range(max_iter):
            act = np.flatnonzero(~done)
            if act.size == 0:
                break
            g, hess = grad_hess(phi[act], b[act])
            hs = hess * scale[:, None] * scale[None, :]
            lam, vec = np.linalg.eigh(hs)
            gs = g * scale
            shift = np.maximum(0.0, -lam[:, :1] + 1e-3)
            coef = np.einsum("bij,bi->bj", vec, gs) / (lam + shift)
            step = -np.einsum("bij,bj->bi", vec, coef)
            saddle = (lam[:, 0] < 0) & (np.abs(step).max(-1) < 1e-3)
            if saddle.any():  # leave a saddle along its lowest mode: downhill, or (symmetric) toward +x
                v = vec[saddle, :, 0]
                gv = coef[saddle, 0] * (lam[saddle, 0] + shift[saddle, 0])
                tie = np.where(v[:, -1] >= 0, 1.0, -1.0)
                sign = np.where(np.abs(gv) > 1e-12, -np.sign(gv), tie)
                step[saddle] += 0.1 * sign[:, None] * v
            step = step * scale
            step *= np.minimum(1.0, 0.5 / np.abs(step).max(-1, keepdims=True).clip(1e-300))
            e0 = energy(phi[act], b[act])
            alpha = np.ones(act.size)
            for _ls in range(40):
                trial = phi[act] + alpha[:, None] * step
                bad = energy(trial, b[act]) > e0 + 1e-14 * (1 + np.abs(e0))
                if not bad.any():
                    break
                alpha[bad] *= 0.5
            phi[act] += alpha[:, None] * step
            newton = (lam[:, 0] > 0) & (shift[:, 0] == 0)
            done[act[newton & (np.abs(alpha[:, None] * step).max(-1) < tol)]] = True
        return phi, done

    phi = np.zeros((n_b, n_k))
    converged = np.zeros(n_b, dtype=bool)
    lam_done = np.zeros(n_b)
    dlam = np.full(n_b, 1.0 / steps)
    while True:
        act = np.flatnonzero(lam_done < 1)
        if act.size == 0:
            break
        target = np.minimum(lam_done[act] + dlam[act], 1.0)
        new, ok = minimise(phi[act], b_full[act] * target[:, None])
        jump = np.abs(new - phi[act]).max(-1)
        # an increment that moves a node by more than 0.5 rad is retried smaller (a fold is crossed only
        # once the increment is below 1e-4 of the ramp)
        accept = ok & ((jump < 0.5) | (dlam[act] < 1e-4))
        phi[act[accept]] = new[accept]
        lam_done[act[accept]] = target[accept]
        converged[act[accept & (target >= 1)]] = True
        dlam[act[~accept]] *= 0.5
        give_up = act[~accept & (dlam[act] < 1e-6)]
        lam_done[give_up] = 1.0
    g, hess = grad_hess(phi, b_full)
    min_eig = np.linalg.eigvalsh(hess * scale[:, None] * scale[None, :])[:, 0]
    node_angle = np.concatenate((np.zeros((n_b, 1)), phi), axis=1)
    x_l, z_l = arcs_position(np.r_[0.0, node], node_angle, L)
    return {
        "node_s": np.r_[0.0, node],
        "node_angle": node_angle,
        "theta_L": node_angle[:, -1],
        "x_L": x_l,
        "z_L": z_l,
        "min_eigenvalue": min_eig,
        "converged": converged & (np.abs(g).max(-1) * scale.max() < 1e-8),
    }


def arcs_theta(node_s: np.ndarray, node_angle: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Tangent angle ``(B, n)`` at arc lengths ``s (n,)`` of chains of arcs (linear between the nodes,
    constant beyond the last one)."""
    return np.stack([np.interp(s, node_s, a) for a in np.atleast_2d(node_angle)])


def arcs_position(node_s: np.ndarray, node_angle: np.ndarray, s_end: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact position ``(x, z)`` ``(B,)`` at arc length ``s_end`` of chains of arcs."""
    a = np.atleast_2d(node_angle)
    edges = np.r_[node_s[node_s < s_end], s_end]
    ang = arcs_theta(node_s, a, edges)
    h = np.diff(edges)
    mid, half = (ang[:, 1:] + ang[:, :-1]) / 2, (ang[:, 1:] - ang[:, :-1]) / 2
    chord = h * np.sinc(half / np.pi)  # ∫ (sin φ, cos φ) ds over an arc = h sinc(Δ/2) (sin, cos)(mid)
    return (chord * np.sin(mid)).sum(-1), (chord * np.cos(mid)).sum(-1)


# ----------------------------------------------------------------------------------------------------------
# 2. spatial Kirchhoff rod with point magnets, tendons and tip loads (shooting)
# ----------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RodMagnet:
    """A point magnet at arc length ``s`` (m) with body-frame moment ``moment`` (x, y, tangent; A·m²)."""

    s: float
    moment: tuple[float, float, float]


@dataclass(frozen=True)
class RodTendon:
    """A frictionless tendon of tension ``tension`` (N) at body offset ``offset`` (m), angle ``psi`` (rad)
    from the body x axis, terminated at ``s_end`` (m). ``disks``: arc lengths (m) of the disks it runs through
    (straight between holes, from a hole in the base plate; ``s_end`` is the last disk) — None for routing
    parallel to the backbone."""

    tension: float
    offset: float
    psi: float
    s_end: float
    disks: tuple[float, ...] | None = None

    def radial(self) -> np.ndarray:
        return self.offset * np.array([math.cos(self.psi), math.sin(self.psi), 0.0])


def _skew(w: np.ndarray) -> np.ndarray:
    x, y, z = w
    return np.array(((0.0, -z, y), (z, 0.0, -x), (-y, x, 0.0)))


def _curvature(
    b: np.ndarray, k: np.ndarray, tension: np.ndarray, radial: np.ndarray, u0: np.ndarray | None = None
) -> np.ndarray:
    """Body curvature ``u`` with ``K u + Σ_i T_i r_i × w_i/|w_i| = b`` for tendons ``tension (n,)`` at
    ``radial (n, 3)``: Newton on a strictly convex problem, from ``u0`` (default ``K⁻¹ b``)."""
    u = b / k if u0 is None else u0
    if tension.size == 0:
        return b / k
    e3 = np.array([0.0, 0.0, 1.0])
    sk = np.stack([_skew(r) for r in radial])  # (n, 3, 3)
    for _ in range(50):
        w = e3 + np.cross(u, radial)
        nw = np.sqrt((w * w).sum(-1))
        wh = w / nw[:, None]
        res = k * u - b + (tension[:, None] * np.cross(radial, wh)).sum(0)
        proj = np.eye(3) - wh[:, :, None] * wh[:, None, :]
        jac = np.diag(k) + np.einsum("n,nji,njk,nkl->il", tension / nw, sk, proj, sk)
        du = np.linalg.solve(jac, res)
        u = u - du
        if np.abs(du).max() < 1e-15 * (1 + np.abs(u).max()):
            break
    return u


class _Shooting:
    """Non-dimensional shooting problem (lengths / L, forces / (EI/L²), moments / (EI/L))."""

    def __init__(
        self,
        L: float,
        EI: float,
        GJ: float,
        magnets: Sequence[RodMagnet],
        field: np.ndarray,
        tendons: Sequence[RodTendon],
        tip_force: np.ndarray,
        tip_moment: np.ndarray,
        rtol: float,
        source: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> None:
        self.k = np.array([1.0, 1.0, GJ / EI])
        self.length, self.ei, self.source = L, EI, source
        self.rtol = rtol
        self.magnets = [(m.s / L, np.asarray(m.moment, dtype=float) * L / EI) for m in magnets]  # × B: EI/L
        self.field = field
        self.tip_force = tip_force * L**2 / EI
        self.tip_moment = tip_moment * L / EI
        self.parallel = [
            (t.tension * L**2 / EI, t.radial() / L, t.s_end / L) for t in tendons if t.disks is None
        ]
        self.disk_tendons = []
        for t in tendons:
            if t.disks is not None:
                disks = sorted({*(d / L for d in t.disks if d < t.s_end), t.s_end / L})
                self.disk_tendons.append((t.tension * L**2 / EI, t.radial() / L, np.array(disks)))
        points = {1.0, *(s for s, _ in self.magnets), *(t[2] for t in self.parallel)}
        points.update(d for t in self.disk_tendons for d in t[2])
        self.breaks = np.array(sorted(p for p in points if 0 < p <= 1.0))
        # hole positions of the disk tendons (fixed-point iterate), straight rod to start with
        self.holes = [np.array([[*r[:2], d] for d in disks]) for _, r, disks in self.disk_tendons]
        self.lam = 1.0

    def _rhs(self, tension: np.ndarray, radial: np.ndarray) -> Any:
        k = self.k
        last: list[np.ndarray | None] = [None]  # warm start of the curvature solve

        def rhs(_s: float, y: np.ndarray) -> np.ndarray:
            rot = y[3:12].reshape(3, 3)
            n, t = y[12:15], rot[:, 2]
            u = _curvature(rot.T @ y[15:18], k, tension, radial, last[0])
            last[0] = u
            dy = np.zeros(18)
            dy[:3] = t
            dy[3:12] = (rot @ _skew(u)).reshape(-1)
            # m' = −t × n, written out (np.cross costs more than the rest of the function)
            dy[15:18] = (t[2] * n[1] - t[1] * n[2], t[0] * n[2] - t[2] * n[0], t[1] * n[0] - t[0] * n[1])
            return dy

        return rhs

    def _events(self, s: float, y: np.ndarray, holes_now: list[list[np.ndarray]]) -> None:
        """Jumps of the distal wrench at the point loads at ``s`` (in place), recording disk holes."""
        lam = self.lam
        p, rot = y[:3], y[3:12].reshape(3, 3)
        for s_j, mu in self.magnets:
            if abs(s_j - s) < 1e-14:
                y[15:18] -= np.cross(rot @ mu, lam * self.field)
                if self.source is not None:  # a point dipole: couple m × B(x) and force ∇(m·B) at x
                    pos, moment = self.source
                    r = p * self.length - pos
                    m_si = rot @ mu * self.ei / self.length
                    y[15:18] -= np.cross(rot @ mu, lam * dipole_field(r, moment))
                    y[12:15] -= lam * dipole_force(r, m_si, moment) * self.length**2 / self.ei
        for i, (t, r, disks) in enumerate(self.disk_tendons):
            hits = np.flatnonzero(np.abs(disks - s) < 1e-14)
            if hits.size == 0:
                continue
            j = int(hits[0])
            hole = p + rot @ r
            prev = holes_now[i][-1]
            force = -lam * t * _unit(hole - prev)
            if j + 1 < disks.size:
                force = force + lam * t * _unit(self.holes[i][j + 1] - hole)
            y[12:15] -= force
            y[15:18] -= np.cross(hole - p, force)
            holes_now[i].append(hole)

    def integrate(
        self, x: np.ndarray, s_eval: np.ndarray | None = None
    ) -> tuple[np.ndarray, list[np.ndarray], list[np.ndarray]]:
        """Tip residual ``(6,)`` for base wrench ``x = (n0, m0)``, the disk holes reached, and (with
        ``s_eval``) the states there."""
        y = np.zeros(18)
        y[3:12] = np.eye(3).reshape(-1)
        y[12:15], y[15:18] = x[:3], x[3:]
        holes_now = [[r.copy()] for _, r, _ in self.disk_tendons]  # base-plate holes
        samples: list[np.ndarray] = []
        a = 0.0
        for b in self.breaks:
            active = [(self.lam * t, r) for t, r, s_end in self.parallel if s_end > a + 1e-14]
            tension = np.array([t for t, _ in active])
            radial = np.array([r for _, r in active]).reshape(-1, 3)
            t_eval = None
            if s_eval is not None:  # the samples in (a, b] (and s = 0), then b itself for the next segment
                t_eval = np.r_[s_eval[((s_eval > a) | (a == 0)) & (s_eval < b)], b]
            sol = integrate.solve_ivp(
                self._rhs(tension, radial),
                (a, b),
                y,
                method="DOP853",
                rtol=self.rtol,
                atol=self.rtol * 1e-2,
                t_eval=t_eval,
            )
            if not sol.success:
                raise RuntimeError(sol.message)
            if s_eval is not None:
                samples.append(sol.y.T if np.any(np.abs(s_eval - b) < 1e-15) else sol.y.T[:-1])
            y = sol.y[:, -1].copy()
            self._events(b, y, holes_now)
            a = b
        res = np.r_[y[12:15] - self.lam * self.tip_force, y[15:18] - self.lam * self.tip_moment]
        return res, [np.array(h[1:]) for h in holes_now], samples

    def solve(self, x0: np.ndarray) -> tuple[np.ndarray, bool]:
        """Base wrench at the current load factor. With disk tendons the hole positions are unknowns too
        (each hole's force needs the next hole, further along the rod): one root-finding problem for
        ``(n0, m0, holes)`` whose residual is the tip wrench and the holes reached minus those assumed."""
        shapes = [h.shape for h in self.holes]

        def unpack(z: np.ndarray) -> np.ndarray:
            self.holes, start = [], 6
            for shape in shapes:
                size = int(np.prod(shape))
                self.holes.append(z[start : start + size].reshape(shape))
                start += size
            return z[:6]

        def fun(z: np.ndarray) -> np.ndarray:
            res, holes, _ = self.integrate(unpack(z))
            return np.concatenate(
                [res, *((h - g).reshape(-1) for h, g in zip(holes, self.holes, strict=True))]
            )

        z, ok = _damped_newton(fun, np.concatenate([x0, *(h.reshape(-1) for h in self.holes)]))
        return unpack(z), ok


def _damped_newton(
    fun: Any, x0: np.ndarray, tol: float = 1e-11, max_iter: int = 40, max_step: float = 0.5
) -> tuple[np.ndarray, bool]:
    """Newton on ``fun(x) = 0`` with a forward-difference Jacobian, steps clamped to ``max_step`` (largest
    component) and backtracking on ``|fun|``: the shooting residual is smooth but a long exploratory step
    (a strongly twisted trial rod) costs thousands of ODE steps."""
    x = np.array(x0, dtype=float)
    r = fun(x)
    for _ in range(max_iter):
        if np.abs(r).max() < tol:
            return x, True
        jac = np.empty((r.size, x.size))
        for i in range(x.size):
            h = 1e-7 * max(1.0, abs(x[i]))
            xp = x.copy()
            xp[i] += h
            jac[:, i] = (fun(xp) - r) / h
        dx = np.linalg.lstsq(jac, -r, rcond=None)[0]
        dx *= min(1.0, max_step / max(np.abs(dx).max(), 1e-300))
        norm, alpha = np.linalg.norm(r), 1.0
        while True:
            trial = x + alpha * dx
            r_trial = fun(trial)
            if np.linalg.norm(r_trial) < (1 - 1e-4 * alpha) * norm or alpha < 1e-3:
                break
            alpha *= 0.5
        x, r = trial, r_trial
    return x, bool(np.abs(r).max() < tol)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / math.sqrt(v @ v)


def _helix(u: np.ndarray, sigma: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``Exp(u σ)`` ``(n, 3, 3)`` and ``∫₀^σ Exp(u t) e₃ dt`` ``(n, 3)`` for constant body curvature ``u``."""
    w = np.linalg.norm(u)
    k = _skew(u)
    k2 = k @ k
    a = w * sigma
    if w < 1e-12:
        c1, c2, d1, d2 = sigma, sigma**2 / 2, sigma**2 / 2, sigma**3 / 6
    else:
        c1, c2 = np.sin(a) / w, (1 - np.cos(a)) / w**2
        d1, d2 = (1 - np.cos(a)) / w**2, (a - np.sin(a)) / w**3
    rot = np.eye(3) + c1[:, None, None] * k + c2[:, None, None] * k2
    disp = sigma[:, None] * np.array([0.0, 0.0, 1.0]) + d1[:, None] * k[:, 2] + d2[:, None] * k2[:, 2]
    return rot, disp


def _free_rod(problem: _Shooting, s_eval: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions and frames at ``s_eval`` of a rod bent only by parallel-routed tendons: the distal wrench
    vanishes, so each section between tendon terminations has the constant curvature ``u`` with
    ``K u + Σ T r × w/|w| = 0`` — a helix, in closed form."""
    p, rot = np.zeros(3), np.eye(3)
    points, frames = np.zeros((s_eval.size, 3)), np.zeros((s_eval.size, 3, 3))
    a = 0.0
    for b in problem.breaks:
        active = [(t, r) for t, r, s_end in problem.parallel if s_end > a + 1e-14]
        u = _curvature(
            np.zeros(3),
            problem.k,
            np.array([t for t, _ in active]),
            np.array([r for _, r in active]).reshape(-1, 3),
        )
        sel = ((s_eval > a) | (a == 0)) & (s_eval <= b)
        r_s, d_s = _helix(u, s_eval[sel] - a)
        points[sel], frames[sel] = p + d_s @ rot.T, rot @ r_s
        r_b, d_b = _helix(u, np.array([b - a]))
        p, rot, a = p + rot @ d_b[0], rot @ r_b[0], b
    return points, frames


def kirchhoff_rod(
    L: float,
    EI: float,
    GJ: float | None = None,
    *,
    magnets: Sequence[RodMagnet] = (),
    field: Any = (0.0, 0.0, 0.0),
    tendons: Sequence[RodTendon] = (),
    tip_force: Any = (0.0, 0.0, 0.0),
    tip_moment: Any = (0.0, 0.0, 0.0),
    source: tuple[Any, Any] | None = None,
    steps: int = 8,
    base_wrench: Any = None,
    n_samples: int = 401,
    rtol: float = 1e-11,
    method: str = "auto",
) -> dict[str, Any]:
    """Equilibrium of a clamped spatial Kirchhoff rod with loads inside it (see the module docstring).

    The loads are ramped from zero in ``steps`` increments (each shooting solve starts from the previous
    one's base wrench; a failed increment is halved), unless ``base_wrench`` (N, N·m, 6 numbers) seeds a
    single solve at the full load (to follow a branch known from elsewhere).

    Args:
        L, EI, GJ: length (m), bending and torsional stiffness (N·m²; ``GJ`` defaults to ``EI``).
        magnets: point magnets (:class:`RodMagnet`) in the uniform ``field`` (T, world frame) and, with
            ``source = (position, moment)`` (m, A·m²), in the field of an external point dipole (forces and
            couples); the ramp scales both fields.
        tendons: :class:`RodTendon` s.
        tip_force, tip_moment: dead tip loads (N, N·m, world frame).
        n_samples: points of the returned profile.
        rtol: relative tolerance of the ODE integration (DOP853).
        method: ``"shooting"``, or ``"auto"``: the closed form (helices) when parallel-routed tendons are the
            only loads.

    Returns:
        ``s (n,)`` m, ``p (n, 3)`` m, ``R (n, 3, 3)``, ``tangents (n, 3)``, ``tip (3,)`` m, ``base_wrench
        (6,)`` (N, N·m), ``residual`` (largest tip-wrench mismatch, in EI/L units) and ``converged``.
    """
    L = positive("L", L)
    EI = positive("EI", EI)
    GJ = EI if GJ is None else positive("GJ", GJ)
    for i, t in enumerate(tendons):
        if not (0 < t.s_end <= L * (1 + 1e-12)) or t.tension < 0 or t.offset <= 0:
            raise ValueError(f"tendons[{i}]: need 0 < s_end <= L, tension >= 0 and offset > 0")
    for i, mg in enumerate(magnets):
        if not 0 < mg.s <= L * (1 + 1e-12):
            raise ValueError(f"magnets[{i}].s must lie in (0, L]")
    problem = _Shooting(
        L,
        EI,
        GJ,
        magnets,
        finite_array("field", field, (3,)),
        tendons,
        finite_array("tip_force", tip_force, (3,)),
        finite_array("tip_moment", tip_moment, (3,)),
        rtol,
        None
        if source is None
        else (
            finite_array("source position", source[0], (3,)),
            finite_array("source moment", source[1], (3,)),
        ),
    )
    scale = np.r_[np.full(3, L**2 / EI), np.full(3, L / EI)]
    s_eval = np.linspace(0.0, 1.0, int(n_samples))
    if method not in ("auto", "shooting"):
        raise ValueError(f"method must be 'auto' or 'shooting', got {method!r}")
    free = not (magnets or problem.disk_tendons or np.any(tip_force) or np.any(tip_moment))
    if method == "auto" and free:
        points, frames = _free_rod(problem, s_eval)
        return {
            "s": s_eval * L,
            "p": points * L,
            "R": frames,
            "tangents": frames[:, :, 2],
            "tip": points[-1] * L,
            "base_wrench": np.zeros(6),
            "residual": 0.0,
            "converged": True,
        }
    if base_wrench is not None:
        problem.lam = 1.0
        x, ok = problem.solve(finite_array("base_wrench", base_wrench, (6,)) * scale)
    else:
        x, ok = np.zeros(6), True
        lam, dlam = 0.0, 1.0 / steps
        while lam < 1.0 and dlam > 1e-4:
            problem.lam = min(1.0, lam + dlam)
            saved = [h.copy() for h in problem.holes]
            x_new, ok = problem.solve(x)
            if ok:
                x, lam = x_new, problem.lam
            else:
                problem.holes = saved
                dlam *= 0.5
        ok = ok and lam >= 1.0
    res, _, samples = problem.integrate(x, s_eval)
    states = np.concatenate(samples)
    rot = states[:, 3:12].reshape(-1, 3, 3)
    return {
        "s": s_eval * L,
        "p": states[:, :3] * L,
        "R": rot,
        "tangents": rot[:, :, 2],
        "tip": states[-1, :3] * L,
        "base_wrench": x / scale,
        "residual": float(np.abs(res).max()),
        "converged": bool(ok and np.abs(res).max() < 1e-8),
    }
