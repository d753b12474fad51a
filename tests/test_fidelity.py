"""Loads inside the robot against continuum references (``morphnet.references.rods``).

Point magnets along the robot (planar: exact chains of arcs; spatial and in an EPM's field: the Kirchhoff
rod by shooting), tendons routed parallel to the backbone (one arc, the two-segment TDCR, with a tip force)
and between disks. Each case: second order in N with a small constant, and (point magnets) the Morse
labels of the continuum curve.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from morphnet import references as ref
from morphnet.morphology import morse
from morphnet.physics.loads import DipoleField, Tendon, TipForce
from morphnet.physics.robot import Magnet, Robot
from morphnet.physics.scene import Scene
from tests.conftest import EI, D, E, L


def _with_joints(scene: Scene, n: int, **robot: object) -> Scene:
    return scene.with_robot(n_joints=n, **robot)


def _tip_errors(scene: Scene, u: np.ndarray, tips: np.ndarray, ns: tuple[int, ...]) -> np.ndarray:
    """Tip distance / L ``(len(ns), B)`` of the PRB with N joints from the reference tips ``(B, 3)``."""
    out = []
    for n in ns:
        eq = _with_joints(scene, n).solve(u)
        assert bool(eq.converged.all())
        out.append(np.linalg.norm(eq.positions[:, -1].numpy() - tips, axis=-1) / scene.length)
    return np.array(out)


def _assert_second_order(errors: np.ndarray, tol: float = 0.25) -> None:
    """Median error ratios between N and 2N close to 4."""
    med = np.median(errors, axis=1)
    ratios = med[:-1] / med[1:]
    assert np.all(np.abs(ratios - 4) < 4 * tol), ratios


def _fields(n: int, b_max: float, dim: int, seed: int) -> np.ndarray:
    """Fields uniform in the ball |B| ≤ b_max."""
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(n, dim))
    return v / np.linalg.norm(v, axis=1, keepdims=True) * b_max * rng.uniform(size=(n, 1)) ** (1 / dim)


def _rod_magnets(scene: Scene) -> list[ref.RodMagnet]:
    return [ref.RodMagnet(m.s, m.moment) for m in scene.magnets]


def test_point_magnets_inside_the_planar_robot_match_the_exact_arcs() -> None:
    scene = Scene.from_config("mag3_planar")
    u = _fields(400, 0.08, 2, seed=5)
    exact = ref.point_magnets_planar(
        L, EI, [m.s for m in scene.magnets], [m.moment for m in scene.magnets], u
    )
    assert bool(exact["converged"].all()) and bool((exact["min_eigenvalue"] > 0).all())
    tips = np.stack([exact["x_L"], np.zeros(len(u)), exact["z_L"]], axis=1)
    split = _tip_errors(scene, u, tips, (10, 20, 40))
    _assert_second_order(split)
    assert np.median(split[1]) < 2e-3
    # on the link grid (the sections not split at the magnets) the error is first order and 5x larger
    grid = scene.with_robot(split_at_loads=False)
    on_grid = _tip_errors(grid, u, tips, (20, 40))
    assert np.median(on_grid[0]) > 5 * np.median(split[1])
    assert 1.6 < np.median(on_grid[0]) / np.median(on_grid[1]) < 2.6
    # Morse labels of the continuum: tangents at the magnets (where the curvature jumps) and densely
    s = np.union1d(np.linspace(0, L, 401), exact["node_s"])
    th = torch.as_tensor(ref.arcs_theta(exact["node_s"], exact["node_angle"], s))
    t_ref = torch.stack((th.sin(), torch.zeros_like(th), th.cos()), dim=-1)
    eq = scene.solve(u)
    for strategy in ("initial", "distal"):
        agree = morse.describe(eq.tangents, strategy).count == morse.describe(t_ref, strategy).count
        assert float(agree.double().mean()) >= 0.997, strategy


def test_magnet_node_angles_are_exact_in_the_prb() -> None:
    # couples only: each joint's angle is the section moment × its span / EI, so the magnets' links carry
    # the continuum's tangent angles exactly, at any N
    scene = Scene.from_config("mag3_planar")
    u = _fields(8, 0.05, 2, seed=2)
    exact = ref.point_magnets_planar(
        L, EI, [m.s for m in scene.magnets], [m.moment for m in scene.magnets], u
    )
    for n in (3, 7, 20):
        sc = _with_joints(scene, n)
        phi = sc.solve(u).theta[..., 0].cumsum(1)  # link angles of links 1..N
        at_magnets = phi[:, torch.as_tensor(sc.magnet_links) - 1].numpy()
        assert np.abs(at_magnets - exact["node_angle"][:, 1:]).max() < 1e-10


def test_point_magnets_inside_the_spatial_robot_match_the_kirchhoff_rod() -> None:
    scene = Scene.from_config("mag3_spatial")
    u = np.array([[0.02, 0.03, -0.01], [-0.03, 0.01, 0.035], [0.0, -0.04, -0.02]])
    gj = EI / (1 + scene.robot.poisson)
    tips = np.stack([ref.kirchhoff_rod(L, EI, gj, magnets=_rod_magnets(scene), field=b)["tip"] for b in u])
    errors = _tip_errors(scene, u, tips, (10, 20, 40))
    _assert_second_order(errors)
    assert errors[1].max() < 2e-3


@pytest.mark.parametrize("planar", [True, False])
def test_magnets_inside_the_robot_in_an_epm_field_match_the_kirchhoff_rod(planar: bool) -> None:
    # field-gradient forces and couples on magnets at L/2 and L (the EPM off to the side, above the tip)
    magnets = [Magnet(L / 2, (0.0, 0.0, -3.6e-3)), Magnet(L, (0.0, 0.0, 7.2e-3))]
    robot = Robot(length=L, n_joints=20, youngs_modulus=E, outer_diameter=D, planar=planar)
    scene = Scene(robot, magnets, [DipoleField()])
    p_epm, m_epm = np.array([0.03, 0.01, 0.11]), np.array([20.0, 0.0, 90.0])
    if planar:
        p_epm[1] = m_epm[1] = 0.0
    u = np.r_[p_epm, m_epm] if not planar else np.r_[p_epm[[0, 2]], m_epm[[0, 2]]]
    rod_magnets = [ref.RodMagnet(m.s, m.moment) for m in magnets]
    r = ref.kirchhoff_rod(L, EI, EI / 1.5, magnets=rod_magnets, source=(p_epm, m_epm), steps=2)
    assert r["converged"]
    errors = _tip_errors(scene, u[None], r["tip"][None], (10, 20, 40))
    _assert_second_order(errors, tol=0.15)
    assert errors[1, 0] < 2e-3


def _rod_tendons(scene: Scene, u: np.ndarray) -> list[ref.RodTendon]:
    out = []
    for load, tension in zip(scene.loads, u, strict=False):
        assert isinstance(load, Tendon)
        disks = tuple(load.disk_positions(scene.length)) if load.routing == "disks" else None
        out.append(ref.RodTendon(float(tension), load.offset, load.psi, load.end(scene.length), disks))
    return out


def test_two_segment_tdcr_matches_the_kirchhoff_rod() -> None:
    scene = Scene.from_config("tdcr_2seg")
    u = np.random.default_rng(3).uniform(0, 4, size=(12, 6))
    gj = scene.ei_ref / (1 + scene.robot.poisson)
    tips = np.stack(
        [ref.kirchhoff_rod(scene.length, scene.ei_ref, gj, tendons=_rod_tendons(scene, x))["tip"] for x in u]
    )
    errors = _tip_errors(scene, u, tips, (10, 20, 40))
    _assert_second_order(errors, tol=0.1)
    assert np.median(errors[1]) < 2e-3 and errors[1].max() < 2e-3
    # routed parallel to the backbone a tendon-only robot is convex: one Newton solve, no ramp
    assert scene.convex and bool((scene.intensity(torch.as_tensor(u)) == 0).all())


def test_tendons_with_a_tip_force_match_the_kirchhoff_rod() -> None:
    base = Scene.from_config("tdcr_2seg")
    scene = Scene(base.robot, [], [*base.loads, TipForce()])
    u = np.array(
        [[3.0, 0.0, 0.5, 0.0, 2.0, 0.0, 0.1, -0.05, 0.0], [0.0, 2.5, 0.0, 1.5, 0.0, 1.0, 0.0, 0.1, -0.2]]
    )
    gj = base.ei_ref / (1 + base.robot.poisson)
    tips = []
    for x in u:
        r = ref.kirchhoff_rod(
            base.length, base.ei_ref, gj, tendons=_rod_tendons(base, x[:6]), tip_force=x[6:], steps=2
        )
        assert r["converged"]
        tips.append(r["tip"])
    errors = _tip_errors(scene, u, np.stack(tips), (10, 20, 40))
    _assert_second_order(errors, tol=0.15)
    assert errors[1].max() < 2e-3


def test_disk_routing_matches_the_kirchhoff_rod_with_disks() -> None:
    scene = Scene(
        Robot(length=L, n_joints=20, youngs_modulus=E, outer_diameter=D),
        [],
        [Tendon(8e-4, routing="disks", disks=5)],
    )
    r = ref.kirchhoff_rod(L, EI, EI / 1.5, tendons=_rod_tendons(scene, np.array([0.01])), steps=2)
    assert r["converged"]
    # straight between disks the tendon cuts the arc's corners, which adds a curvature-increasing couple:
    # it bends further than routed parallel to the backbone
    arc = ref.tendon_arc(0.01, 8e-4, EI, L)
    assert r["tip"][0] > 1.05 * arc["x_L"]
    errors = _tip_errors(scene, np.array([[0.01]]), r["tip"][None], (10, 20, 40))
    _assert_second_order(errors, tol=0.15)


def test_kirchhoff_rod_reproduces_the_exact_references() -> None:
    # exact arcs of point magnets, the tendon arc, the Bisshopp–Drucker elastica: same rod, other codes
    m = 1.8e-3
    s, mu = [L / 3, 2 * L / 3, L], [(0, 0, m), (0, 0, -m), (0, 0, m)]
    arcs = ref.point_magnets_planar(L, EI, s, mu, [[0.03, -0.02]])
    rod = ref.kirchhoff_rod(
        L, EI, magnets=[ref.RodMagnet(a, b) for a, b in zip(s, mu, strict=True)], field=(0.03, 0.0, -0.02)
    )
    assert math.hypot(rod["tip"][0] - arcs["x_L"][0], rod["tip"][2] - arcs["z_L"][0]) < 1e-10 * L
    arc = ref.tendon_arc(0.02, 8e-4, EI, L)
    for method in ("auto", "shooting"):
        t = ref.kirchhoff_rod(L, EI, tendons=[ref.RodTendon(0.02, 8e-4, 0.0, L)], method=method)
        assert math.hypot(t["tip"][0] - arc["x_L"], t["tip"][2] - arc["z_L"]) < 1e-10 * L
    ela = ref.elastica_tip_force(2.0, math.pi / 2)
    f = ref.kirchhoff_rod(L, EI, tip_force=(2.0 * EI / L**2, 0.0, 0.0))
    assert math.hypot(f["tip"][0] / L - ela["x_L"], f["tip"][2] / L - ela["z_L"]) < 1e-9


def test_reference_inputs_are_checked() -> None:
    with pytest.raises(ValueError, match="strictly increasing"):
        ref.point_magnets_planar(L, EI, [L / 2, L / 3], [(0, 1e-3), (0, 1e-3)], [[0.01, 0.0]])
    with pytest.raises(ValueError, match="moments must have shape"):
        ref.point_magnets_planar(L, EI, [L / 2], [(0, 1e-3), (0, 1e-3)], [[0.01, 0.0]])
    with pytest.raises(ValueError, match=r"tendons\[0\]"):
        ref.kirchhoff_rod(L, EI, tendons=[ref.RodTendon(0.01, 8e-4, 0.0, 2 * L)])
    with pytest.raises(ValueError, match="method"):
        ref.kirchhoff_rod(L, EI, method="magic")


def test_tendon_inputs_are_checked() -> None:
    with pytest.raises(ValueError, match=r"Tendon\.routing"):
        Tendon(8e-4, routing="pulleys")
    with pytest.raises(ValueError, match=r"Tendon\.disks"):
        Tendon(8e-4, routing="disks")
    with pytest.raises(ValueError, match=r"Tendon\.disks"):
        Tendon(8e-4, disks=10)
    with pytest.raises(ValueError, match=r"Tendon\.disks"):
        Tendon(8e-4, routing="disks", disks=[0.02, 0.01])
    robot = Robot(length=L, n_joints=20, youngs_modulus=E, outer_diameter=D)
    with pytest.raises(ValueError, match="beyond s_end"):
        Scene(robot, [], [Tendon(8e-4, s_end=L / 2, routing="disks", disks=[0.01, 0.04])])
    with pytest.raises(ValueError, match=r"n_joints=20 is smaller than the number of elastic sections \(30"):
        Scene(robot, [], [Tendon(8e-4, routing="disks", disks=30)])
    with pytest.raises(ValueError, match="psi must be 0 or π"):
        Scene(robot, [], [Tendon(8e-4, psi=1.0)])
