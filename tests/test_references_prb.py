"""The PRB solver against analytic and continuum references (docs/physics.md §7)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from morphnet import references as ref
from morphnet.bench.prb import EPM_CASE, TENDON_R, epm_scene, tendon_scene, tip_angle, tip_force_scene
from morphnet.physics.equilibrium import Status
from morphnet.physics.loads import Gravity, UniformField
from morphnet.physics.robot import Magnet, Robot
from morphnet.physics.scene import Scene
from tests.conftest import EI, L, field_for, rod, tip_magnet_scene


@pytest.mark.parametrize("n", [1, 2, 5, 20])
@pytest.mark.parametrize("layout", ["hencky", "uniform"])
def test_tip_magnet_tip_angle_is_exact_for_any_n(n: int, layout: str) -> None:
    cases = [(0.5, 0.7), (1.0, math.pi / 2), (2.0, 2.0), (3.0, math.pi / 2), (6.0, 2.5), (0.9, math.pi)]
    scene = tip_magnet_scene(n, layout=layout)
    eq = scene.solve(np.stack([field_for(b, p) for b, p in cases]))
    assert bool(eq.converged.all())
    for k, (beta, phi) in enumerate(cases):
        expected = ref.tip_magnet_continuation_angle(beta, phi)
        total = float(eq.theta[k].sum())
        assert total == pytest.approx(expected, abs=1e-9)


def test_bistable_tip_magnet_both_branches_and_the_saddle() -> None:
    beta, phi = 3.0, math.pi / 2
    roots = ref.tip_magnet_tip_angles(beta, phi)
    stable = [r for r in roots if ref.tip_magnet_is_stable(r, beta, phi)]
    assert sorted(np.round(stable, 2)) == [-2.94, 1.17]
    scene = tip_magnet_scene(20)
    u = field_for(beta, phi)[None]
    # default branch rule: ramp from rest → the 1.17 rad arc
    assert float(scene.solve(u).theta.sum()) == pytest.approx(1.17012095, abs=1e-7)
    # warm start near the other arc → the other stable branch
    lower = scene.solve(u, theta0=torch.full((1, 20, 1), -2.9 / 20, dtype=torch.float64))
    assert bool(lower.converged.all()) and float(lower.theta.sum()) == pytest.approx(min(stable), abs=1e-8)
    # warm start exactly on the unstable arc: never reported converged there
    saddle = next(r for r in roots if not ref.tip_magnet_is_stable(r, beta, phi))
    eq = scene.solve(u, theta0=torch.full((1, 20, 1), saddle / 20, dtype=torch.float64))
    assert bool(eq.converged.all()) and bool(eq.stable.all())
    assert min(abs(float(eq.theta.sum()) - s) for s in stable) < 1e-8


@pytest.mark.parametrize("planar", [True, False])
def test_antiparallel_pitchfork(planar: bool) -> None:
    scene = tip_magnet_scene(10, planar=planar)
    betas = np.array([0.5, 0.9, 1.1, 2.0, 4.0])
    u = np.stack([field_for(b, math.pi, planar) for b in betas])
    eq = scene.solve(u)
    assert bool(eq.converged[:2].all())
    if planar:
        assert bool(eq.converged.all())
    else:  # axisymmetric: the buckled states form a circle of equilibria → neutral (λ_min = 0)
        assert bool((eq.status[2:] == Status.UNSTABLE).all())
        assert eq.min_eigenvalue[2:].abs().max() < 1e-6
    assert float(eq.residual.max()) < 1e-9
    bend = torch.linalg.vector_norm(eq.theta.reshape(len(betas), -1), dim=-1).numpy()
    assert np.all(bend[:2] < 1e-12)  # straight and stable below β = 1 …
    assert eq.min_eigenvalue[:2].numpy() == pytest.approx(1 - betas[:2], abs=1e-9)  # λ_min = 1 − β
    for k in range(2, len(betas)):  # … buckled beyond, on the root of θ = β sin θ
        expected = max(ref.tip_magnet_tip_angles(betas[k], math.pi))
        t = eq.tangents[k, -1]
        angle = math.atan2(math.hypot(float(t[0]), float(t[1])), float(t[2]))
        assert angle == pytest.approx(expected, abs=1e-8)
    if planar:  # documented tie-break: the tip turns toward +x
        assert bool((eq.theta[2:].sum((1, 2)) > 0).all())
    # the straight state beyond β = 1 is a saddle: from exactly straight the solver must leave it
    straight = torch.zeros(1, 10, scene.dof, dtype=torch.float64)
    eq2 = scene.solve(u[3:4], theta0=straight)
    assert float(eq2.residual[0]) < 1e-9 and float(torch.linalg.vector_norm(eq2.theta)) > 0.1
    energy0 = float(scene.energy(straight, u[3:4]))
    assert float(eq2.energy[0]) < energy0


def test_uniformly_magnetised_rod_equals_tip_force_and_bisshopp_drucker() -> None:
    n = 20
    robot = rod(n, split_at_loads=False)  # the magnets sit at the centres of the links of this very chain
    disc = robot.discretise()
    ma_b = 1.0 * EI / L**2  # alpha = F L²/EI = 1 with F = M A B
    # one magnet per link, moment ∝ link length (uniform magnetisation M A along the tangent)
    magnets = [
        Magnet(float(s0 + 0.5 * ll), (0.0, 0.0, float(ll / L)))
        for s0, ll in zip(disc.link_start[1:], disc.link_lengths[1:], strict=True)
    ]
    b = ma_b * L  # |B| so that M A |B| = F with M A = 1/L per metre
    magnetised = Scene(robot, magnets, [UniformField()])
    force = tip_force_scene(n)
    eq_m = magnetised.solve(np.array([[b, 0.0]]))
    eq_f = force.solve(np.array([[ma_b, 0.0]]))
    assert torch.allclose(eq_m.theta, eq_f.theta, atol=1e-10)
    expected = ref.elastica_tip_force(1.0, math.pi / 2)
    tip = eq_f.positions[0, -1].numpy() / L
    assert tip[0] == pytest.approx(expected["x_L"], abs=2e-3)  # Bisshopp–Drucker δ/L = 0.30172
    assert tip[2] == pytest.approx(expected["z_L"], abs=2e-3)


def test_tip_force_elastica_converges_second_order() -> None:
    alpha = 2.0
    expected = ref.elastica_tip_force(alpha, math.pi / 2)
    errors = []
    for n in (10, 20, 40):
        eq = tip_force_scene(n).solve(np.array([[alpha * EI / L**2, 0.0]]))
        tip = eq.positions[0, -1].numpy() / L
        errors.append(math.hypot(tip[0] - expected["x_L"], tip[2] - expected["z_L"]))
    assert errors[-1] < 1e-3
    assert errors[0] / errors[1] == pytest.approx(4.0, rel=0.15)
    assert errors[1] / errors[2] == pytest.approx(4.0, rel=0.15)


@pytest.mark.parametrize("n", [5, 20])
def test_discrete_and_continuum_euler_buckling(n: int) -> None:
    robot = rod(n)
    disc = robot.discretise()
    alpha_c = ref.prb_buckling_alpha(disc.joint_s, disc.link_lengths, disc.stiffness[:, 0], L, EI)
    assert alpha_c == pytest.approx(math.pi**2 / 4, rel=1.5 / n**2)
    scene = tip_force_scene(n)
    f = np.array([[0.0, -0.99 * alpha_c * EI / L**2], [0.0, -1.01 * alpha_c * EI / L**2]])
    eq = scene.solve(f)
    assert bool(eq.converged.all())
    assert float(torch.linalg.vector_norm(eq.theta[0])) < 1e-12  # straight below the critical load
    assert float(eq.min_eigenvalue[0]) > 0
    assert float(torch.linalg.vector_norm(eq.theta[1])) > 1e-2  # buckled just above it
    straight = torch.zeros(2, n, 1, dtype=torch.float64)
    k = torch.as_tensor(disc.stiffness[:, 0])
    scaled = scene.hessian(straight, f) / torch.sqrt(k[:, None] * k[None, :])
    lowest = torch.linalg.eigvalsh(scaled)[:, 0]
    assert float(lowest[0]) > 0 > float(lowest[1])  # the straight state turns into a saddle at α_c


def test_prb_buckling_load_converges_second_order() -> None:
    errs = []
    for n in (5, 10, 20, 40):
        disc = rod(n).discretise()
        a = ref.prb_buckling_alpha(disc.joint_s, disc.link_lengths, disc.stiffness[:, 0], L, EI)
        errs.append(abs(a - math.pi**2 / 4))
    ratios = np.array(errs[:-1]) / np.array(errs[1:])
    assert np.all(np.abs(ratios - 4) < 0.4)


@pytest.mark.parametrize("planar", [True, False])
def test_tendon_bends_an_arc_of_curvature_tr_over_ei(planar: bool) -> None:
    tension = 0.02
    expected = ref.tendon_arc(tension, TENDON_R, EI, L)
    errors = []
    for n in (10, 20, 40):
        u = np.array([[tension]] if planar else [[tension, 0.0]])
        eq = tendon_scene(n, planar).solve(u)
        assert bool(eq.converged.all())
        tip = eq.positions[0, -1].numpy()
        errors.append(math.hypot(tip[0] - expected["x_L"], tip[2] - expected["z_L"]) / L)
        # the robot bends toward the tendon (+x) and stays in its plane
        assert tip[0] > 0 and abs(tip[1]) < 1e-12
        # routed parallel to the backbone, every joint carries the arc's exact curvature
        total = eq.theta[0, :, 0 if planar else 1].sum()
        assert float(total) == pytest.approx(expected["theta_L"], abs=1e-12)
    # only the Hencky kinematics err: second order with the tip magnet arc's constant
    assert errors[1] < 3e-4
    rates = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert np.all(np.abs(rates - 2) < 0.05), rates


def test_epm_against_kirchhoff_bvp() -> None:
    m_tip, p_epm, m_epm = EPM_CASE["m_tip"], EPM_CASE["p_epm"], EPM_CASE["m_epm"]
    expected = ref.kirchhoff_epm_planar(L, EI, m_tip, p_epm, m_epm)
    errors = []
    for n in (10, 20, 40):
        eq = epm_scene(n).solve(np.array([[*p_epm, *m_epm]]))
        assert bool(eq.converged.all())
        tip = eq.positions[0, -1].numpy()
        errors.append(math.hypot(tip[0] - expected["x_L"], tip[2] - expected["z_L"]) / L)
        assert tip_angle(eq)[0] == pytest.approx(expected["theta_L"], abs=5e-3 * 20 / n)
    assert errors[-1] < 1e-3
    assert errors[0] / errors[2] > 8  # second order: ≈ 16 from N = 10 to 40


def test_small_deflection_tip_load_and_self_weight() -> None:
    f = 1e-5
    small = ref.cantilever_small_deflection(L, EI, F=f)
    eq = tip_force_scene(40).solve(np.array([[f, 0.0]]))
    assert float(eq.positions[0, -1, 0]) == pytest.approx(small.delta, rel=2e-3)
    robot = Robot(length=L, n_joints=40, youngs_modulus=1e6, outer_diameter=2e-3, density=1.0)
    w = 1.0 * robot.area * 9.81
    eq = Scene(robot, [], [Gravity((-9.81, 0.0, 0.0))]).solve(np.zeros((1, 0)))
    expected = ref.cantilever_small_deflection(L, EI, w=w).delta
    assert float(-eq.positions[0, -1, 0]) == pytest.approx(expected, rel=2e-3)


def test_hencky_second_order_uniform_first_order() -> None:
    beta, phi = 2.0, math.pi / 2
    theta_l = ref.tip_magnet_continuation_angle(beta, phi)
    x, z = ref.arc_tip_position(theta_l, L)
    for layout, order in (("hencky", 2), ("uniform", 1)):
        errs = []
        for n in (10, 20, 40, 80):
            eq = tip_magnet_scene(n, layout=layout).solve(field_for(beta, phi)[None])
            tip = eq.positions[0, -1].numpy()
            errs.append(math.hypot(tip[0] - x, tip[2] - z) / L)
        rates = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
        assert np.all(np.abs(rates - order) < 0.1), (layout, rates)
    # the leading error terms of docs/physics.md §1
    n = 40
    eq = tip_magnet_scene(n).solve(field_for(beta, phi)[None])
    err = math.hypot(float(eq.positions[0, -1, 0]) - x, float(eq.positions[0, -1, 2]) - z)
    assert err == pytest.approx(L * theta_l * math.sin(theta_l / 2) / (6 * n**2), rel=0.2)


# ------------------------------------------------------------------------------------------ gauss layout
def test_gauss_layout_places_links_on_gauss_nodes_and_loads_on_zero_length_links() -> None:
    magnets = [Magnet(s, (0.0, 0.0, 1e-3)) for s in (L / 3, 2 * L / 3, L)]
    disc = rod(20, layout="gauss").discretise(magnets)
    assert disc.n_joints == 20 and disc.link_lengths.sum() == pytest.approx(L, rel=1e-14)
    zero = np.flatnonzero(disc.link_lengths == 0)
    np.testing.assert_allclose(disc.link_start[zero], [0.0, L / 3, 2 * L / 3, L], atol=1e-15)
    assert [disc.link_of(m.s) for m in magnets] == zero[1:].tolist()
    # the joint spans tile every section, and each link's node (where its span ends) lies inside it
    for a, b in disc.sections:
        own = (disc.joint_spans[:, 0] >= a - 1e-15) & (disc.joint_spans[:, 1] <= b + 1e-15)
        spans = disc.joint_spans[own]
        np.testing.assert_allclose(spans[1:, 0], spans[:-1, 1], atol=1e-15)
        assert spans[0, 0] == pytest.approx(a, abs=1e-15) and spans[-1, 1] == pytest.approx(b, abs=1e-15)
    nodes = disc.joint_spans[:-1, 1]
    start = disc.link_start[1:-1]
    inside = (nodes >= start - 1e-15) & (nodes <= start + disc.link_lengths[1:-1] + 1e-15)
    assert bool(inside.all())
    # first section: 17 links over 3 sections of equal length → 6 links = three two-node pieces
    piece = L / 9
    expected = piece * (0.5 + np.array([-0.5, 0.5]) / math.sqrt(3))
    np.testing.assert_allclose(nodes[:2], expected, rtol=1e-13)
    np.testing.assert_allclose(disc.stiffness[:3, 0], EI / np.diff(np.r_[0.0, nodes[:3]]), rtol=1e-13)
    with pytest.raises(ValueError, match="gauss layout's 2 joints per section; use n_joints >= 6"):
        rod(5, layout="gauss").discretise(magnets)


def test_gauss_layout_is_fourth_order_on_arcs() -> None:
    beta, phi = 2.0, math.pi / 2
    theta_l = ref.tip_magnet_continuation_angle(beta, phi)
    x, z = ref.arc_tip_position(theta_l, L)
    errs = []
    for n in (5, 9, 17, 33):  # 4, 8, 16, 32 links: two-node pieces halving
        eq = tip_magnet_scene(n, layout="gauss").solve(field_for(beta, phi)[None])
        assert float(eq.theta.sum()) == pytest.approx(theta_l, abs=1e-10)
        tip = eq.positions[0, -1].numpy()
        errs.append(math.hypot(tip[0] - x, tip[2] - z) / L)
    rates = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(np.abs(rates - 4) < 0.1), rates


@pytest.mark.parametrize("planar", [True, False])
def test_gauss_layout_point_magnets_and_tendons_to_continuum_accuracy(planar: bool) -> None:
    from morphnet.bench.prb import MAG3, MAG3_PLANAR, magnets_scene

    fields = np.array([[0.03, 0.05], [-0.06, 0.02], [0.07, -0.04]])
    if planar:
        r = ref.point_magnets_planar(L, EI, MAG3, MAG3_PLANAR, fields)
        expected = np.stack([r["x_L"], np.zeros(3), r["z_L"]], 1)
        for layout, bound in (("gauss", 3e-5), ("hencky", 5e-3)):
            tips = magnets_scene(20, layout).solve(fields).positions[:, -1].numpy()
            err = np.linalg.norm(tips - expected, axis=1) / L
            assert err.max() < bound, (layout, err)
        assert err.max() > 30 * 3e-5  # Hencky: the span foreshortening, 50–500× Gauss's error
    tension = 0.02
    arc = ref.tendon_arc(tension, TENDON_R, EI, L)
    eq = tendon_scene(20, planar, layout="gauss").solve(np.array([[tension]] if planar else [[tension, 0.0]]))
    tip = eq.positions[0, -1].numpy()
    assert math.hypot(tip[0] - arc["x_L"], tip[2] - arc["z_L"]) / L < 1e-6


def test_gauss_layout_under_forces_and_self_weight_is_second_order() -> None:
    alpha = 2.0
    expected = ref.elastica_tip_force(alpha, math.pi / 2)
    errs: dict[str, list[float]] = {"gauss": [], "hencky": []}
    for layout in errs:
        for n in (11, 21, 41):
            eq = tip_force_scene(n, layout).solve(np.array([[alpha * EI / L**2, 0.0]]))
            tip = eq.positions[0, -1].numpy() / L
            errs[layout].append(math.hypot(tip[0] - expected["x_L"], tip[2] - expected["z_L"]))
    rates = np.log2(np.array(errs["gauss"][:-1]) / np.array(errs["gauss"][1:]))
    assert np.all(rates > 1.8), rates
    # forces bend the arcs between joints: the joint angles carry a second-order error in both layouts
    assert np.all(np.array(errs["gauss"]) < 0.9 * np.array(errs["hencky"]))
    robot = Robot(length=L, n_joints=21, youngs_modulus=1e6, outer_diameter=2e-3, density=1.0, layout="gauss")
    eq = Scene(robot, [], [Gravity((-9.81, 0.0, 0.0))]).solve(np.zeros((1, 0)))
    delta = ref.cantilever_small_deflection(L, EI, w=robot.area * 9.81).delta
    assert float(-eq.positions[0, -1, 0]) == pytest.approx(delta, rel=1.5e-3)  # Hencky at N = 21: 1.1e-3
