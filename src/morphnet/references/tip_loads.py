"""Planar continuum references for loads at the tip (docs/physics.md §7; conventions:
:mod:`morphnet.references`).

1. Tip magnet in a uniform field: :func:`tip_magnet_tip_angles`, :func:`tip_magnet_is_stable`,
   :func:`tip_magnet_continuation_angle`, :func:`arc_tip_position`.
2. Large-deflection cantilever under a dead tip force (elastica, Bisshopp–Drucker):
   :func:`elastica_tip_force` (exact elliptic-integral solution and an independent shooting solution).
3. Buckling: :func:`euler_buckling_alpha`, :func:`prb_buckling_alpha`, :func:`hencky_layout`,
   :func:`uniform_layout`.
4. Tendon at constant offset: :func:`tendon_arc`.
5. Linear (small-deflection) cantilever: :func:`cantilever_small_deflection`.
6. Point-dipole field, gradient and force: :func:`dipole_field`, :func:`dipole_field_gradient`,
   :func:`dipole_force` (constant :data:`MU0`).
7. Continuum cantilever with a tip magnet in the field of an external permanent magnet (EPM):
   :func:`kirchhoff_epm_planar` (``scipy.integrate.solve_bvp`` with continuation in the EPM moment,
   snap-through handling, a stability check, and an independent (multiple-)shooting polish).
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np
from scipy import integrate, linalg, optimize, special

__all__ = [
    "MU0",
    "SmallDeflection",
    "arc_tip_position",
    "cantilever_small_deflection",
    "dipole_field",
    "dipole_field_gradient",
    "dipole_force",
    "elastica_tip_force",
    "euler_buckling_alpha",
    "finite_array",
    "hencky_layout",
    "kirchhoff_epm_planar",
    "positive",
    "prb_buckling_alpha",
    "tendon_arc",
    "tip_magnet_continuation_angle",
    "tip_magnet_is_stable",
    "tip_magnet_tip_angles",
    "uniform_layout",
]

#: Vacuum permeability in T·m/A, the exact pre-2019 value 4π·10⁻⁷ (used by every dipole formula here).
MU0: float = 4.0e-7 * math.pi


# ----------------------------------------------------------------------------------------------------------
# argument validation helpers
# ----------------------------------------------------------------------------------------------------------
def _finite(name: str, value: Any) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a finite real number, got {value!r}") from exc
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return v


def positive(name: str, value: Any) -> float:
    v = _finite(name, value)
    if v <= 0.0:
        raise ValueError(f"{name} must be positive, got {value!r}")
    return v


def _nonnegative(name: str, value: Any) -> float:
    v = _finite(name, value)
    if v < 0.0:
        raise ValueError(f"{name} must be non-negative, got {value!r}")
    return v


def finite_array(name: str, value: Any, shape: tuple[int, ...] | None = None) -> np.ndarray:
    a = np.asarray(value, dtype=float)
    if shape is not None and a.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite")
    return a


# ----------------------------------------------------------------------------------------------------------
# 1. tip magnet in a uniform field (docs/physics.md §7.1)
# ----------------------------------------------------------------------------------------------------------
def _tip_magnet_residual(theta: float, beta: float, phi: float) -> float:
    return theta - beta * math.sin(phi - theta)


def tip_magnet_tip_angles(beta: float, phi: float) -> np.ndarray:
    """All equilibrium tip angles of a cantilever with an axial tip magnet in a uniform field.

    A rod of length ``L`` and stiffness ``EI`` carries at its tip a point magnet whose moment ``m`` is along
    the tip tangent; the uniform field ``B`` makes the angle ``phi`` (rad) with the undeformed tangent +z,
    measured toward +x, i.e. ``B = |B| (sin phi, 0, cos phi)``.  The only load is the tip couple
    ``tau_y = (m x B)_y = m |B| sin(phi - theta_L)``, so the internal moment is constant, the shape is a
    circular arc of total turning ``theta_L`` and the equilibrium condition (stationarity of the
    dimensionless energy ``u = theta²/2 - beta cos(phi - theta)``) is::

        f(theta) = theta - beta * sin(phi - theta) = 0,       beta = m |B| L / EI   (dimensionless)

    Every root satisfies ``|theta| <= |beta|``.  The roots are found exactly-bracketed: the critical points of
    ``f`` (where ``f' = 1 + beta cos(phi - theta) = 0``) are known in closed form, ``f`` is strictly monotone
    between consecutive critical points, so each such interval holds at most one simple root, which is found
    with ``brentq`` (``xtol = 1e-15``).  A critical point at which ``|f| <= 1e-12 (1 + |beta|)`` is a double
    root (fold) and is reported once, unless a simple root was already found within ``1e-6`` of it.

    Parameters
    ----------
    beta : float
        ``m |B| L / EI`` (dimensionless, any finite sign; negative ``beta`` is equivalent to ``phi + pi``).
    phi : float
        Field angle from +z toward +x (rad).

    Returns
    -------
    numpy.ndarray
        Sorted 1-D array of all tip angles ``theta_L`` (rad).  ``beta = 0`` gives ``[0.0]``.
    """
    beta = _finite("beta", beta)
    phi = _finite("phi", phi)
    if beta == 0.0:
        return np.zeros(1)
    ab = abs(beta)
    lo, hi = -ab - 1.0, ab + 1.0  # f(lo) <= -1 < 0 < 1 <= f(hi)
    crit: list[float] = []
    if ab >= 1.0:
        a = math.acos(max(-1.0, min(1.0, -1.0 / beta)))
        for sgn in (1.0, -1.0):
            base = phi - sgn * a  # theta = phi -/+ a - 2 pi k
            kmin = math.floor((base - hi) / (2 * math.pi)) - 1
            kmax = math.ceil((base - lo) / (2 * math.pi)) + 1
            for k in range(kmin, kmax + 1):
                t = base - 2 * math.pi * k
                if lo < t < hi:
                    crit.append(t)
    nodes = np.unique(np.concatenate([[lo, hi], np.asarray(crit, dtype=float)]))
    fvals = np.array([_tip_magnet_residual(t, beta, phi) for t in nodes])
    roots: list[float] = []
    for i in range(len(nodes) - 1):
        a_, b_ = nodes[i], nodes[i + 1]
        fa, fb = fvals[i], fvals[i + 1]
        if fa == 0.0:
            roots.append(float(a_))
        elif fa * fb < 0.0:
            r = optimize.brentq(
                _tip_magnet_residual, a_, b_, args=(beta, phi), xtol=1e-15, rtol=1e-15, maxiter=200
            )
            roots.append(float(r))
    tol = 1e-12 * (1.0 + ab)
    for t, ft in zip(nodes[1:-1], fvals[1:-1], strict=True):
        if abs(ft) <= tol and not any(abs(r - t) < 1e-6 for r in roots):
            roots.append(float(t))
    roots.sort()
    out: list[float] = []
    for r in roots:
        if not out or abs(r - out[-1]) > 1e-12 * (1.0 + abs(r)):
            out.append(r)
    return np.asarray(out, dtype=float)


def tip_magnet_is_stable(theta_L: float, beta: float, phi: float) -> bool:
    """Stability of a tip-magnet equilibrium (see :func:`tip_magnet_tip_angles`).

    The second variation of the continuum energy, minimised over perturbations with a given tip rotation,
    reduces to ``d²u/dtheta² = 1 + beta cos(phi - theta_L)``; the equilibrium is (strictly) stable iff this
    is ``> 0``.  Returns a Python ``bool``.  ``theta_L`` and ``phi`` in rad, ``beta`` dimensionless.
    """
    theta_L = _finite("theta_L", theta_L)
    beta = _finite("beta", beta)
    phi = _finite("phi", phi)
    return bool(1.0 + beta * math.cos(phi - theta_L) > 0.0)


def tip_magnet_continuation_angle(beta: float, phi: float, n: int = 1000) -> float:
    """Tip angle reached by ramping the field quasi-statically from zero (docs/physics.md §5 default branch).

    ``beta`` is ramped linearly ``beta_k = beta k / n``, ``k = 1..n`` at fixed ``phi``, starting from the
    straight rest state ``theta = 0``.  At every step all equilibria are computed with
    :func:`tip_magnet_tip_angles` and the **stable** one nearest to the previous angle is taken; this follows
    the branch continuously while it exists and, if it ends at a fold, jumps to the remaining stable root
    nearest to the last angle (snap-through).  Tie-break: if two stable roots are equidistant to within
    ``1e-9`` rad (the symmetric pitchfork of an exactly anti-parallel field, ``phi = pi``, ``|beta| > 1``)
    the larger angle, i.e. bending toward +x, is chosen (this is the limit ``phi -> pi⁻``).  If no stable
    root exists at a step (only possible exactly at a degenerate point) the nearest root is kept.

    For ``phi`` in ``(0, pi)`` the branch from rest has no folds and is the unique root in ``(0, phi)``.

    Parameters
    ----------
    beta : float
        Final ``m |B| L / EI`` (dimensionless).
    phi : float
        Field angle from +z toward +x (rad).
    n : int
        Number of ramp steps (default 1000).

    Returns
    -------
    float
        Tip angle ``theta_L`` (rad).
    """
    beta = _finite("beta", beta)
    phi = _finite("phi", phi)
    if int(n) != n or n < 1:
        raise ValueError(f"n must be a positive integer, got {n!r}")
    n = int(n)
    theta = 0.0
    for k in range(1, n + 1):
        b = beta * k / n
        roots = tip_magnet_tip_angles(b, phi)
        stable = np.array([r for r in roots if 1.0 + b * math.cos(phi - r) > 0.0])
        cand = stable if stable.size else roots
        d = np.abs(cand - theta)
        near = cand[d <= d.min() + 1e-9]
        theta = float(near.max())
    return theta


def arc_tip_position(theta_L: Any, L: float) -> tuple[Any, Any]:
    """Tip position of a circular arc of length ``L`` (m) and total turning ``theta_L`` (rad).

    ``x = L (1 - cos theta_L) / theta_L``, ``z = L sin theta_L / theta_L`` (transverse, axial), evaluated as
    ``x = L (theta_L/2) sinc²(theta_L/2)``, ``z = L sinc(theta_L)`` (``sinc u = sin u / u``), which is exact
    and smooth through ``theta_L = 0`` (straight rod: ``(0, L)``).  Vectorised over ``theta_L``; returns
    ``(x, z)`` in m (floats for scalar input).
    """
    L = positive("L", L)
    th = np.asarray(theta_L, dtype=float)
    if not np.all(np.isfinite(th)):
        raise ValueError("theta_L must be finite")
    x = L * 0.5 * th * np.sinc(th / (2.0 * np.pi)) ** 2
    z = L * np.sinc(th / np.pi)
    if th.ndim == 0:
        return float(x), float(z)
    return x, z


# ----------------------------------------------------------------------------------------------------------
# 2. elastica: cantilever with a dead tip force (docs/physics.md §7.2)
# ----------------------------------------------------------------------------------------------------------
def _reduce_force_angle(psi: float) -> tuple[float, float]:
    """Map psi to (psi_r, sign) with psi_r in [0, pi]; sign = -1 means the mirror image x -> -x."""
    s, c = math.sin(psi), math.cos(psi)
    if abs(s) <= 1e-12:
        return (0.0 if c > 0 else math.pi), 1.0
    p = math.atan2(s, c)  # (-pi, pi]
    return (p, 1.0) if p > 0 else (-p, -1.0)


def _elastica_straight(n_samples: int, psi_r: float, method: str) -> dict[str, Any]:
    s = np.linspace(0.0, 1.0, n_samples)
    return {
        "theta_L": 0.0,
        "x_L": 0.0,
        "z_L": 1.0,
        "kappa0": 0.0,
        "s": s,
        "theta": np.zeros_like(s),
        "x": np.zeros_like(s),
        "z": s.copy(),
        "method": method,
        "psi_reduced": psi_r,
        "straight": True,
    }


def _elastica_elliptic(alpha: float, psi: float, s: np.ndarray) -> dict[str, Any] | None:
    """Primary elastica for psi in (0, pi]; returns None if only the straight solution exists."""
    sa = math.sqrt(alpha)
    c_half = 0.0 if psi == math.pi else math.cos(psi / 2.0)  # k >= cos(psi/2): sin(phi0) <= 1

    def parts(chi_L: float) -> tuple[float, float, float]:
        k = math.cos(chi_L / 2.0)
        m = k * k
        p = math.sin(chi_L / 2.0) ** 2  # 1 - m, computed without cancellation
        phi0 = math.asin(min(1.0, c_half / k))
        return k, m, special.ellipkm1(p) - special.ellipkinc(phi0, m)

    def g(chi_L: float) -> float:
        return parts(chi_L)[2] - sa

    # chi_L = psi - theta_L in (0, psi): g -> +inf as chi_L -> 0, g(psi) = -sqrt(alpha) (psi < pi) or
    # K(0) - sqrt(alpha) = pi/2 - sqrt(alpha) (psi = pi: buckling iff alpha > pi^2/4).
    hi = psi
    if g(hi) >= 0.0:
        return None
    lo = psi
    while g(lo) <= 0.0:
        lo *= 0.5
        if lo < 1e-300:
            raise RuntimeError("elastica: failed to bracket the elliptic modulus (alpha too large)")
    chi_L = optimize.brentq(g, lo, hi, xtol=1e-300, rtol=1e-15, maxiter=500)
    k, m, _ = parts(chi_L)
    phi0 = math.asin(min(1.0, c_half / k))
    F0 = special.ellipkinc(phi0, m)
    E0 = special.ellipeinc(phi0, m)
    u = sa * s + F0
    sn, cn, dn, ph = special.ellipj(u, m)
    eta = 2.0 * np.arctan2(k * sn, dn)  # sin(eta/2) = k sn, cos(eta/2) = dn
    theta = eta - math.pi + psi
    a_F = s - (2.0 / sa) * (special.ellipeinc(ph, m) - E0)  # displacement along the force direction
    a_n = (2.0 * k / sa) * (math.cos(phi0) - cn)  # displacement along e_n = (-cos psi, sin psi)
    x = a_F * math.sin(psi) - a_n * math.cos(psi)
    z = a_F * math.cos(psi) + a_n * math.sin(psi)
    # tip values from the closed forms (exact at s = 1)
    EL = special.ellipe(m)
    aF_L = 1.0 - (2.0 / sa) * (EL - E0)
    an_L = (2.0 * k / sa) * math.cos(phi0)
    return {
        "theta_L": psi - chi_L,
        "x_L": aF_L * math.sin(psi) - an_L * math.cos(psi),
        "z_L": aF_L * math.cos(psi) + an_L * math.sin(psi),
        "kappa0": 2.0 * sa * k * math.cos(phi0),
        "s": s,
        "theta": theta,
        "x": x,
        "z": z,
        "k": k,
    }


def _elastica_ivp(
    alpha: float,
    psi: float,
    kappa0: float,
    s_eval: np.ndarray | None = None,
    stop_at_turning_point: bool = False,
):
    # sin(psi - th) = sin psi cos th - cos psi sin th, with exact (0, -1) for axial compression psi = pi
    sp, cp = (0.0, -1.0) if psi == math.pi else (math.sin(psi), math.cos(psi))

    def rhs(_s, y):
        th, w, _x, _z = y
        return [w, -alpha * (sp * math.cos(th) - cp * math.sin(th)), math.sin(th), math.cos(th)]

    def turning_point(_s, y):
        return y[1]

    turning_point.terminal = True  # type: ignore[attr-defined]
    turning_point.direction = -1  # type: ignore[attr-defined]
    events = turning_point if stop_at_turning_point else None
    return integrate.solve_ivp(
        rhs,
        (0.0, 1.0),
        [0.0, kappa0, 0.0, 0.0],
        method="DOP853",
        rtol=1e-12,
        atol=1e-14,
        t_eval=s_eval,
        events=events,
    )


def _elastica_shooting(alpha: float, psi: float, s: np.ndarray) -> dict[str, Any] | None:
    """Shooting on the initial curvature kappa0 = theta'(0) L with residual theta'(1) = 0."""
    # First integral: kappa0^2 = 2 alpha (cos chi_L - cos psi) with chi_L = psi - theta_L in (0, psi) on the
    # primary (monotone) branch, so kappa0 in (0, kmax).  Residual rho: theta'(1) if theta' > 0 on [0, 1]
    # (the rod has not reached its turning point), else s* - 1 < 0 with s* the first turning point.  rho is
    # continuous, > 0 for kappa0 -> kmax and < 0 for kappa0 -> 0 (psi < pi), and its root is the primary
    # solution (s* = 1); solutions with interior turning points (higher modes) are excluded by construction.
    kmax = math.sqrt(2.0 * alpha * (1.0 - math.cos(psi)))

    def kap(q: float) -> float:  # q = chi_L / psi in (0, 1];  cos chi - cos psi without cancellation
        d = 2.0 * math.sin(0.5 * psi * (1.0 + q)) * math.sin(0.5 * psi * (1.0 - q))
        return math.sqrt(max(0.0, 2.0 * alpha * d))

    def rho(q: float) -> float:
        sol = _elastica_ivp(alpha, psi, kap(q), stop_at_turning_point=True)
        if sol.t_events[0].size:
            return float(sol.t_events[0][0]) - 1.0
        return float(sol.y[1, -1])

    # q_max = 1 - 1e-10: kappa0 tiny.  For psi < pi the rod turns back at once (rho ~ -1).  For psi = pi this
    # is the linear range, theta ~ sin(sqrt(alpha) s): rho > 0 iff sqrt(alpha) < pi/2 (no buckled branch).
    q_min, q_max = 1e-12, 1.0 - 1e-10
    r_lo, r_hi = rho(q_min), rho(q_max)
    if r_hi > 0.0 and psi >= math.pi:
        return None  # axial compression below the buckling load: only the straight state
    if not (r_lo > 0.0 > r_hi):
        raise RuntimeError(f"elastica shooting: no bracket found (alpha={alpha}, psi={psi}, kmax={kmax})")
    q_root = optimize.brentq(rho, q_min, q_max, xtol=1e-16, rtol=1e-15, maxiter=500)
    k0 = kap(q_root)
    sol_tip = _elastica_ivp(alpha, psi, k0)
    sol = _elastica_ivp(alpha, psi, k0, s_eval=s)
    return {
        "theta_L": float(sol_tip.y[0, -1]),
        "x_L": float(sol_tip.y[2, -1]),
        "z_L": float(sol_tip.y[3, -1]),
        "kappa0": k0,
        "s": s,
        "theta": sol.y[0],
        "x": sol.y[2],
        "z": sol.y[3],
        "residual": float(sol_tip.y[1, -1]),
    }


def elastica_tip_force(
    alpha: float,
    psi: float = math.pi / 2,
    *,
    branch: str = "primary",
    method: str = "elliptic",
    n_samples: int = 101,
) -> dict[str, Any]:
    """Large-deflection Kirchhoff cantilever under a dead (fixed-direction) tip force.

    The force ``F = |F| (sin psi, 0, cos psi)`` acts at the tip; ``psi`` (rad) is measured from +z toward +x
    (``psi = pi/2``: perpendicular load, the Bisshopp–Drucker problem; ``psi = pi``: axial compression,
    Euler's elastica; ``psi = 0``: tension).  With ``ŝ = s/L`` and ``alpha = |F| L²/EI`` the moment balance
    ``EI theta'(s) = [(p(L) - p(s)) x F]_y`` differentiates to the pendulum equation::

        theta''(ŝ) = -alpha sin(psi - theta),     theta(0) = 0,   theta'(1) = 0,
        x'(ŝ) = sin theta,   z'(ŝ) = cos theta,   x(0) = z(0) = 0.

    Methods (both return the same branch; tests require agreement to 1e-8):

    ``"elliptic"``
        Exact solution.  With ``chi = psi - theta`` (angle from the tangent to the force) and
        ``eta = pi - chi`` the problem is the pendulum ``eta'' = -alpha sin eta`` with turning point at the
        tip.  Put ``k = cos(chi_L/2)``, ``sin(eta/2) = k sin(phi)``, ``sin(phi0) = cos(psi/2)/k``; then::

            sqrt(alpha) = K(k) - F(phi0, k)                                  (solved for chi_L by brentq)
            a_F = 1 - (2/sqrt(alpha)) [E(k) - E(phi0, k)]                    (tip offset along F)
            a_n = 2 k cos(phi0) / sqrt(alpha) = kappa0 / alpha               (along (-cos psi, sin psi))
            theta(ŝ) = eta - pi + psi,  sin(eta/2) = k sn(u | k²),  cos(eta/2) = dn(u | k²),
                                         u = sqrt(alpha) ŝ + F(phi0, k)

        (``F, E``: incomplete elliptic integrals of the first/second kind, ``K, E``: complete, modulus ``k``;
        scipy's parameter is ``m = k²``).  For ``psi = pi/2`` this is Bisshopp & Drucker (1945):
        ``k² = (1 + sin theta_L)/2``, ``z_L/L = sqrt(2 sin theta_L / alpha)``,
        ``x_L/L = 1 - (2/sqrt(alpha)) [E(k) - E(phi0, k)]``, ``sin phi0 = 1/(k sqrt 2)``.  For ``psi = pi``:
        ``sqrt(alpha) = K(k)``, ``k = sin(theta_L/2)``, ``x_L/L = 2k/K``, ``z_L/L = 2E/K - 1``.
        The elliptic method covers every ``psi`` (not only the perpendicular load).

    ``"shooting"``
        Independent numerical solution: ``solve_ivp`` (DOP853, rtol 1e-12) from the clamp with initial
        curvature ``kappa0 = theta'(0) L`` and ``brentq`` on the residual ``theta'(1) = 0``.  The search range
        ``0 < kappa0 < sqrt(2 alpha (1 - cos psi))`` comes from the first integral; ``kappa0`` is searched
        through the monotone reparametrisation ``kappa0² = 2 alpha (cos(q psi) - cos psi)``,
        ``q in [1e-12, 1 - 1e-10]``, with the residual replaced by ``s* - 1`` when the tangent turns back at
        ``s* < 1`` (this brackets exactly the primary root, the one without a turning point inside the
        rod).  The tip values are those of the integrated IVP.  It agrees with the elliptic
        solution to ~1e-10 up to ``alpha ~ 200`` (1e-7 at 500; for larger ``alpha`` the shooting problem is
        too ill-conditioned — use the elliptic method).

    Branch
    ------
    ``branch="primary"`` (default): the monotone solution with ``theta_L`` between 0 and ``psi`` (reduced to
    ``(-pi, pi]``), which is the stable branch reached by ramping the load quasi-statically from zero.  For
    an exactly axial compressive load (``|sin psi| <= 1e-12``) it is the straight rod for
    ``alpha <= pi²/4`` and, above the buckling load, the buckled shape bending toward **+x** (tie-break,
    the limit ``psi -> pi⁻``).  ``branch="straight"`` returns the trivial solution, which exists only for
    axial loads (``sin psi = 0``) or ``alpha = 0`` (it is unstable for compression above ``pi²/4``).
    For ``psi`` outside ``[0, pi]`` the mirror image (``x -> -x``, ``theta -> -theta``) is returned.

    Parameters
    ----------
    alpha : float
        ``|F| L² / EI`` (dimensionless, >= 0).
    psi : float
        Force direction from +z toward +x (rad).
    branch, method : str
        See above.
    n_samples : int
        Number of uniformly spaced samples of the profile in ``ŝ in [0, 1]`` (>= 2).

    Returns
    -------
    dict
        ``theta_L`` (rad), ``x_L``, ``z_L`` (tip position divided by ``L``), ``kappa0`` (``theta'(0) L``,
        equal to the base moment divided by ``EI/L``), ``s`` (``ŝ`` samples), ``theta``, ``x``, ``z``
        (profile, positions divided by ``L``), ``method``, ``psi_reduced`` and ``straight`` (bool); the
        elliptic method adds ``k`` (modulus), the shooting method ``residual`` (``theta'(1)``).
    """
    alpha = _nonnegative("alpha", alpha)
    psi = _finite("psi", psi)
    if method not in ("elliptic", "shooting"):
        raise ValueError(f"method must be 'elliptic' or 'shooting', got {method!r}")
    if branch not in ("primary", "straight"):
        raise ValueError(f"branch must be 'primary' or 'straight', got {branch!r}")
    if int(n_samples) != n_samples or n_samples < 2:
        raise ValueError(f"n_samples must be an integer >= 2, got {n_samples!r}")
    psi_r, sign = _reduce_force_angle(psi)
    axial = psi_r in (0.0, math.pi)
    if branch == "straight":
        if not (axial or alpha == 0.0):
            raise ValueError("branch='straight' exists only for axial loads (sin psi = 0) or alpha = 0")
        return _elastica_straight(int(n_samples), psi_r, method)
    if alpha == 0.0 or psi_r == 0.0:
        return _elastica_straight(int(n_samples), psi_r, method)
    s = np.linspace(0.0, 1.0, int(n_samples))
    res = _elastica_elliptic(alpha, psi_r, s) if method == "elliptic" else _elastica_shooting(alpha, psi_r, s)
    if res is None:
        return _elastica_straight(int(n_samples), psi_r, method)
    if sign < 0:
        res["theta_L"] = -res["theta_L"]
        res["x_L"] = -res["x_L"]
        res["kappa0"] = -res["kappa0"]
        res["theta"] = -res["theta"]
        res["x"] = -res["x"]
    res.update(method=method, psi_reduced=psi_r, straight=False)
    return res


# ----------------------------------------------------------------------------------------------------------
# 3. buckling of the continuum and of a discrete PRB chain
# ----------------------------------------------------------------------------------------------------------
def euler_buckling_alpha() -> float:
    """Critical load ``alpha_c = F_c L² / EI = pi²/4`` of a clamped–free continuum column (Euler case 1)."""
    return math.pi**2 / 4.0


def hencky_layout(N: int, L: float) -> tuple[np.ndarray, np.ndarray]:
    """Hencky (trapezoid) PRB layout with ``N`` joints on a rod of length ``L`` (m).

    Joints at ``s_k = (k - 1/2) l``, ``k = 1..N``, ``l = L/N``; ``N + 1`` links ``[l/2, l, ..., l, l/2]``.
    Returns ``(joint_s, link_lengths)`` in m.  With joint stiffness ``EI/l`` the buckling load of this chain
    is ``alpha_N = 4 N² sin²(pi/(4N)) = pi²/4 - pi⁴/(192 N²) + O(N⁻⁴)``.
    """
    if int(N) != N or N < 1:
        raise ValueError(f"N must be a positive integer, got {N!r}")
    N = int(N)
    L = positive("L", L)
    l = L / N
    joint_s = (np.arange(1, N + 1) - 0.5) * l
    links = np.full(N + 1, l)
    links[0] = links[-1] = 0.5 * l
    return joint_s, links


def uniform_layout(N: int, L: float) -> tuple[np.ndarray, np.ndarray]:
    """Uniform PRB layout: ``N`` equal links, a joint at the proximal end of each.

    Joints at ``s_k = (k - 1) l``, ``k = 1..N``, ``l = L/N``; ``N + 1`` links ``[0, l, ..., l]`` (the first,
    from the clamp to joint 1, has zero length).  Returns ``(joint_s, link_lengths)`` in m.  With joint
    stiffness ``EI/l`` the buckling load is ``alpha_N = 4 N² sin²(pi/(2(2N+1)))`` (first-order convergence).
    """
    if int(N) != N or N < 1:
        raise ValueError(f"N must be a positive integer, got {N!r}")
    N = int(N)
    L = positive("L", L)
    l = L / N
    joint_s = np.arange(N) * l
    links = np.full(N + 1, l)
    links[0] = 0.0
    return joint_s, links


def prb_buckling_alpha(joint_s: Any, link_lengths: Any, stiffness: Any, L: float, EI: float = 1.0) -> float:
    """Critical dead compressive tip load of a discrete serial chain (planar PRB), as ``F_c L² / EI``.

    The straight chain is clamped at the base, joint ``i`` sits at arc length ``s_i`` with rotational
    stiffness ``k_i`` (N·m/rad), links are rigid, and a dead force ``F`` acts at the tip along -z.  With
    link absolute angles ``phi_j = sum_{i: s_i < link j} theta_i`` the tip height is
    ``z_tip = sum_j l_j cos phi_j``; the load potential is ``-F·p_tip = +F z_tip``, whose second-order
    expansion (``cos phi ~ 1 - phi²/2``) gives the total Hessian at the straight state::

        H = K - F G,   K = diag(k_i),   G_ij = sum of the lengths of the links distal to both joints
                                             = L - max(s_i, s_j)

    ``F_c`` is the smallest positive generalized eigenvalue of ``K x = F G x`` (``scipy.linalg.eigh``; ``G``
    is symmetric positive definite for distinct joints with ``s_i < L``).

    Parameters
    ----------
    joint_s : array_like, shape (N,)
        Joint arc lengths in m (strictly increasing, in ``[0, L)``).
    link_lengths : array_like, shape (N + 1,)
        Link lengths in m: base-to-joint-1, between joints, last-joint-to-tip; must be consistent with
        ``joint_s`` and sum to ``L`` (checked to 1e-9 L).  ``G`` is assembled from the link lengths.
    stiffness : array_like, shape (N,) or scalar
        Joint stiffnesses in N·m/rad (> 0).  For a rod of bending stiffness ``EI`` the Hencky/uniform chain
        uses ``EI / (L/N)`` at every joint.
    L : float
        Total length in m.
    EI : float
        Bending stiffness in N·m² used only to non-dimensionalise the result (default 1.0, in which case the
        return value is ``F_c L²`` in N·m²).

    Returns
    -------
    float
        ``alpha_c = F_c L² / EI``.
    """
    L = positive("L", L)
    EI = positive("EI", EI)
    s = finite_array("joint_s", joint_s).reshape(-1)
    N = s.size
    if N < 1:
        raise ValueError("joint_s must contain at least one joint")
    links = finite_array("link_lengths", link_lengths).reshape(-1)
    if links.size != N + 1:
        raise ValueError(f"link_lengths must have N + 1 = {N + 1} entries, got {links.size}")
    if np.any(links < 0):
        raise ValueError("link_lengths must be non-negative")
    k = np.broadcast_to(finite_array("stiffness", stiffness), (N,)).astype(float)
    if np.any(k <= 0):
        raise ValueError("stiffness must be positive")
    if np.any(np.diff(s) <= 0) or s[0] < 0 or s[-1] >= L:
        raise ValueError("joint_s must be strictly increasing in [0, L)")
    tol = 1e-9 * L
    if abs(links.sum() - L) > tol:
        raise ValueError(f"link_lengths must sum to L (sum={links.sum()}, L={L})")
    if np.max(np.abs(np.cumsum(links)[:-1] - s)) > tol:
        raise ValueError("link_lengths are inconsistent with joint_s (joint i must sit at sum(links[:i+1]))")
    # distal length of joint i: sum of links i+1..N (links[j] lies between joint j-1 and joint j)
    distal = np.cumsum(links[::-1])[::-1][1:]  # distal[i] = sum(links[i+1:])
    G = np.minimum.outer(distal, distal)  # = L - max(s_i, s_j)
    K = np.diag(k)
    w = linalg.eigh(K, G, eigvals_only=True)
    w = w[w > 0]
    if w.size == 0:
        raise RuntimeError("no positive buckling eigenvalue")
    return float(w.min() * L**2 / EI)


# ----------------------------------------------------------------------------------------------------------
# 4. tendon, 5. small deflection
# ----------------------------------------------------------------------------------------------------------
def tendon_arc(T: float, r: float, EI: float, L: float, n_samples: int = 101) -> dict[str, Any]:
    """Kirchhoff rod bent by a frictionless tendon at constant offset ``r``, terminated at the tip.

    A tendon of tension ``T`` (N, >= 0) routed parallel to the centreline at signed offset ``r`` (m) along the
    body x-axis and anchored at the tip produces a constant internal moment ``T r`` (the tendon's distributed
    contact forces and its tip anchor force ``-T t`` cancel except for this couple), so the rod is an exact
    circular arc with curvature ``kappa = T r / EI`` (1/m), bending toward the tendon (toward +x for
    ``r > 0``).  Tip angle ``theta_L = kappa L``, tip position from :func:`arc_tip_position`.

    Returns a dict with ``kappa`` (1/m), ``theta_L`` (rad), ``x_L``, ``z_L`` (m), and the profile ``s`` (m),
    ``theta`` (rad), ``x``, ``z`` (m) at ``n_samples`` uniformly spaced points.
    """
    T = _nonnegative("T", T)
    r = _finite("r", r)
    EI = positive("EI", EI)
    L = positive("L", L)
    kappa = T * r / EI
    s = np.linspace(0.0, L, int(n_samples))
    theta = kappa * s
    x = 0.5 * kappa * s**2 * np.sinc(theta / (2 * np.pi)) ** 2
    z = s * np.sinc(theta / np.pi)
    xL, zL = arc_tip_position(kappa * L, L)
    return {
        "kappa": kappa,
        "theta_L": kappa * L,
        "x_L": xL,
        "z_L": zL,
        "s": s,
        "theta": theta,
        "x": x,
        "z": z,
    }


class SmallDeflection(NamedTuple):
    """Result of :func:`cantilever_small_deflection`: ``theta_L`` (rad) and ``delta`` (m)."""

    theta_L: float
    delta: float


def cantilever_small_deflection(
    L: float, EI: float, M: float = 0.0, F: float = 0.0, w: float = 0.0
) -> SmallDeflection:
    """Linear (Euler–Bernoulli, small-deflection) clamped–free cantilever.

    Loads, all transverse toward +x: tip couple ``M`` (N·m, about +y), tip force ``F`` (N), uniform
    distributed load ``w`` (N/m).  Superposition of the textbook cases::

        theta_L = M L/EI + F L²/(2 EI) + w L³/(6 EI)
        delta   = M L²/(2 EI) + F L³/(3 EI) + w L⁴/(8 EI)

    Returns ``SmallDeflection(theta_L, delta)`` (a NamedTuple: unpack as ``theta_L, delta = ...``); ``delta``
    is the tip deflection along +x in m.
    """
    L = positive("L", L)
    EI = positive("EI", EI)
    M = _finite("M", M)
    F = _finite("F", F)
    w = _finite("w", w)
    theta_L = M * L / EI + F * L**2 / (2 * EI) + w * L**3 / (6 * EI)
    delta = M * L**2 / (2 * EI) + F * L**3 / (3 * EI) + w * L**4 / (8 * EI)
    return SmallDeflection(float(theta_L), float(delta))


# ----------------------------------------------------------------------------------------------------------
# 6. point dipole (docs/physics.md §3)
# ----------------------------------------------------------------------------------------------------------
def _dipole_prep(r: Any, *vecs: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[np.ndarray]]:
    r = np.asarray(r, dtype=float)
    arrs = [np.asarray(v, dtype=float) for v in vecs]
    for name, a in zip(["r", *(f"moment{i}" for i in range(len(arrs)))], [r, *arrs], strict=True):
        if a.shape[-1:] != (3,):
            raise ValueError(f"{name} must have a trailing dimension of size 3, got shape {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name} must be finite")
    d = np.linalg.norm(r, axis=-1, keepdims=True)
    if np.any(d == 0.0):
        raise ValueError("r must be non-zero (the dipole field is singular at the source)")
    return r, d, r / d, arrs


def dipole_field(r: Any, m_src: Any) -> np.ndarray:
    """Flux density of a point dipole: ``B = mu0/(4 pi |r|³) (3 r̂ (r̂·m_src) - m_src)`` in T.

    ``r = x - p_source`` (m), ``m_src`` the source moment (A·m²); both ``(..., 3)``, broadcast together.
    Returns ``(..., 3)``.  On the axis ``|B| = mu0 m / (2 pi |r|³)`` (e.g. 22.5 mT for 112.5 A·m² at 0.1 m).
    """
    r, d, rh, (m,) = _dipole_prep(r, m_src)
    rm = np.sum(rh * m, axis=-1, keepdims=True)
    return MU0 / (4 * np.pi * d**3) * (3 * rh * rm - m)


def dipole_field_gradient(r: Any, m_src: Any) -> np.ndarray:
    """Spatial gradient ``G_ij = dB_i/dx_j`` of the point-dipole field, in T/m, shape ``(..., 3, 3)``.

    ``G = 3 mu0/(4 pi |r|⁴) [ (r̂·m) I + r̂ mᵀ + m r̂ᵀ - 5 (r̂·m) r̂ r̂ᵀ ]`` — symmetric (curl B = 0) and
    traceless (div B = 0).  ``r = x - p_source`` (m), ``m_src`` (A·m²), both ``(..., 3)``.
    """
    r, d, rh, (m,) = _dipole_prep(r, m_src)
    rh, m = np.broadcast_arrays(rh, m)
    rm = np.sum(rh * m, axis=-1)[..., None, None]
    eye = np.eye(3)
    outer_rm = rh[..., :, None] * m[..., None, :]
    outer_rr = rh[..., :, None] * rh[..., None, :]
    pref = (3 * MU0 / (4 * np.pi * d[..., 0] ** 4))[..., None, None]
    return pref * (rm * eye + outer_rm + np.swapaxes(outer_rm, -1, -2) - 5 * rm * outer_rr)


def dipole_force(r: Any, m: Any, m_src: Any) -> np.ndarray:
    """Force ``F = grad(m·B)`` (N) on a point dipole ``m`` (A·m², held fixed) in the field of ``m_src``.

    ``F = 3 mu0/(4 pi |r|⁴) [ (m_src·r̂) m + (m·r̂) m_src + (m_src·m) r̂ - 5 (m_src·r̂)(m·r̂) r̂ ]``,
    ``r = x - p_source`` (m).  All arguments ``(..., 3)``, broadcast together; returns ``(..., 3)``.
    """
    r, d, rh, (mm, ms) = _dipole_prep(r, m, m_src)
    a = np.sum(ms * rh, axis=-1, keepdims=True)
    b = np.sum(mm * rh, axis=-1, keepdims=True)
    c = np.sum(ms * mm, axis=-1, keepdims=True)
    return 3 * MU0 / (4 * np.pi * d**4) * (a * mm + b * ms + c * rh - 5 * a * b * rh)


# ----------------------------------------------------------------------------------------------------------
# 7. continuum cantilever with a tip magnet in the field of an external permanent magnet
# ----------------------------------------------------------------------------------------------------------
def _epm_tip_loads(pL: np.ndarray, thL: float, m_tip: float, p_epm: np.ndarray, m_epm: np.ndarray):
    """Tip force (Fx, Fz) [N], couple tau_y [N·m] and field (Bx, Bz) [T] for tip position pL=(x,z) [m].

    Scalar fast path of :func:`dipole_field` / :func:`dipole_force` restricted to y = 0 (all y-components
    vanish); the tests check it against the vectorised functions.
    """
    rx, rz = float(pL[0] - p_epm[0]), float(pL[1] - p_epm[1])
    d = math.hypot(rx, rz)
    if d == 0.0:
        raise ValueError("the tip reached the EPM (the dipole field is singular there)")
    ux, uz = rx / d, rz / d
    sx, sz = float(m_epm[0]), float(m_epm[1])
    mx, mz = m_tip * math.sin(thL), m_tip * math.cos(thL)
    us = ux * sx + uz * sz  # r̂·m_src
    um = ux * mx + uz * mz  # r̂·m
    sm = sx * mx + sz * mz  # m_src·m
    cB = MU0 / (4.0 * math.pi * d**3)
    Bx, Bz = cB * (3.0 * ux * us - sx), cB * (3.0 * uz * us - sz)
    cF = 3.0 * MU0 / (4.0 * math.pi * d**4)
    Fx = cF * (us * mx + um * sx + sm * ux - 5.0 * us * um * ux)
    Fz = cF * (us * mz + um * sz + sm * uz - 5.0 * us * um * uz)
    tau_y = mz * Bx - mx * Bz
    return np.array([Fx, Fz]), float(tau_y), np.array([Bx, Bz])


class _EpmRod:
    """Dimensionless planar EPM rod problem (lengths / L, forces * L²/EI, couples * L/EI, energy / (EI/L)).

    Parameters ``p = (X_L, Z_L, theta_L)``; ``lam`` scales the EPM moment (continuation parameter).
    """

    def __init__(self, L: float, EI: float, m_tip: float, p_epm: np.ndarray, m_epm: np.ndarray):
        self.L, self.EI, self.m_tip, self.p_epm, self.m_epm = L, EI, m_tip, p_epm, m_epm

    # -- loads ---------------------------------------------------------------------------------------
    def loads(self, p: np.ndarray, lam: float) -> tuple[np.ndarray, float]:
        F, tau, _ = _epm_tip_loads(
            np.asarray(p[:2]) * self.L, float(p[2]), self.m_tip, self.p_epm, lam * self.m_epm
        )
        return F * (self.L**2 / self.EI), tau * (self.L / self.EI)

    def loads_jac(self, p: np.ndarray, lam: float) -> tuple[np.ndarray, np.ndarray]:
        """Central differences: d(f_x, f_z)/dp (2x3) and dt/dp (3,)."""
        df = np.zeros((2, 3))
        dt = np.zeros(3)
        for j in range(3):
            h = 1e-6 * max(1.0, abs(p[j]))
            pp, pm = np.array(p, dtype=float), np.array(p, dtype=float)
            pp[j] += h
            pm[j] -= h
            fp, tp = self.loads(pp, lam)
            fm, tm = self.loads(pm, lam)
            df[:, j] = (fp - fm) / (2 * h)
            dt[j] = (tp - tm) / (2 * h)
        return df, dt

    # -- BVP (solve_bvp) ------------------------------------------------------------------------------
    def bvp_fun(self, lam: float):
        def fun(_xi, y, p):
            f, t = self.loads(p, lam)
            th, X, Z = y
            return np.vstack([t + (p[1] - Z) * f[0] - (p[0] - X) * f[1], np.sin(th), np.cos(th)])

        def fun_jac(_xi, y, p):
            f, _t = self.loads(p, lam)
            df, dt = self.loads_jac(p, lam)
            th, X, Z = y
            n = th.size
            dfdy = np.zeros((3, 3, n))
            dfdy[0, 1] = f[1]
            dfdy[0, 2] = -f[0]
            dfdy[1, 0] = np.cos(th)
            dfdy[2, 0] = -np.sin(th)
            dfdp = np.zeros((3, 3, n))
            for j in range(3):
                dfdp[0, j] = dt[j] + (p[1] - Z) * df[0, j] - (p[0] - X) * df[1, j]
            dfdp[0, 0] += -f[1]
            dfdp[0, 1] += f[0]
            return dfdy, dfdp

        return fun, fun_jac

    @staticmethod
    def bc(ya, yb, p):
        return np.array([ya[0], ya[1], ya[2], yb[1] - p[0], yb[2] - p[1], yb[0] - p[2]])

    @staticmethod
    def bc_jac(_ya, _yb, _p):
        dya = np.zeros((6, 3))
        dyb = np.zeros((6, 3))
        dp = np.zeros((6, 3))
        dya[0, 0] = dya[1, 1] = dya[2, 2] = 1.0
        dyb[3, 1] = dyb[4, 2] = dyb[5, 0] = 1.0
        dp[3, 0] = dp[4, 1] = dp[5, 2] = -1.0
        return dya, dyb, dp

    # -- shooting (independent IVP formulation) -------------------------------------------------------
    def multiple_shooting(
        self,
        p0: np.ndarray,
        lam: float,
        xi0: np.ndarray,
        y0: np.ndarray,
        K: int,
        xi_eval: tuple[np.ndarray, ...] = (),
    ):
        """Polish (X_L, Z_L, theta_L) by multiple shooting on K equal segments (initial states from y0(xi0)).

        Unknowns: p and the states at the interior segment starts; residuals: continuity at the segment
        ends and end state = p (``solve_ivp`` DOP853, rtol 1e-12, per segment; ``optimize.root``).  K = 1 is
        simple shooting from the clamp.  Returns ``(p, max residual, [states (3, n) at each xi_eval])``.
        """
        edges = np.linspace(0.0, 1.0, K + 1)
        starts = np.vstack([np.interp(edges[1:-1], xi0, y0[i]) for i in range(3)]).T  # (K-1, 3)

        def seg(pp, y_start, a, b, dense=False):
            f, t = self.loads(pp, lam)
            fx, fz, t, XL, ZL = float(f[0]), float(f[1]), float(t), float(pp[0]), float(pp[1])

            def rhs(_s, yy):
                return [t + (ZL - yy[2]) * fx - (XL - yy[1]) * fz, math.sin(yy[0]), math.cos(yy[0])]

            return integrate.solve_ivp(
                rhs, (a, b), y_start, method="DOP853", rtol=1e-12, atol=1e-14, dense_output=dense
            )

        def unpack(u):
            return u[:3], np.vstack([np.zeros(3), u[3:].reshape(K - 1, 3)])

        def resid(u):
            pp, ys = unpack(u)
            out = []
            for k in range(K):
                e = seg(pp, ys[k], edges[k], edges[k + 1]).y[:, -1]
                out.append(e - (ys[k + 1] if k < K - 1 else np.array([pp[2], pp[0], pp[1]])))
            return np.concatenate(out)

        u0 = np.concatenate([p0, starts.reshape(-1)])
        rt = optimize.root(resid, u0, method="hybr", options={"xtol": 1e-14})
        res = float(np.max(np.abs(resid(rt.x))))
        pp, ys = unpack(rt.x)
        sols = [seg(pp, ys[k], edges[k], edges[k + 1], dense=True).sol for k in range(K)]
        evals = []
        for xe in xi_eval:
            k_of = np.clip(np.searchsorted(edges, xe, side="right") - 1, 0, K - 1)
            ye = np.zeros((3, xe.size))
            for k in range(K):
                sel = k_of == k
                if np.any(sel):
                    ye[:, sel] = sols[k](xe[sel])
            evals.append(ye)
        return np.asarray(pp, dtype=float), res, evals

    # -- discretised energy (only used to choose the basin after a snap and as a stability check) -----
    def energy_and_grad(self, th_int: np.ndarray, lam: float, M: int) -> tuple[float, np.ndarray]:
        h = 1.0 / M
        th = np.concatenate([[0.0], th_int])
        w = np.full(M + 1, h)
        w[0] = w[-1] = 0.5 * h
        X, Z = float(np.sum(w * np.sin(th))), float(np.sum(w * np.cos(th)))
        F, tau, B = _epm_tip_loads(
            np.array([X, Z]) * self.L, float(th[-1]), self.m_tip, self.p_epm, lam * self.m_epm
        )
        mB = self.m_tip * (math.sin(th[-1]) * B[0] + math.cos(th[-1]) * B[1])
        d = np.diff(th)
        U = 0.5 * float(np.sum(d * d)) / h - mB * self.L / self.EI
        g = np.zeros(M + 1)
        g[1:] += d / h
        g[:-1] -= d / h
        f = F * (self.L**2 / self.EI)
        g -= w * (f[0] * np.cos(th) - f[1] * np.sin(th))
        g[-1] -= tau * self.L / self.EI
        return U, g[1:]

    def energy_minimise(self, th_int0: np.ndarray, lam: float, M: int) -> np.ndarray:
        res = optimize.minimize(
            self.energy_and_grad,
            th_int0,
            args=(lam, M),
            jac=True,
            method="BFGS",
            options={"gtol": 1e-10, "maxiter": 20000},
        )
        return np.asarray(res.x)

    def hessian_min_eig(self, th_int: np.ndarray, lam: float, M: int) -> float:
        """Smallest eigenvalue ``mu`` of the discretised energy Hessian, ``H v = mu W v`` (W: quadrature).

        ``th_int`` are the nodal angles ``theta(i/M)``, ``i = 1..M``.  The magnetic energy depends on the
        angles only through ``q = (X_L, Z_L, theta_L)``, so ``H = H_el + J_qᵀ Q J_q + diag(w (f_x sin theta +
        f_z cos theta))`` with ``Q = -d(f_x, f_z, t)/dq`` (central differences of the loads) — exact for the
        discretised energy.  Normalised so that the unloaded rod gives ~ pi²/4; a negative value means the
        equilibrium is unstable (only the sign is meaningful for modes dominated by the tip couple).
        """
        h = 1.0 / M
        th = np.concatenate([[0.0], th_int])
        w = np.full(M + 1, h)
        w[0] = w[-1] = 0.5 * h
        X, Z = float(np.sum(w * np.sin(th))), float(np.sum(w * np.cos(th)))
        q = np.array([X, Z, th[-1]])
        f, _t = self.loads(q, lam)
        df, dt = self.loads_jac(q, lam)
        Q = -np.vstack([df, dt])
        Q = 0.5 * (Q + Q.T)
        n = M
        H = np.zeros((n, n))
        idx = np.arange(n)
        H[idx, idx] = 2.0 / h
        H[n - 1, n - 1] = 1.0 / h
        H[idx[:-1], idx[:-1] + 1] = H[idx[:-1] + 1, idx[:-1]] = -1.0 / h
        Jq = np.zeros((3, n))
        Jq[0] = w[1:] * np.cos(th[1:])
        Jq[1] = -w[1:] * np.sin(th[1:])
        Jq[2, -1] = 1.0
        H += Jq.T @ Q @ Jq + np.diag(w[1:] * (f[0] * np.sin(th[1:]) + f[1] * np.cos(th[1:])))
        return float(linalg.eigh(H, np.diag(w[1:]), eigvals_only=True)[0])


def kirchhoff_epm_planar(
    L: float,
    EI: float,
    m_tip: float,
    p_epm: Any,
    m_epm: Any,
    *,
    n_nodes: int = 41,
    initial: dict[str, Any] | None = None,
    n_steps: int = 20,
    n_samples: int = 101,
    tol: float = 1e-8,
) -> dict[str, Any]:
    """Continuum reference: planar Kirchhoff cantilever with a tip magnet in the field of a point-dipole EPM.

    Model.  Rod of length ``L`` (m) and stiffness ``EI`` (N·m²), clamped at the origin along +z.  A point
    magnet at the tip has world moment ``m = m_tip (sin theta_L, 0, cos theta_L)`` (A·m², along the tip
    tangent; a negative ``m_tip`` points backwards).  The external permanent magnet is a point dipole at
    ``p_epm = (x, z)`` (m, in the plane y = 0) with in-plane moment ``m_epm = (m_x, m_z)`` (A·m²).  With
    ``r = p_tip - p_epm`` the full 3-D formulas of :func:`dipole_field` / :func:`dipole_force` give the tip
    loads ``F = grad(m·B)`` (N, in-plane) and ``tau_y = (m x B)_y`` (N·m); there is no other load (no
    gravity).  The internal moment of a rod loaded only at its tip gives the first-order BVP
    (``' = d/ds``)::

        EI theta'(s) = tau_y + [(p_tip - p(s)) x F]_y = tau_y + (z_L - z) F_x - (x_L - x) F_z
        x'(s) = sin theta,   z'(s) = cos theta
        theta(0) = x(0) = z(0) = 0,   x(L) = x_L,   z(L) = z_L,   theta(L) = theta_L

    with the unknown parameters ``(x_L, z_L, theta_L)`` (on which ``F`` and ``tau_y`` depend).  It is solved
    non-dimensionally (lengths / L, forces * L²/EI, couples * L/EI) with ``scipy.integrate.solve_bvp``
    (analytic Jacobians in the states, central differences of the loads in the parameters).  The loads are
    conservative (potential ``-m·B(p_tip)``), so solutions are stationary points of
    ``U = ∫ EI theta'²/2 ds - m·B(p_tip)``.

    Branch (continuation).  Without ``initial`` the EPM moment is ramped ``lam * m_epm`` with ``lam`` from 0
    to 1 in ``n_steps`` nominal steps from the straight rest state, each solve starting from the previous
    solution (re-meshed on the uniform ``n_nodes`` mesh, tolerance ``max(tol, 1e-6)``; one final solve at
    ``tol``).  A step is accepted when solve_bvp converges, the tip parameters move by at most 0.15
    (dimensionless) and the equilibrium is stable (smallest eigenvalue of the discretised energy Hessian,
    below, > 0); otherwise the step is halved, down to 1/64 of the nominal step (and grown again after
    success).  If even the smallest step fails, the branch has ended at a fold (or lost stability at a
    bifurcation) and the rod **snaps**: the discretised total energy (64 segments, trapezoid positions,
    analytic gradient) is minimised with BFGS at the new ``lam``, starting from the last accepted shape
    plus the perturbation ``1e-3 s/L`` toward +x (the deterministic tie-break for symmetric bifurcations,
    e.g. an EPM on the rod axis with its field anti-parallel to the tip magnet), and the continuum BVP is
    re-solved from that minimiser.  The ramp factors at which this happened are returned in ``snaps``.
    The energy discretisation only selects the basin; the returned solution is the continuum one.
    With ``initial`` (a dict returned by a previous call, e.g. for a nearby EPM pose) a single solve at the
    full moment starts from that shape (same acceptance test and snap fallback, no jump limit).

    Verification.  The accepted BVP solution is polished by an independent formulation: for given
    ``(x_L, z_L, theta_L)`` the equations above are an initial-value problem from the clamp; simple shooting
    (``solve_ivp``, DOP853, rtol 1e-12, ``scipy.optimize.root`` on the end-state mismatch) is tried first
    and, when it is too ill-conditioned (strong loads make the IVP grow exponentially), multiple shooting on
    8 and then 32 segments.  The polish must converge (max residual <= 1e-8) and agree with solve_bvp to
    1e-5 in the tip parameters, else ``RuntimeError``.  The returned shape and tip values are the polished
    ones.  Stability: ``hessian_min_eig`` is the smallest eigenvalue ``mu`` of ``H v = mu W v`` for the
    discretised energy (exact Hessian of the discretisation, ``W`` the quadrature weights), at the
    solution; it is normalised so that an unloaded rod gives ~ pi²/4.

    Scope.  ``|p_epm| > L`` is required (the rod must not be able to reach the source).  Configurations in
    which the tip ends up very close to the EPM (a few mm for ``L = 50 mm``; dimensionless loads
    ``|F| L²/EI`` of order 1e4 and more) are ill-conditioned: they can be slow (multiple shooting) or raise
    ``RuntimeError``; a point dipole is a poor model of a real magnet there anyway.  For realistic scenes
    (``m_A ~ 100 A·m²`` at 8–20 cm, tip moments of a few mA·m²) a call takes ~0.2–3 s.

    Parameters
    ----------
    L, EI : float
        Length (m) and bending stiffness (N·m²), positive.
    m_tip : float
        Tip magnet moment along the tip tangent (A·m²).
    p_epm, m_epm : array_like, shape (2,)
        EPM position ``(x, z)`` in m and moment ``(m_x, m_z)`` in A·m².
    n_nodes : int
        Initial mesh size of solve_bvp (default 41).
    initial : dict, optional
        A previous result used as the initial guess (skips the ramp).
    n_steps : int
        Number of nominal continuation steps (default 20).
    n_samples : int
        Number of uniformly spaced output samples in ``s``.
    tol : float
        solve_bvp tolerance (default 1e-8; the returned answer comes from the shooting polish).

    Returns
    -------
    dict
        ``theta_L`` (rad), ``x_L``, ``z_L`` (m), ``s`` (m), ``theta`` (rad), ``x``, ``z`` (m) (profile),
        ``tip_force`` (``(F_x, F_z)``, N), ``tip_couple`` (``tau_y``, N·m), ``B_tip`` (``(B_x, B_z)``, T),
        ``bvp_rms_residual`` (max relative collocation residual of the last solve_bvp call),
        ``bvp_bc_residual``, ``shooting_residual`` (max |end state - parameters|, dimensionless),
        ``bvp_shooting_diff`` (max difference of the dimensionless tip parameters between the two
        formulations), ``shooting_segments`` (1 = simple shooting), ``hessian_min_eig``, ``stable``
        (``hessian_min_eig > 0``), ``snaps`` (list of ramp factors where the branch snapped) and
        ``n_solves`` (number of accepted BVP solves).
    """
    L = positive("L", L)
    EI = positive("EI", EI)
    m_tip = _finite("m_tip", m_tip)
    p_epm = finite_array("p_epm", p_epm, (2,))
    m_epm = finite_array("m_epm", m_epm, (2,))
    if int(n_nodes) != n_nodes or n_nodes < 5:
        raise ValueError(f"n_nodes must be an integer >= 5, got {n_nodes!r}")
    if int(n_steps) != n_steps or n_steps < 1:
        raise ValueError(f"n_steps must be a positive integer, got {n_steps!r}")
    if int(n_samples) != n_samples or n_samples < 2:
        raise ValueError(f"n_samples must be an integer >= 2, got {n_samples!r}")
    tol = positive("tol", tol)
    if np.hypot(*p_epm) <= L * (1.0 + 1e-9) and np.any(m_epm != 0):
        # the rod could reach the source, where the dipole field is singular
        raise ValueError("p_epm must lie farther than L from the clamp (the rod could touch the dipole)")
    prob = _EpmRod(L, EI, m_tip, p_epm, m_epm)
    M_E = 64  # segments of the discretised energy used for snaps and the stability check
    xi_E = np.linspace(0.0, 1.0, M_E + 1)

    def attempt(lam: float, xi, y, p, p_ref, tol_=None):
        """One solve_bvp at ramp factor lam; None unless converged, close to p_ref and stable."""
        fun, fun_jac = prob.bvp_fun(lam)
        tt = tol_cont if tol_ is None else tol_
        try:
            sol = integrate.solve_bvp(
                fun,
                prob.bc,
                xi,
                y,
                p=p,
                fun_jac=fun_jac,
                bc_jac=prob.bc_jac,
                tol=tt,
                bc_tol=tt,
                max_nodes=2000 if tol_ is None else 20000,
            )
        except (ValueError, np.linalg.LinAlgError, FloatingPointError):
            return None
        if not sol.success or not np.all(np.isfinite(sol.p)):
            return None
        if p_ref is not None and np.max(np.abs(sol.p - p_ref)) > 0.15:
            return None
        mu = prob.hessian_min_eig(sol.sol(xi_E)[0, 1:], lam, M_E)
        if mu <= 0.0:
            return None
        return sol

    def snap(lam: float, xi, y):
        th0 = np.interp(xi_E, xi, y[0])[1:] + 1e-3 * xi_E[1:]
        th = np.concatenate([[0.0], prob.energy_minimise(th0, lam, M_E)])
        X = integrate.cumulative_trapezoid(np.sin(th), xi_E, initial=0.0)
        Z = integrate.cumulative_trapezoid(np.cos(th), xi_E, initial=0.0)
        return xi_E.copy(), np.vstack([th, X, Z]), np.array([X[-1], Z[-1], th[-1]])

    tol_cont = max(tol, 1e-6)  # continuation steps; the last solve uses tol
    xi_mesh = np.linspace(0.0, 1.0, int(n_nodes))
    xi = xi_mesh
    if initial is None:
        y = np.vstack([np.zeros_like(xi), np.zeros_like(xi), xi])
        p = np.array([0.0, 1.0, 0.0])
        dlam_nom = 1.0 / int(n_steps)
        dlam_min = dlam_nom / 64
    else:
        try:
            s0 = np.asarray(initial["s"], dtype=float) / L
            scale = {"theta": 1.0, "x": L, "z": L}
            y = np.vstack(
                [
                    np.interp(xi, s0, np.asarray(initial[k], dtype=float) / scale[k])
                    for k in ("theta", "x", "z")
                ]
            )
            p = np.array([initial["x_L"] / L, initial["z_L"] / L, initial["theta_L"]], dtype=float)
        except (KeyError, TypeError) as exc:
            raise ValueError("initial must be a dict returned by kirchhoff_epm_planar") from exc
        dlam_nom = dlam_min = 1.0
    lam = 0.0
    snaps: list[float] = []
    n_solves = 0
    sol = None
    dlam = dlam_nom
    while lam < 1.0 - 1e-15:
        lam_new = min(1.0, lam + dlam)
        sol = attempt(lam_new, xi, y, p, p if initial is None else None)
        if sol is None and dlam > dlam_min * (1 + 1e-12):
            dlam *= 0.5
            continue
        if sol is None:  # the branch ended (fold) or lost stability (bifurcation): snap
            xs, ys, ps = snap(lam_new, xi, y)
            sol = attempt(lam_new, xs, ys, ps, None)
            if sol is None:
                raise RuntimeError(
                    f"kirchhoff_epm_planar: no stable equilibrium found after a snap at ramp factor {lam_new}"
                )
            snaps.append(lam_new)
        # re-mesh on the uniform initial mesh (solve_bvp only ever adds nodes)
        xi, y, p = xi_mesh, sol.sol(xi_mesh), sol.p
        lam = lam_new
        n_solves += 1
        dlam = min(dlam_nom, 2 * dlam)
    assert sol is not None
    if tol < tol_cont:  # final solve at the requested tolerance
        sol = attempt(1.0, sol.x, sol.y, sol.p, None, tol)
        if sol is None:
            raise RuntimeError("kirchhoff_epm_planar: final solve_bvp at the requested tolerance failed")
    # independent (multiple-)shooting polish at the full load: simple shooting first; when the IVP from the
    # clamp is too ill-conditioned (strong, tension-like loads) use 8 and then 32 segments
    xi_out = np.linspace(0.0, 1.0, int(n_samples))
    for K in (1, 8, 32):
        p_fin, shoot_res, (prof, prof_E) = prob.multiple_shooting(
            np.array(sol.p, dtype=float), 1.0, sol.x, sol.y, K, (xi_out, xi_E)
        )
        if np.isfinite(shoot_res) and shoot_res <= 1e-8 and np.max(np.abs(p_fin - sol.p)) <= 1e-5:
            break
    else:
        raise RuntimeError(
            f"kirchhoff_epm_planar: shooting polish disagrees with solve_bvp (residual "
            f"{shoot_res:.3e}, difference {np.max(np.abs(p_fin - sol.p)):.3e})"
        )
    n_segments = K
    bc_res = float(np.max(np.abs(prob.bc(sol.y[:, 0], sol.y[:, -1], sol.p))))
    rms = float(np.max(sol.rms_residuals))
    lam_min = prob.hessian_min_eig(prof_E[0, 1:], 1.0, M_E)
    F, tau, B = _epm_tip_loads(p_fin[:2] * L, float(p_fin[2]), m_tip, p_epm, m_epm)
    return {
        "theta_L": float(p_fin[2]),
        "x_L": float(p_fin[0] * L),
        "z_L": float(p_fin[1] * L),
        "s": xi_out * L,
        "theta": prof[0],
        "x": prof[1] * L,
        "z": prof[2] * L,
        "tip_force": F,
        "tip_couple": tau,
        "B_tip": B,
        "bvp_rms_residual": rms,
        "bvp_bc_residual": bc_res,
        "shooting_residual": shoot_res,
        "bvp_shooting_diff": float(np.max(np.abs(p_fin - sol.p))),
        "shooting_segments": n_segments,
        "hessian_min_eig": lam_min,
        "stable": bool(lam_min > 0.0),
        "snaps": snaps,
        "n_solves": n_solves,
    }
