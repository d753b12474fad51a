"""Tests of the independent continuum / analytic references in ``morphnet.references``.

The references are checked against each other (elliptic vs shooting elastica, solve_bvp vs shooting for the
EPM rod, exact vs discrete buckling), against closed forms and textbook values (Bisshopp–Drucker, Euler,
Hencky chain, on-axis dipole field) and against limits (small deflection, uniform field).
"""

from __future__ import annotations

import importlib.util
import itertools
import math
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import integrate, special

try:
    from morphnet import references as ref
except ImportError:  # pragma: no cover - running from a checkout without an installed package / torch
    _path = Path(__file__).resolve().parents[1] / "src" / "morphnet" / "references" / "tip_loads.py"
    _spec = importlib.util.spec_from_file_location("morphnet_references_standalone", _path)
    assert _spec is not None and _spec.loader is not None
    ref = importlib.util.module_from_spec(_spec)
    sys.modules[_spec.name] = ref
    _spec.loader.exec_module(ref)

PI = math.pi


# ------------------------------------------------------------------------------------------------------
# 1. tip magnet in a uniform field
# ------------------------------------------------------------------------------------------------------
def _brute_force_roots(beta: float, phi: float, n: int = 400_001) -> np.ndarray:
    """Sign changes of theta - beta sin(phi - theta) on a very fine grid (simple roots only), grid step."""
    b = abs(beta) + 1.0
    t = np.linspace(-b - 1.234567e-3, b, n)  # asymmetric, so no root sits exactly on a grid point
    f = t - beta * np.sin(phi - t)
    idx = np.nonzero(np.sign(f[:-1]) * np.sign(f[1:]) < 0)[0]
    return 0.5 * (t[idx] + t[idx + 1]), t[1] - t[0]


def test_tip_magnet_known_bistable_case():
    # docs/physics.md §5: beta = 3, field at 90 deg: two stable arcs, tip angles ~ 1.17 and ~ -2.94 rad
    roots = ref.tip_magnet_tip_angles(3.0, PI / 2)
    assert roots.shape == (3,)
    np.testing.assert_allclose(roots, [-2.938100, -2.663179, 1.170121], atol=2e-6)
    stable = [ref.tip_magnet_is_stable(r, 3.0, PI / 2) for r in roots]
    assert stable == [True, False, True]
    assert all(isinstance(s, bool) for s in stable)
    th = ref.tip_magnet_continuation_angle(3.0, PI / 2)
    assert th == pytest.approx(1.170121, abs=2e-6)
    assert abs(th - 3.0 * math.sin(PI / 2 - th)) < 1e-12


@pytest.mark.parametrize("beta", [0.3, 1.0, 2.5, 7.0, 20.0, -4.0])
@pytest.mark.parametrize("phi", [0.0, 0.4, PI / 2, 2.0, PI - 0.05, 4.0, -1.0])
def test_tip_magnet_roots_are_complete_and_exact(beta, phi):
    roots = ref.tip_magnet_tip_angles(beta, phi)
    assert np.all(np.diff(roots) > 0)
    assert np.all(np.abs(roots) <= abs(beta) + 1e-12)
    np.testing.assert_allclose(roots - beta * np.sin(phi - roots), 0.0, atol=1e-12)
    brute, h = _brute_force_roots(beta, phi)
    assert roots.size == brute.size  # no tangential (double) roots in these cases
    np.testing.assert_allclose(roots, brute, atol=0.51 * h, rtol=0)
    # simple roots alternate stable / unstable, the outermost ones are stable
    stab = [ref.tip_magnet_is_stable(r, beta, phi) for r in roots]
    assert stab[0] and stab[-1]
    assert all(a != b for a, b in itertools.pairwise(stab))


def test_tip_magnet_double_root_at_fold_is_found():
    beta = 2.0
    a = math.acos(-1.0 / beta)  # f' = 1 + beta cos(phi - theta) = 0 at phi - theta = a
    theta_c = beta * math.sin(a)  # = sqrt(beta^2 - 1)
    phi = theta_c + a
    roots = ref.tip_magnet_tip_angles(beta, phi)
    assert np.min(np.abs(roots - theta_c)) < 1e-9
    assert np.sum(np.abs(roots - theta_c) < 1e-3) == 1  # reported once
    assert (
        not ref.tip_magnet_is_stable(theta_c + 1e-9, beta, phi)
        or abs(1 + beta * math.cos(phi - theta_c)) < 1e-8
    )
    # unfolding: on one side two simple roots near theta_c, on the other none
    n_near = [np.sum(np.abs(ref.tip_magnet_tip_angles(beta, phi + d) - theta_c) < 0.1) for d in (-1e-4, 1e-4)]
    assert sorted(n_near) == [0, 2]


def test_tip_magnet_pitchfork_antiparallel_field():
    # straight state is the only equilibrium for beta < 1 and becomes a saddle for beta > 1
    np.testing.assert_allclose(ref.tip_magnet_tip_angles(0.5, PI), [0.0], atol=1e-15)
    assert ref.tip_magnet_is_stable(0.0, 0.5, PI)
    assert abs(ref.tip_magnet_continuation_angle(0.9, PI)) < 1e-12
    roots = ref.tip_magnet_tip_angles(1.5, PI)
    assert roots.size == 3
    assert not ref.tip_magnet_is_stable(0.0, 1.5, PI)
    a = roots[-1]
    assert a == pytest.approx(-roots[0], abs=1e-12)
    assert a == pytest.approx(1.5 * math.sin(a), abs=1e-12)  # theta = beta sin(theta)
    assert ref.tip_magnet_is_stable(a, 1.5, PI)
    # documented tie-break: bend toward +x; a slightly tilted field selects its own side
    assert ref.tip_magnet_continuation_angle(1.5, PI, n=300) == pytest.approx(a, abs=1e-12)
    assert ref.tip_magnet_continuation_angle(1.5, PI + 0.01, n=300) < 0
    assert ref.tip_magnet_continuation_angle(1.5, PI - 0.01, n=300) > 0


@pytest.mark.parametrize("phi", [0.2, 1.0, PI / 2, 2.5, 3.0])
@pytest.mark.parametrize("beta", [0.5, 3.0, 12.0])
def test_tip_magnet_continuation_is_root_between_zero_and_phi(beta, phi):
    th = ref.tip_magnet_continuation_angle(beta, phi, n=400)
    inside = [r for r in ref.tip_magnet_tip_angles(beta, phi) if 0 < r < phi]
    assert len(inside) == 1
    assert th == pytest.approx(inside[0], abs=1e-12)
    assert ref.tip_magnet_is_stable(th, beta, phi)


def test_tip_magnet_small_beta_matches_linear_cantilever():
    L, EI, m, B, phi = 0.05, 7.85e-7, 7.2e-3, 1e-6, 1.1
    beta = m * B * L / EI
    th = ref.tip_magnet_continuation_angle(beta, phi, n=10)
    lin = ref.cantilever_small_deflection(L, EI, M=m * B * math.sin(phi))
    assert th == pytest.approx(lin.theta_L, rel=1e-3)
    x, _z = ref.arc_tip_position(th, L)
    assert x == pytest.approx(lin.delta, rel=1e-3)


def test_arc_tip_position():
    L = 0.05
    assert ref.arc_tip_position(0.0, L) == (0.0, L)
    x, z = ref.arc_tip_position(1e-9, L)
    assert x == pytest.approx(L * 0.5e-9, rel=1e-9) and z == pytest.approx(L, rel=1e-15)
    x, z = ref.arc_tip_position(PI, L)
    assert x == pytest.approx(2 * L / PI, rel=1e-14) and abs(z) < 1e-17
    x, z = ref.arc_tip_position(2 * PI, L)
    assert abs(x) < 1e-17 and abs(z) < 1e-17
    th = np.array([-2.0, -0.3, 1e-5, 0.7, 4.0])
    xs, zs = ref.arc_tip_position(th, L)
    for t, xv, zv in zip(th, xs, zs, strict=True):
        xi = integrate.quad(lambda s, t=t: math.sin(t * s / L), 0, L, epsabs=1e-15)[0]
        zi = integrate.quad(lambda s, t=t: math.cos(t * s / L), 0, L, epsabs=1e-15)[0]
        assert xv == pytest.approx(xi, abs=1e-14) and zv == pytest.approx(zi, abs=1e-14)


def test_tip_magnet_validation():
    with pytest.raises(ValueError, match="beta"):
        ref.tip_magnet_tip_angles(float("nan"), 0.0)
    with pytest.raises(ValueError, match="phi"):
        ref.tip_magnet_tip_angles(1.0, float("inf"))
    with pytest.raises(ValueError, match="n"):
        ref.tip_magnet_continuation_angle(1.0, 1.0, n=0)
    with pytest.raises(ValueError, match="L"):
        ref.arc_tip_position(1.0, 0.0)


# ------------------------------------------------------------------------------------------------------
# 2. elastica under a dead tip force
# ------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize(("alpha", "delta", "axial"), [(1.0, 0.30172, 0.05643), (2.0, 0.49346, 0.16064)])
def test_elastica_bisshopp_drucker_values(alpha, delta, axial):
    for method in ("elliptic", "shooting"):
        r = ref.elastica_tip_force(alpha, PI / 2, method=method)
        assert r["x_L"] == pytest.approx(delta, abs=6e-6)
        assert 1.0 - r["z_L"] == pytest.approx(axial, abs=6e-6)


@pytest.mark.parametrize("psi", [0.3, PI / 2, 2.0, 3.0, PI, -PI / 2, 4.0])
@pytest.mark.parametrize("alpha", [0.05, 0.7, 5.0, 20.0])
def test_elastica_elliptic_and_shooting_agree(alpha, psi):
    e = ref.elastica_tip_force(alpha, psi, method="elliptic", n_samples=41)
    s = ref.elastica_tip_force(alpha, psi, method="shooting", n_samples=41)
    assert e["straight"] == s["straight"]
    for k in ("theta_L", "x_L", "z_L", "kappa0"):
        assert abs(e[k] - s[k]) < 1e-8, k
    for k in ("theta", "x", "z"):
        np.testing.assert_allclose(e[k], s[k], atol=1e-8, rtol=0)
    np.testing.assert_allclose(e["theta"][-1], e["theta_L"], atol=1e-12)
    np.testing.assert_allclose([e["x"][-1], e["z"][-1]], [e["x_L"], e["z_L"]], atol=1e-12)


def test_elastica_profile_satisfies_equations():
    alpha, psi = 3.0, 2.2
    r = ref.elastica_tip_force(alpha, psi, n_samples=4001)
    s, th = r["s"], r["theta"]
    h = s[1] - s[0]
    d2 = (th[2:] - 2 * th[1:-1] + th[:-2]) / h**2
    np.testing.assert_allclose(d2, -alpha * np.sin(psi - th[1:-1]), atol=1e-5)
    assert th[0] == 0.0
    assert (th[-1] - th[-2]) / h == pytest.approx(0.0, abs=2 * alpha * h)  # theta'(1) = 0 to O(h)
    np.testing.assert_allclose(integrate.cumulative_trapezoid(np.sin(th), s, initial=0), r["x"], atol=1e-6)
    np.testing.assert_allclose(integrate.cumulative_trapezoid(np.cos(th), s, initial=0), r["z"], atol=1e-6)
    # base moment = moment of the tip force about the clamp: kappa0 = alpha (z_L sin psi - x_L cos psi)
    moment = alpha * (r["z_L"] * math.sin(psi) - r["x_L"] * math.cos(psi))
    assert r["kappa0"] == pytest.approx(moment, abs=1e-12)


def test_elastica_closed_forms():
    # perpendicular load (Bisshopp–Drucker): k^2 = (1 + sin theta_L)/2, z_L = sqrt(2 sin theta_L / alpha)
    for alpha in (0.5, 4.0, 30.0):
        r = ref.elastica_tip_force(alpha, PI / 2)
        assert r["k"] ** 2 == pytest.approx((1 + math.sin(r["theta_L"])) / 2, abs=1e-14)
        assert r["z_L"] == pytest.approx(math.sqrt(2 * math.sin(r["theta_L"]) / alpha), abs=1e-13)
    # Euler elastica: sqrt(alpha) = K(k), k = sin(theta_L/2), x_L = 2k/K, z_L = 2E/K - 1
    r = ref.elastica_tip_force(4.0, PI)
    k = math.sin(r["theta_L"] / 2)
    K, E = special.ellipk(k * k), special.ellipe(k * k)
    assert K == pytest.approx(2.0, abs=1e-13)
    assert r["x_L"] == pytest.approx(2 * k / K, abs=1e-13)
    assert r["z_L"] == pytest.approx(2 * E / K - 1, abs=1e-13)


def test_elastica_small_load_matches_linear_theory():
    L, EI, F = 0.05, 7.85e-7, 1e-8
    alpha = F * L**2 / EI
    lin = ref.cantilever_small_deflection(L, EI, F=F)
    for method in ("elliptic", "shooting"):
        r = ref.elastica_tip_force(alpha, PI / 2, method=method)
        assert r["theta_L"] == pytest.approx(lin.theta_L, rel=1e-6)
        assert r["x_L"] * L == pytest.approx(lin.delta, rel=1e-6)
        assert r["x_L"] == pytest.approx(alpha / 3, rel=1e-6)


def test_elastica_euler_buckling():
    ac = ref.euler_buckling_alpha()
    assert ac == pytest.approx(PI**2 / 4, rel=1e-15)
    for method in ("elliptic", "shooting"):
        r = ref.elastica_tip_force(0.999 * ac, PI, method=method)
        assert r["straight"] and r["theta_L"] == 0.0
        # post-buckling: alpha / alpha_c = 1 + theta_L^2 / 8 + O(theta_L^4), bending toward +x (tie-break)
        r = ref.elastica_tip_force(1.0005 * ac, PI, method=method)
        assert not r["straight"]
        assert r["theta_L"] == pytest.approx(math.sqrt(8 * 0.0005), rel=2e-3)
    assert ref.elastica_tip_force(3.0, -PI)["theta_L"] > 0
    straight = ref.elastica_tip_force(3.0, PI, branch="straight")
    assert straight["straight"] and straight["theta_L"] == 0.0


@pytest.mark.parametrize("psi", [0.5, 2.0, 3.1, PI])
@pytest.mark.parametrize("alpha", [2.0, 20.0])
def test_elastica_primary_branch_is_stable(alpha, psi):
    """Second variation of U = int theta'^2/2 - alpha (e_F . p_tip), discretised on 200 segments."""
    M = 200
    th = ref.elastica_tip_force(alpha, psi, n_samples=M + 1)["theta"][1:]
    h = 1.0 / M
    w = np.full(M, h)
    w[-1] = 0.5 * h
    H = np.diag(np.full(M, 2 / h)) - np.diag(np.full(M - 1, 1 / h), 1) - np.diag(np.full(M - 1, 1 / h), -1)
    H[-1, -1] = 1 / h
    H += np.diag(alpha * w * np.cos(psi - th))
    mu = np.linalg.eigvalsh(H / np.sqrt(np.outer(w, w)))[0]
    assert mu > 0.4


def test_elastica_mirror_and_tension():
    a = ref.elastica_tip_force(2.5, 1.2)
    b = ref.elastica_tip_force(2.5, -1.2)
    assert b["theta_L"] == pytest.approx(-a["theta_L"], abs=1e-15)
    assert b["x_L"] == pytest.approx(-a["x_L"], abs=1e-15)
    assert b["z_L"] == pytest.approx(a["z_L"], abs=1e-15)
    c = ref.elastica_tip_force(2.5, 1.2 + 2 * PI)
    assert c["theta_L"] == pytest.approx(a["theta_L"], abs=1e-12)
    t = ref.elastica_tip_force(5.0, 0.0)
    assert t["straight"] and t["z_L"] == 1.0


def test_elastica_validation():
    with pytest.raises(ValueError, match="alpha"):
        ref.elastica_tip_force(-1.0, PI / 2)
    with pytest.raises(ValueError, match="psi"):
        ref.elastica_tip_force(1.0, float("nan"))
    with pytest.raises(ValueError, match="method"):
        ref.elastica_tip_force(1.0, PI / 2, method="fem")
    with pytest.raises(ValueError, match="branch"):
        ref.elastica_tip_force(1.0, PI / 2, branch="straight")
    with pytest.raises(ValueError, match="branch"):
        ref.elastica_tip_force(1.0, PI / 2, branch="second")


# ------------------------------------------------------------------------------------------------------
# 3. buckling of the discrete chain
# ------------------------------------------------------------------------------------------------------
def _chain_alpha(layout, N, L=0.05, EI=7.85e-7):
    js, ll = layout(N, L)
    return ref.prb_buckling_alpha(js, ll, EI / (L / N), L, EI=EI)


def test_layouts():
    js, ll = ref.hencky_layout(4, 2.0)
    np.testing.assert_allclose(js, [0.25, 0.75, 1.25, 1.75])
    np.testing.assert_allclose(ll, [0.25, 0.5, 0.5, 0.5, 0.25])
    js, ll = ref.uniform_layout(4, 2.0)
    np.testing.assert_allclose(js, [0.0, 0.5, 1.0, 1.5])
    np.testing.assert_allclose(ll, [0.0, 0.5, 0.5, 0.5, 0.5])
    with pytest.raises(ValueError, match="N"):
        ref.hencky_layout(0, 1.0)
    with pytest.raises(ValueError, match="L"):
        ref.uniform_layout(3, -1.0)


def test_hencky_buckling_exact_and_second_order():
    # exact discrete solution of the Hencky chain: alpha_N = 4 N^2 sin^2(pi / (4N))
    for N in range(1, 41):
        assert _chain_alpha(ref.hencky_layout, N) == pytest.approx(
            4 * N**2 * math.sin(PI / (4 * N)) ** 2, rel=1e-11
        )
    assert _chain_alpha(ref.hencky_layout, 1) == pytest.approx(2.0, rel=1e-13)
    ac = ref.euler_buckling_alpha()
    err = {N: ac - _chain_alpha(ref.hencky_layout, N) for N in (8, 16, 32, 64)}
    assert all(e > 0 for e in err.values())
    for N in (8, 16, 32):
        assert err[N] / err[2 * N] == pytest.approx(4.0, rel=5e-3)  # O(1/N^2)
    assert err[64] * 64**2 == pytest.approx(PI**4 / 192, rel=1e-3)


def test_uniform_buckling_exact_and_first_order():
    for N in range(1, 31):
        assert _chain_alpha(ref.uniform_layout, N) == pytest.approx(
            4 * N**2 * math.sin(PI / (2 * (2 * N + 1))) ** 2, rel=1e-11
        )
    ac = ref.euler_buckling_alpha()
    e16, e32 = ac - _chain_alpha(ref.uniform_layout, 16), ac - _chain_alpha(ref.uniform_layout, 32)
    assert e16 / e32 == pytest.approx(2.0, rel=0.05)  # O(1/N)


def test_prb_buckling_geometric_stiffness_from_energy():
    """Independent check of G: FD Hessian of the exact energy U = 1/2 sum k theta^2 + F z_tip(theta)."""
    rng = np.random.default_rng(3)
    L = 1.3
    links = rng.uniform(0.1, 1.0, 6)
    links[0] = 0.05
    links *= L / links.sum()
    js = np.cumsum(links)[:-1]
    k = rng.uniform(0.5, 2.0, js.size)
    EI = 0.7
    alpha_c = ref.prb_buckling_alpha(js, links, k, L, EI=EI)
    Fc = alpha_c * EI / L**2

    def energy(th, F):
        phi = np.concatenate([[0.0], np.cumsum(th)])  # absolute angle of each link
        return 0.5 * np.sum(k * th**2) + F * np.sum(links * np.cos(phi))

    def hessian(F, h=1e-4):
        n = js.size
        H = np.zeros((n, n))
        E = np.eye(n) * h
        for i in range(n):
            for j in range(n):
                H[i, j] = (
                    energy(E[i] + E[j], F)
                    - energy(E[i] - E[j], F)
                    - energy(-E[i] + E[j], F)
                    + energy(-E[i] - E[j], F)
                ) / (4 * h * h)
        return H

    assert np.linalg.eigvalsh(hessian(0.99 * Fc))[0] > 0
    assert abs(np.linalg.eigvalsh(hessian(Fc))[0]) < 1e-6 * np.max(k)
    assert np.linalg.eigvalsh(hessian(1.01 * Fc))[0] < 0


def test_prb_buckling_validation():
    js, ll = ref.hencky_layout(3, 1.0)
    with pytest.raises(ValueError, match="link_lengths"):
        ref.prb_buckling_alpha(js, ll[:-1], 1.0, 1.0)
    with pytest.raises(ValueError, match="link_lengths"):
        ref.prb_buckling_alpha(js, ll, 1.0, 1.1)
    with pytest.raises(ValueError, match="stiffness"):
        ref.prb_buckling_alpha(js, ll, [1.0, -1.0, 1.0], 1.0)
    with pytest.raises(ValueError, match="EI"):
        ref.prb_buckling_alpha(js, ll, 1.0, 1.0, EI=0.0)


# ------------------------------------------------------------------------------------------------------
# 4. tendon, 5. small deflection
# ------------------------------------------------------------------------------------------------------
def test_tendon_arc():
    L, EI, r = 0.05, 7.85e-7, 1e-3
    T = PI * EI / (r * L)  # T r L / EI = pi: half circle
    out = ref.tendon_arc(T, r, EI, L)
    assert out["kappa"] == pytest.approx(PI / L, rel=1e-15)
    assert out["theta_L"] == pytest.approx(PI, rel=1e-15)
    assert out["x_L"] == pytest.approx(2 * L / PI, rel=1e-14) and abs(out["z_L"]) < 1e-17
    np.testing.assert_allclose([out["x"][-1], out["z"][-1]], [out["x_L"], out["z_L"]], atol=1e-17)
    neg = ref.tendon_arc(T, -r, EI, L)
    assert neg["x_L"] == pytest.approx(-out["x_L"], rel=1e-15)
    # small tension: tip couple T r in the linear cantilever
    small = ref.tendon_arc(1e-6, r, EI, L)
    lin = ref.cantilever_small_deflection(L, EI, M=1e-6 * r)
    assert small["theta_L"] == pytest.approx(lin.theta_L, rel=1e-14)
    assert small["x_L"] == pytest.approx(lin.delta, rel=1e-6)
    with pytest.raises(ValueError, match="T"):
        ref.tendon_arc(-1.0, r, EI, L)
    with pytest.raises(ValueError, match="EI"):
        ref.tendon_arc(1.0, r, 0.0, L)


def test_cantilever_small_deflection():
    L, EI = 0.05, 7.85e-7
    th, d = ref.cantilever_small_deflection(L, EI, M=2e-6, F=3e-5, w=1e-4)
    assert th == pytest.approx(2e-6 * L / EI + 3e-5 * L**2 / (2 * EI) + 1e-4 * L**3 / (6 * EI), rel=1e-15)
    assert d == pytest.approx(
        2e-6 * L**2 / (2 * EI) + 3e-5 * L**3 / (3 * EI) + 1e-4 * L**4 / (8 * EI), rel=1e-15
    )
    # gravity-like uniform load: check against the Euler-Bernoulli deflection integrated numerically
    w = 1e-4
    s = np.linspace(0, L, 20001)
    curv = w * (L - s) ** 2 / (2 * EI)
    slope = integrate.cumulative_trapezoid(curv, s, initial=0)
    defl = integrate.cumulative_trapezoid(slope, s, initial=0)
    res = ref.cantilever_small_deflection(L, EI, w=w)
    assert res.theta_L == pytest.approx(slope[-1], rel=1e-7)
    assert res.delta == pytest.approx(defl[-1], rel=1e-7)
    with pytest.raises(ValueError, match="L"):
        ref.cantilever_small_deflection(float("nan"), EI)
    with pytest.raises(ValueError, match="EI"):
        ref.cantilever_small_deflection(L, -1.0)


# ------------------------------------------------------------------------------------------------------
# 6. dipole formulas
# ------------------------------------------------------------------------------------------------------
def test_dipole_on_axis_and_equatorial_values():
    assert ref.MU0 == 4e-7 * PI
    mA = 112.5
    B = ref.dipole_field([0.0, 0.0, 0.1], [0.0, 0.0, mA])
    np.testing.assert_allclose(B, [0.0, 0.0, 0.0225], rtol=1e-14, atol=1e-18)
    B = ref.dipole_field([0.1, 0.0, 0.0], [0.0, 0.0, mA])
    np.testing.assert_allclose(B, [0.0, 0.0, -0.01125], rtol=1e-14, atol=1e-18)


def _rand_unit(rng, shape):
    v = rng.standard_normal((*shape, 3))
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def test_dipole_gradient_force_finite_differences_and_maxwell():
    rng = np.random.default_rng(0)
    for _ in range(20):
        r = _rand_unit(rng, ())[()] * rng.uniform(0.05, 0.3)
        ms = rng.standard_normal(3) * 100
        m = rng.standard_normal(3) * 1e-2
        G = ref.dipole_field_gradient(r, ms)
        h = 1e-6 * np.linalg.norm(r)
        Gfd = np.stack(
            [
                (ref.dipole_field(r + h * e, ms) - ref.dipole_field(r - h * e, ms)) / (2 * h)
                for e in np.eye(3)
            ],
            axis=-1,
        )
        scale = np.max(np.abs(G))
        np.testing.assert_allclose(G, Gfd, atol=1e-7 * scale)
        assert abs(np.trace(Gfd)) < 1e-7 * scale  # div B = 0 (from the field itself)
        np.testing.assert_allclose(Gfd, Gfd.T, atol=1e-7 * scale)  # curl B = 0
        assert abs(np.trace(G)) < 1e-12 * scale
        np.testing.assert_allclose(G, G.T, atol=1e-14 * scale)
        F = ref.dipole_force(r, m, ms)
        Ffd = np.array(
            [
                (m @ ref.dipole_field(r + h * e, ms) - m @ ref.dipole_field(r - h * e, ms)) / (2 * h)
                for e in np.eye(3)
            ]
        )
        np.testing.assert_allclose(F, Ffd, atol=1e-7 * np.max(np.abs(F)))
        np.testing.assert_allclose(F, G.T @ m, rtol=1e-12, atol=1e-12 * np.max(np.abs(F)))


def test_dipole_vectorised_shapes():
    rng = np.random.default_rng(1)
    r = rng.standard_normal((5, 4, 3)) * 0.1
    ms = np.array([0.0, 10.0, 100.0])
    m = rng.standard_normal((4, 3)) * 1e-3
    B = ref.dipole_field(r, ms)
    G = ref.dipole_field_gradient(r, ms)
    F = ref.dipole_force(r, m, ms)
    assert B.shape == (5, 4, 3) and G.shape == (5, 4, 3, 3) and F.shape == (5, 4, 3)
    i, j = 3, 2
    np.testing.assert_allclose(B[i, j], ref.dipole_field(r[i, j], ms), rtol=1e-15)
    np.testing.assert_allclose(G[i, j], ref.dipole_field_gradient(r[i, j], ms), rtol=1e-15)
    np.testing.assert_allclose(F[i, j], ref.dipole_force(r[i, j], m[j], ms), rtol=1e-15)
    with pytest.raises(ValueError, match="non-zero"):
        ref.dipole_field(np.zeros(3), ms)
    with pytest.raises(ValueError, match="r"):
        ref.dipole_field(np.ones(2), ms)
    with pytest.raises(ValueError, match="finite"):
        ref.dipole_force(np.ones(3), [np.nan, 0, 0], ms)


# ------------------------------------------------------------------------------------------------------
# 7. continuum rod with a tip magnet in an EPM field
# ------------------------------------------------------------------------------------------------------
L_ROD, EI_ROD = 0.05, 7.85e-7


def _beam_column(L, EI, P, F, M0):
    """Linear beam-column cantilever: compressive dead axial load P (N), transverse tip force F, couple M0.

    EI w'' + P w = F (L - s) + M0 + P delta, w(0) = w'(0) = 0, w(L) = delta; with k = sqrt(P/EI), u = kL:
    delta = F/P (tan u / k - L) + M0/P (1/cos u - 1),
    theta_L = k sin u (delta + (F L + M0)/P) + F (cos u - 1) / P.
    """
    k = np.sqrt(complex(P / EI))
    u = k * L
    delta = F / P * (np.tan(u) / k - L) + M0 / P * (1 / np.cos(u) - 1)
    theta = k * np.sin(u) * (delta + (F * L + M0) / P) + F * (np.cos(u) - 1) / P
    return float(np.real(theta)), float(np.real(delta))


def _check_residuals(res):
    assert res["bvp_rms_residual"] < 1e-7
    assert res["bvp_bc_residual"] < 1e-10
    assert res["shooting_residual"] < 1e-9
    assert res["bvp_shooting_diff"] < 1e-6
    # the returned profile satisfies the moment balance EI theta' = tau + (z_L - z) F_x - (x_L - x) F_z
    s, th, x, z = res["s"], res["theta"], res["x"], res["z"]
    Fx, Fz = res["tip_force"]
    M = res["tip_couple"] + (res["z_L"] - z) * Fx - (res["x_L"] - x) * Fz
    dth = np.gradient(th, s, edge_order=2)
    np.testing.assert_allclose(EI_ROD * dth, M, atol=2e-3 * (np.max(np.abs(M)) + 1e-30))
    assert th[0] == 0.0 and x[0] == 0.0 and z[0] == 0.0
    np.testing.assert_allclose(
        [th[-1], x[-1], z[-1]], [res["theta_L"], res["x_L"], res["z_L"]], atol=1e-10 * L_ROD
    )


def test_epm_weak_field_matches_small_deflection():
    m_tip, p_epm, m_epm = 1.8e-3, (0.08, 0.06), (0.15, 0.2)
    res = ref.kirchhoff_epm_planar(L_ROD, EI_ROD, m_tip, p_epm, m_epm, n_steps=4)
    _check_residuals(res)
    assert 1e-4 < abs(res["theta_L"]) < 1e-2
    # same tip force and couple in the linear cantilever (loads taken from the solution); the axial
    # component F_z (here compressive, |F_z| L^2/EI ~ 0.009) changes the deflection by O(|F_z| L^2/EI)
    Fx, Fz = res["tip_force"]
    lin = ref.cantilever_small_deflection(L_ROD, EI_ROD, M=res["tip_couple"], F=Fx)
    assert res["theta_L"] == pytest.approx(lin.theta_L, rel=0.5 * abs(Fz) * L_ROD**2 / EI_ROD)
    assert res["x_L"] == pytest.approx(lin.delta, rel=0.5 * abs(Fz) * L_ROD**2 / EI_ROD)
    # ... and the linear beam-column (axial load included) agrees to O(theta^2)
    th_bc, d_bc = _beam_column(L_ROD, EI_ROD, -Fz, Fx, res["tip_couple"])
    assert res["theta_L"] == pytest.approx(th_bc, rel=2e-5)
    assert res["x_L"] == pytest.approx(d_bc, rel=2e-5)
    # the loads themselves are the dipole formulas at the tip
    r = np.array([res["x_L"] - p_epm[0], 0.0, res["z_L"] - p_epm[1]])
    m = m_tip * np.array([math.sin(res["theta_L"]), 0.0, math.cos(res["theta_L"])])
    B = ref.dipole_field(r, [m_epm[0], 0.0, m_epm[1]])
    F = ref.dipole_force(r, m, [m_epm[0], 0.0, m_epm[1]])
    np.testing.assert_allclose(res["B_tip"], B[[0, 2]], rtol=1e-14)
    np.testing.assert_allclose(res["tip_force"], F[[0, 2]], rtol=1e-14)
    assert res["tip_couple"] == pytest.approx(np.cross(m, B)[1], rel=1e-14)
    assert res["stable"] and res["snaps"] == []


def test_epm_far_field_matches_uniform_tip_magnet():
    """A distant EPM gives an almost uniform field: compare with the tip-magnet arc, B = B(p_tip)."""
    m_tip, Bt = 7.2e-3, 0.01
    errs = []
    for d in (5.0, 50.0):
        m_a = Bt * d**3 / (2e-7)  # on-axis field ~ Bt at distance d
        res = ref.kirchhoff_epm_planar(L_ROD, EI_ROD, m_tip, (-d, 0.0), (m_a, 0.0), n_steps=10)
        _check_residuals(res)
        Bx, Bz = res["B_tip"]
        beta = m_tip * math.hypot(Bx, Bz) * L_ROD / EI_ROD
        th = ref.tip_magnet_continuation_angle(beta, math.atan2(Bx, Bz), n=200)
        errs.append(abs(res["theta_L"] - th))
        x, z = ref.arc_tip_position(th, L_ROD)
        assert math.hypot(res["x_L"] - x, res["z_L"] - z) < 20 * errs[-1] * L_ROD
    assert errs[1] < 3e-3  # 50 m: gradient force ~ 3 L / d relative
    assert errs[0] / errs[1] == pytest.approx(10.0, rel=0.1)  # error ~ 1/d: consistent limit


def test_epm_symmetries_and_initial_guess():
    m_tip, p_epm, m_epm = 7.2e-3, (0.06, 0.12), (112.5, 0.0)
    a = ref.kirchhoff_epm_planar(L_ROD, EI_ROD, m_tip, p_epm, m_epm, n_steps=10)
    _check_residuals(a)
    assert a["stable"] and abs(a["theta_L"]) > 0.05
    # mirror x -> -x (moments treated as in-plane vectors along with the tangent)
    b = ref.kirchhoff_epm_planar(
        L_ROD, EI_ROD, m_tip, (-p_epm[0], p_epm[1]), (-m_epm[0], m_epm[1]), n_steps=10
    )
    assert b["theta_L"] == pytest.approx(-a["theta_L"], abs=1e-9)
    assert b["x_L"] == pytest.approx(-a["x_L"], abs=1e-11)
    # (m, B) -> (-m, -B)
    c = ref.kirchhoff_epm_planar(L_ROD, EI_ROD, -m_tip, p_epm, (-m_epm[0], -m_epm[1]), n_steps=10)
    assert c["theta_L"] == pytest.approx(a["theta_L"], abs=1e-9)
    # warm start from a previous solution for a slightly moved EPM
    d = ref.kirchhoff_epm_planar(L_ROD, EI_ROD, m_tip, (p_epm[0] + 1e-3, p_epm[1]), m_epm, initial=a)
    e = ref.kirchhoff_epm_planar(L_ROD, EI_ROD, m_tip, (p_epm[0] + 1e-3, p_epm[1]), m_epm, n_steps=10)
    assert d["n_solves"] == 1
    assert d["theta_L"] == pytest.approx(e["theta_L"], abs=1e-9)


def test_epm_symmetric_bifurcation_snaps_toward_plus_x():
    """EPM on the rod axis, field anti-parallel to the tip magnet: the straight state loses stability
    during the ramp; the documented tie-break selects the branch bending toward +x."""
    m_tip, p_epm, m_epm = 7.2e-3, (0.0, 0.15), (0.0, -112.5)
    a = ref.kirchhoff_epm_planar(L_ROD, EI_ROD, m_tip, p_epm, m_epm, n_steps=10)
    _check_residuals(a)
    assert a["snaps"] and a["stable"] and a["theta_L"] > 0.5
    # the mirror image is an equilibrium too, reachable from the mirrored shape
    mirrored = dict(a, theta=-a["theta"], x=-a["x"], x_L=-a["x_L"], theta_L=-a["theta_L"])
    b = ref.kirchhoff_epm_planar(L_ROD, EI_ROD, m_tip, p_epm, m_epm, initial=mirrored)
    assert b["theta_L"] == pytest.approx(-a["theta_L"], abs=1e-8) and b["stable"] and not b["snaps"]


def test_epm_validation():
    with pytest.raises(ValueError, match="L"):
        ref.kirchhoff_epm_planar(0.0, EI_ROD, 1e-3, (0.1, 0.1), (1.0, 0.0))
    with pytest.raises(ValueError, match="EI"):
        ref.kirchhoff_epm_planar(L_ROD, float("nan"), 1e-3, (0.1, 0.1), (1.0, 0.0))
    with pytest.raises(ValueError, match="p_epm"):
        ref.kirchhoff_epm_planar(L_ROD, EI_ROD, 1e-3, (0.1, 0.1, 0.0), (1.0, 0.0))
    with pytest.raises(ValueError, match="p_epm"):
        ref.kirchhoff_epm_planar(L_ROD, EI_ROD, 1e-3, (0.01, 0.02), (1.0, 0.0))
    with pytest.raises(ValueError, match="initial"):
        ref.kirchhoff_epm_planar(L_ROD, EI_ROD, 1e-3, (0.1, 0.1), (1.0, 0.0), initial={"s": [0, 1]})
