"""Analytic gradients and Hessians of every load against central finite differences."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from morphnet.physics.loads import DipoleField, Gravity, Tendon, TipForce, UniformField
from morphnet.physics.robot import Magnet, Robot
from morphnet.physics.scene import Scene
from tests.conftest import D, E, L

MAGNETS = [
    Magnet(L / 3, (0.0, 0.0, 1.8e-3), mass=1e-5),
    Magnet(0.6 * L, (1e-3, 5e-4, -1.8e-3), mass=1e-5),
    Magnet(L, (0.0, 0.0, 1.8e-3), mass=1e-5),
]


def _loads(planar: bool) -> list[tuple[list, np.ndarray]]:
    n = 2 if planar else 3
    return [
        ([UniformField()], np.array([0.02, -0.01, 0.015][:n] if not planar else [0.02, 0.015])),
        ([TipForce()], np.array([1e-3, 2e-3] if planar else [1e-3, -5e-4, 2e-3])),
        ([Gravity((-5.0, 0.0, -8.0))], np.zeros(0)),
        (
            [DipoleField()],
            np.array([0.05, 0.09, 40.0, 90.0] if planar else [0.05, -0.03, 0.09, 40.0, 20.0, 90.0]),
        ),
        (
            [Tendon(8e-4, 0.0)] if planar else [Tendon(8e-4, a) for a in (0.0, 2.1, 4.2)],
            np.array([0.05] if planar else [0.05, 0.02, 0.04]),
        ),
        (
            [UniformField(), TipForce()],
            np.array([0.02, 0.01, 1e-3, 0.0] if planar else [0.02, 0.0, 0.01, 1e-3, 0.0, 0.0]),
        ),
    ]


def _fd_check(scene: Scene, u: np.ndarray, scale: float = 0.3) -> None:
    gen = torch.Generator().manual_seed(7)
    theta = torch.randn(2, scene.n_joints, scene.dof, dtype=torch.float64, generator=gen) * scale
    ui = scene.internal_actuation(scene.check_actuation(np.broadcast_to(u, (2, u.size))))
    _, grad, hess = scene.evaluate(theta, ui, 2)
    assert grad is not None and hess is not None
    dense = hess.dense()
    n = scene.n_joints * scene.dof
    eps = 1e-6
    g_fd = torch.zeros_like(grad)
    h_fd = torch.zeros_like(dense)
    for k in range(n):
        step = torch.zeros(n, dtype=torch.float64)
        step[k] = eps
        step = step.reshape(scene.n_joints, scene.dof)
        ep, gp, _ = scene.evaluate(theta + step, ui, 1)
        em, gm, _ = scene.evaluate(theta - step, ui, 1)
        g_fd[:, k] = (ep - em) / (2 * eps)
        h_fd[:, :, k] = (gp - gm) / (2 * eps)
    assert (grad - g_fd).abs().max() <= 1e-7 * max(1.0, float(grad.abs().max()))
    assert (dense - h_fd).abs().max() <= 1e-6 * max(1.0, float(dense.abs().max()))
    assert torch.allclose(dense, dense.transpose(-1, -2), atol=1e-10 * float(dense.abs().max()))


@pytest.mark.parametrize("planar", [True, False])
@pytest.mark.parametrize("case", range(6))
def test_gradient_and_hessian_match_finite_differences(planar: bool, case: int) -> None:
    loads, u = _loads(planar)[case]
    robot = Robot(length=L, n_joints=5, youngs_modulus=E, outer_diameter=D, planar=planar, density=1100.0)
    _fd_check(Scene(robot, MAGNETS, loads), u)


@pytest.mark.parametrize("planar", [True, False])
@pytest.mark.parametrize("routing", ["parallel", "disks"])
def test_tendon_routings_with_a_tip_force_match_finite_differences(planar: bool, routing: str) -> None:
    # a segment tendon ending inside the robot and one to the tip (disks: 3 and 2 disks), plus a tip force
    angles = (0.0, np.pi) if planar else (0.3, 2.5)
    disks = (3, 2) if routing == "disks" else (None, None)
    ends = (0.6 * L, None)
    tendons = [
        Tendon(8e-4, a, s_end=e, routing=routing, disks=d)
        for a, e, d in zip(angles, ends, disks, strict=True)
    ]
    robot = Robot(length=L, n_joints=8, youngs_modulus=E, outer_diameter=D, planar=planar)
    force = [2e-3, 1e-3] if planar else [2e-3, -1e-3, 1e-3]
    _fd_check(Scene(robot, [], [*tendons, TipForce()]), np.array([0.05, 0.03, *force]))


@pytest.mark.parametrize("planar", [True, False])
@pytest.mark.parametrize("layout", ["uniform", "gauss"])
def test_derivatives_with_precurvature_and_rigid_magnet(planar: bool, layout: str) -> None:
    robot = Robot(
        length=L,
        n_joints=6,
        EI=lambda s: 7.85e-7 * (1 + 20 * s),
        planar=planar,
        layout=layout,
        precurvature=5.0 if planar else (2.0, 5.0, 1.0),
    )
    magnets = [Magnet(0.5 * L, (1e-3, 0.0, 1.8e-3), length=4e-3), Magnet(L, (0, 0, 1.8e-3))]
    n = 2 if planar else 3
    _fd_check(
        Scene(robot, magnets, [UniformField(), DipoleField()]),
        np.r_[np.full(n, 0.01), [0.04] * (n - 1) + [0.1], [30.0] * n],
    )


def test_public_energy_units_and_gradient_consistency() -> None:
    scene = Scene(Robot(length=L, n_joints=4, EI=2e-6), [Magnet(L, (0, 0, 2e-3))], [UniformField()])
    theta = torch.tensor([[[0.1], [0.2], [-0.05], [0.3]]], dtype=torch.float64)
    u = np.array([[0.0, 0.0]])
    # elastic energy only: ½ Σ (EI/l) θ² in joules
    expected = 0.5 * (2e-6 / (L / 4)) * float((theta**2).sum())
    assert float(scene.energy(theta, u)) == pytest.approx(expected, rel=1e-14)
    assert torch.allclose(scene.gradient(theta, u), (2e-6 / (L / 4)) * theta, rtol=1e-14)


@pytest.mark.parametrize("planar", [True, False])
@pytest.mark.parametrize("case", [0, 1, 2, 3, 4])
def test_derivatives_with_the_gauss_layout(planar: bool, case: int) -> None:
    # zero-length links at the clamp, at the magnets and at the tip; a three-node piece (odd link count);
    # case 1 (a tip force, no magnets): a free tip without an end joint
    loads, u = _loads(planar)[case]
    magnets = [] if case == 1 else MAGNETS
    robot = Robot(
        length=L,
        n_joints=10,
        youngs_modulus=E,
        outer_diameter=D,
        planar=planar,
        density=1100.0,
        layout="gauss",
    )
    _fd_check(Scene(robot, magnets, loads), u)
