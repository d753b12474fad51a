"""Stiff and extreme cases: the solver converges or flags, and never returns NaN (issue: physics core §7)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from morphnet import references as ref
from morphnet.bench.stability import MAG3_SEGMENTS, output_violations, segment_profile, spread_profile
from morphnet.bench.stability import mag3_scene as _mag3
from morphnet.physics.equilibrium import Status
from morphnet.physics.loads import UniformField
from morphnet.physics.robot import Magnet, Robot
from morphnet.physics.scene import Scene
from tests.conftest import EI, M_TIP, D, E, L, field_for, tip_magnet_scene


def _no_nan(eq) -> None:
    """Finite outputs unless FAILED; converged ⇔ CONVERGED with a small residual and λ_min > 0."""
    assert output_violations(eq) == {"nonfinite_unflagged": 0, "inconsistent": 0}
    for name in ("theta", "positions", "tangents", "energy", "residual", "min_eigenvalue"):
        assert bool(torch.isfinite(getattr(eq, name)).all()), name


def test_stiffness_spread_over_eight_orders(rng: np.random.Generator) -> None:
    scene = _mag3(Robot(length=L, n_joints=20, EI=spread_profile(1e8)))  # 1e-4 … 1e4 × nominal along it
    u = rng.normal(size=(64, 2)) * 0.02
    eq = scene.solve(u)
    _no_nan(eq)
    assert float(eq.converged.double().mean()) == 1.0


def test_strong_fields_coil_past_a_full_turn() -> None:
    scene = tip_magnet_scene(40)
    betas = [10.0, 25.0, 50.0]
    eq = scene.solve(np.stack([field_for(b, 0.999 * math.pi) for b in betas]))
    _no_nan(eq)
    assert bool(eq.converged.all())
    for k, beta in enumerate(betas):
        expected = ref.tip_magnet_continuation_angle(beta, 0.999 * math.pi)
        assert float(eq.theta[k].sum()) == pytest.approx(expected, abs=1e-8)
    # a coiled equilibrium (tip past 360°) exists for strong fields: reached from a warm start
    beta, phi = 50.0, 0.999 * math.pi
    coiled = scene.solve(field_for(beta, phi)[None], theta0=torch.full((1, 40, 1), 3.2 * math.pi / 40))
    total = float(coiled.theta.sum())
    assert bool(coiled.converged.all()) and total > 2 * math.pi
    assert total == pytest.approx(beta * math.sin(phi - total), abs=1e-8)
    assert ref.tip_magnet_is_stable(total, beta, phi)


def test_antiparallel_fields_around_the_pitchfork() -> None:
    scene = tip_magnet_scene(20)
    betas = np.linspace(0.8, 1.2, 21)
    eq = scene.solve(np.stack([field_for(b, math.pi) for b in betas]))
    _no_nan(eq)
    # exactly at β = 1 the Hessian is singular: flagged, not reported stable
    at_one = int(np.argmin(np.abs(betas - 1)))
    assert not bool(eq.stable[at_one]) or float(eq.min_eigenvalue[at_one]) < 1e-6
    assert bool(eq.converged[np.abs(betas - 1) > 0.015].all())


@pytest.mark.parametrize("n", [3, 4, 50, 400])
def test_joint_counts_from_three_to_four_hundred(n: int) -> None:
    scene = _mag3(Robot(length=L, n_joints=n, youngs_modulus=E, outer_diameter=D))
    u = np.random.default_rng(n).normal(size=(16, 2)) * 0.02
    eq = scene.solve(u)
    _no_nan(eq)
    assert bool(eq.converged.all())


def test_fewer_joints_than_sections_between_point_magnets_is_an_error() -> None:
    # three point magnets split the robot into three elastic sections, each needs a joint
    with pytest.raises(ValueError, match=r"n_joints=2 is smaller than the number of elastic sections \(3"):
        _mag3(Robot(length=L, n_joints=2, youngs_modulus=E, outer_diameter=D))
    coarse = _mag3(Robot(length=L, n_joints=2, youngs_modulus=E, outer_diameter=D, split_at_loads=False))
    assert coarse.n_joints == 2


def test_spatial_with_many_joints() -> None:
    robot = Robot(length=L, n_joints=60, youngs_modulus=E, outer_diameter=D, planar=False)
    m = 1.8e-3
    scene = Scene(
        robot,
        [Magnet(L / 3, (0, 0, m)), Magnet(2 * L / 3, (m, 0, 0)), Magnet(L, (0, 0, m))],
        [UniformField()],
    )
    eq = scene.solve(np.random.default_rng(1).normal(size=(6, 3)) * 0.02)
    _no_nan(eq)
    assert bool(eq.converged.all())


def test_magnet_segments_ten_thousand_times_stiffer(rng: np.random.Generator) -> None:
    ei = segment_profile(1e4, MAG3_SEGMENTS, EI)
    robot = Robot(length=L, n_joints=100, EI=ei)
    scene = _mag3(robot)
    eq = scene.solve(rng.normal(size=(32, 2)) * 0.02)
    _no_nan(eq)
    assert bool(eq.converged.all())
    # the stiff joints barely bend
    disc = scene.discretisation
    stiff = torch.as_tensor(ei(disc.joint_s) > EI)
    assert float(eq.theta[:, stiff].abs().max()) < 1e-3


def test_rigid_magnet_segments_match_very_stiff_joints() -> None:
    robot = Robot(length=L, n_joints=40, youngs_modulus=E, outer_diameter=D)
    rigid = Scene(robot, [Magnet(L - 1e-3, (0, 0, M_TIP), length=2e-3)], [UniformField()])
    eq = rigid.solve(field_for(2.0, math.pi / 2)[None])
    assert rigid.n_joints == 40 and bool(eq.converged.all())
    assert float(rigid.discretisation.joint_s.max()) < L - 2e-3  # no joint inside the segment
    # a tip couple on an elastic length L − 2 mm: θ = β' sin(φ − θ) with β' = mB(L − 2 mm)/EI
    beta_eff = 2.0 * (L - 2e-3) / L
    assert float(eq.theta.sum()) == pytest.approx(
        ref.tip_magnet_continuation_angle(beta_eff, math.pi / 2), abs=1e-9
    )


def test_float32_inputs_and_float32_solves(rng: np.random.Generator) -> None:
    scene = _mag3(Robot(length=L, n_joints=20, youngs_modulus=E, outer_diameter=D))
    u32 = torch.as_tensor(rng.normal(size=(64, 2)) * 0.02, dtype=torch.float32)
    eq64 = scene.solve(u32)  # float32 input, float64 solve (default)
    assert eq64.theta.dtype == torch.float64
    eq32 = scene.solve(u32, dtype=torch.float32)
    _no_nan(eq32)
    assert eq32.theta.dtype == torch.float32
    agree = eq32.converged & eq64.converged
    assert float(agree.double().mean()) > 0.95
    diff = (eq32.positions.double() - eq64.positions)[agree].abs().max() / L
    assert float(diff) < 1e-4


def test_non_finite_loads_are_flagged_not_returned() -> None:
    from morphnet.physics.loads import DipoleField

    scene = Scene(
        Robot(length=L, n_joints=10, youngs_modulus=E, outer_diameter=D),
        [Magnet(L, (0, 0, 7.2e-3))],
        [DipoleField()],
    )
    # an EPM sitting exactly on the tip magnet: the field is singular there
    eq = scene.solve(np.array([[0.0, L, 0.0, 100.0], [0.0, 0.12, 0.0, 100.0]]))
    assert int(eq.status[0]) == Status.FAILED and not bool(eq.converged[0]) and not bool(eq.stable[0])
    assert bool(eq.converged[1])


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_stiff_tip_segment_ramps_by_the_compliant_matrix(dtype: torch.dtype) -> None:
    """A 2 mm tip segment 10⁸× stiffer than the matrix: the load level must read the true β_eff (not the
    arithmetic-mean EI's ~10⁻⁶), and every converged sample must be on the ramped branch."""
    from morphnet.bench.stability import compliance, tip_angle_reference
    from morphnet.bench.stability import tip_magnet_scene as segment_scene

    robot = Robot(
        length=L, n_joints=100, youngs_modulus=E, outer_diameter=D, planar=True,
        EI=segment_profile(1e8, ((L - 1e-3, 2e-3),)),
    )  # fmt: skip
    scene = segment_scene(robot)
    rng = np.random.default_rng(0)
    beta, phi = rng.uniform(0.1, 5.0, 16), rng.uniform(0.05, math.pi - 0.05, 16)
    b = beta / (M_TIP * compliance(scene))
    u = torch.as_tensor(np.stack([b * np.sin(phi), b * np.cos(phi)], 1))
    np.testing.assert_allclose(scene.intensity(u).numpy(), beta, rtol=0.05)
    eq = scene.solve(u, dtype=dtype)
    expected = np.array([tip_angle_reference(x, y) for x, y in zip(beta, phi, strict=True)])
    err = np.abs(eq.theta.double().sum((1, 2)).numpy() - expected)
    conv = eq.converged.numpy()
    assert conv.mean() >= (1.0 if dtype == torch.float64 else 0.5)
    assert err[conv].max() < (1e-10 if dtype == torch.float64 else 1e-4)
