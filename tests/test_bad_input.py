"""Bad input gets a clear ValueError naming the offending field."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from morphnet.physics.loads import DipoleField, Tendon, UniformField
from morphnet.physics.robot import Magnet, Robot
from morphnet.physics.scene import Scene
from tests.conftest import D, E, L, tip_magnet_scene


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_actuation_names_the_component(bad: float) -> None:
    scene = tip_magnet_scene(5)
    with pytest.raises(ValueError, match=r"B_z.*sample 1"):
        scene.solve(np.array([[0.01, 0.0], [0.0, bad]]))


def test_wrong_actuation_width() -> None:
    with pytest.raises(ValueError, match=r"shape \(B, 2\).*B_x"):
        tip_magnet_scene(5).solve(np.zeros((3, 3)))


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"EI": -1.0}, "EI"),
        ({"EI": 0.0}, "EI"),
        ({"EI": lambda s: np.where(s > 0.02, -1.0, 1.0)}, "EI"),
        ({"EI": 1e-6, "GJ": -1.0, "planar": False}, "GJ"),
        ({"youngs_modulus": -1e6, "outer_diameter": D}, "youngs_modulus"),
        ({"youngs_modulus": E, "outer_diameter": D, "inner_diameter": 3e-3}, "inner_diameter"),
        ({"EI": 1e-6, "layout": "chebyshev"}, "layout"),
    ],
)
def test_bad_stiffness_and_material(kwargs: dict, field: str) -> None:
    with pytest.raises(ValueError, match=field):
        Scene(Robot(length=L, n_joints=5, **kwargs))


@pytest.mark.parametrize("n", [0, -3])
def test_too_few_joints(n: int) -> None:
    with pytest.raises(ValueError, match="n_joints"):
        Robot(length=L, n_joints=n, EI=1e-6)


@pytest.mark.parametrize("s", [0.0, -0.01, 1.01 * L])
def test_magnet_outside_the_robot(s: float) -> None:
    with pytest.raises(ValueError, match=r"(magnets\[0\]|Magnet)\.s"):
        Scene(Robot(length=L, n_joints=5, EI=1e-6), [Magnet(s, (0, 0, 1e-3))], [UniformField()])


def test_bad_magnet_fields() -> None:
    with pytest.raises(ValueError, match=r"Magnet\.moment"):
        Magnet(L, (0, 0, math.nan))
    with pytest.raises(ValueError, match=r"Magnet\.mass"):
        Magnet(L, (0, 0, 1e-3), mass=-1.0)
    with pytest.raises(ValueError, match=r"magnets\[0\] segment"):
        Scene(Robot(length=L, n_joints=5, EI=1e-6), [Magnet(L, (0, 0, 1e-3), length=2e-3)])


def test_negative_tension_and_epm_too_close() -> None:
    tendon = Scene(Robot(length=L, n_joints=5, EI=1e-6), [], [Tendon(8e-4)])
    with pytest.raises(ValueError, match=r"T: tendon tension"):
        tendon.solve(np.array([[-0.1]]))
    epm = Scene(
        Robot(length=L, n_joints=5, EI=1e-6), [Magnet(L, (0, 0, 1e-3))], [DipoleField(min_distance=0.08)]
    )
    with pytest.raises(ValueError, match=r"p_x\.\.p_z.*min_distance"):
        epm.solve(np.array([[0.0, 0.05, 0.0, 100.0]]))


def test_bad_theta0_and_options() -> None:
    scene = tip_magnet_scene(5)
    with pytest.raises(ValueError, match="theta0 must have shape"):
        scene.solve(np.zeros((1, 2)), theta0=torch.zeros(1, 4, 1))
    with pytest.raises(ValueError, match="theta0 must be finite"):
        scene.solve(np.zeros((1, 2)), theta0=torch.full((1, 5, 1), math.nan))
    with pytest.raises(ValueError, match="method"):
        scene.solve(np.zeros((1, 2)), method="shooting")
    with pytest.raises(TypeError):
        scene.solve(np.zeros((1, 2)), tolerance=1e-3)


def _base_config() -> dict:
    return {
        "name": "t",
        "robot": {"length": L, "n_joints": 5, "youngs_modulus": E, "outer_diameter": D},
        "magnets": [{"s_rel": 1.0, "moment": [0, 0, 1e-3]}],
        "loads": [{"type": "uniform_field", "max_magnitude": 0.02}],
    }


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda c: c.update(colour="red"), r"scene: unknown key 'colour'"),
        (lambda c: c["robot"].update(lenght=0.05), r"scene.robot: unknown key 'lenght'"),
        (lambda c: c["magnets"][0].update(strength=1), r"scene.magnets\[0\]: unknown key 'strength'"),
        (lambda c: c["loads"][0].update(max_magnitud=1), r"scene.loads\[0\]: unknown key 'max_magnitud'"),
        (lambda c: c["loads"][0].update(type="laser"), r"scene.loads\[0\].type: unknown load 'laser'"),
        (lambda c: c["robot"].update(n_joints=0), r"scene.robot: .*n_joints"),
        (lambda c: c["magnets"][0].update(s_rel=1.5), r"scene: magnets\[0\].s"),
        (lambda c: c["magnets"][0].update(s=0.01), r"scene.magnets\[0\]: give exactly one"),
    ],
)
def test_unknown_or_bad_config_keys(edit, message: str) -> None:
    cfg = _base_config()
    edit(cfg)
    with pytest.raises(ValueError, match=message):
        Scene.from_config(cfg)


def test_unknown_scene_name() -> None:
    with pytest.raises(ValueError, match=r"unknown scene 'mag4'.*mag3_planar"):
        Scene.from_config("mag4")


def _raise(s: np.ndarray) -> np.ndarray:
    raise RuntimeError("table lookup failed")


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"EI": -1.0}, r"Robot\.EI must be positive"),
        ({"EI": math.nan}, r"Robot\.EI must be positive"),
        ({"EI": math.inf}, r"Robot\.EI must be positive"),
        ({"EI": [1e-6, 2e-6]}, r"Robot\.EI must .*n_joints=5 entries, got shape \(2,\)"),
        ({"EI": "stiff"}, r"Robot\.EI must be numbers"),
        ({"EI": lambda s: np.where(s > 0.02, -1.0, 1.0)}, r"Robot\.EI must be positive"),
        ({"EI": lambda s: np.ones(3)}, r"Robot\.EI\(s\) must return one value per arc length"),
        ({"EI": _raise}, r"Robot\.EI\(s\) failed.*RuntimeError: table lookup failed"),
        ({"EI": 1e-6, "GJ": -1.0, "planar": False}, r"Robot\.GJ must be positive"),
        ({"EI": 1e-6, "GJ": [1e-6] * 4, "planar": False}, r"Robot\.GJ must .*n_joints=5"),
        ({"youngs_modulus": math.nan, "outer_diameter": D}, r"Robot\.youngs_modulus"),
        ({"youngs_modulus": E, "outer_diameter": 0.0}, r"Robot\.outer_diameter"),
        ({"EI": 1e-6, "outer_diameter": -D}, r"Robot\.outer_diameter"),
        ({"youngs_modulus": E, "outer_diameter": D, "inner_diameter": D}, r"Robot\.inner_diameter"),
        ({"youngs_modulus": E, "outer_diameter": D, "inner_diameter": math.nan}, r"Robot\.inner_diameter"),
        ({"youngs_modulus": E}, "needs EI or"),
        ({"EI": 1e-6, "poisson": 0.7}, r"Robot\.poisson"),
        ({"EI": 1e-6, "poisson": math.nan}, r"Robot\.poisson"),
        ({"EI": 1e-6, "density": -1.0}, r"Robot\.density"),
        ({"EI": 1e-6, "density": 1100.0}, r"Robot\.density needs outer_diameter"),
        ({"EI": 1e-6, "precurvature": math.nan}, r"Robot\.precurvature must be finite"),
        ({"EI": 1e-6, "precurvature": (1.0, 2.0)}, r"Robot\.precurvature must be a scalar.*shape \(2,\)"),
        ({"EI": 1e-6, "precurvature": np.ones(5), "planar": False}, r"Robot\.precurvature must be"),
        ({"EI": 1e-6, "precurvature": (1.0, 5.0, 0.0)}, r"Robot\.precurvature: a planar robot"),
        ({"EI": 1e-6, "precurvature": lambda s: np.ones((s.size, 2))}, r"Robot\.precurvature must be"),
        ({"EI": 1e-6, "layout": "chebyshev"}, r"Robot\.layout"),
        ({"EI": 1e-6, "planar": "yes"}, r"Robot\.planar"),
    ],
)
def test_robot_checks_every_field_at_construction(kwargs: dict, field: str) -> None:
    with pytest.raises(ValueError, match=field):
        Robot(length=L, n_joints=5, **kwargs)  # no Scene needed: the Robot itself refuses


@pytest.mark.parametrize(("length", "n"), [(-L, 5), (math.nan, 5), (L, 2.5), (L, True)])
def test_robot_length_and_joint_count(length: float, n: int) -> None:
    with pytest.raises(ValueError, match=r"Robot\.(length|n_joints)"):
        Robot(length=length, n_joints=n, EI=1e-6)


@pytest.mark.parametrize("planar", [True, False])
def test_valid_profiles_are_accepted_and_per_joint_stiffness_solves(planar: bool) -> None:
    """Per-joint EI equal to the rod's EI gives the tip angle of θ = β sin(φ − θ) (exact for any N)."""
    from morphnet.bench.prb import EI, M_TIP, field_for
    from morphnet.references import tip_magnet_continuation_angle

    for kw in (
        {"EI": np.full(5, EI)},
        {"EI": lambda s: np.full_like(s, EI), "GJ": EI / 1.5},
        {"EI": EI, "precurvature": lambda s: np.zeros((s.size, 3)) if not planar else np.zeros(s.size)},
        {"EI": EI, "precurvature": np.zeros((5, 3))},
    ):
        Robot(length=L, n_joints=5, planar=planar, **kw)
    robot = Robot(length=L, n_joints=5, EI=np.full(5, EI), planar=planar)
    assert robot.nominal_EI == pytest.approx(EI) and robot.compliant_EI == pytest.approx(EI)
    scene = Scene(robot, [Magnet(L, (0, 0, M_TIP))], [UniformField()])
    beta, phi = 2.0, math.radians(120)
    eq = scene.solve(field_for(beta, phi, planar))
    t = eq.tangents[0, -1].double()
    assert float(torch.atan2(t[0], t[2])) == pytest.approx(tip_magnet_continuation_angle(beta, phi), abs=1e-9)
