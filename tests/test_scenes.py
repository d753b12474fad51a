"""The shipped scene catalogue: each builds, names its actuation, and solves random admissible inputs."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from morphnet.physics.config import list_scenes, load_scene_config
from morphnet.physics.scene import Scene

EXPECTED = {
    "tip_magnet_planar": ("B_x", "B_z"),
    "mag3_planar": ("B_x", "B_z"),
    "mag3_spatial": ("B_x", "B_y", "B_z"),
    "mag3_planar_gravity": ("B_x", "B_z"),
    "epm_planar": ("p_x", "p_z", "m_x", "m_z"),
    "tendon_spatial": ("T_1", "T_2", "T_3"),
    "tdcr_2seg": ("T1", "T2", "T3", "T4", "T5", "T6"),
}


def test_catalogue_is_complete() -> None:
    assert set(EXPECTED) <= set(list_scenes())


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_scene_builds_and_solves(name: str) -> None:
    scene = Scene.from_config(name)
    assert scene.actuation_names == EXPECTED[name]
    assert scene.actuation_dim == len(EXPECTED[name])
    assert scene.dof == (1 if "planar" in name else 3)
    lo, hi = scene.bounds
    assert np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))
    u = np.random.default_rng(0).uniform(lo, hi, size=(24, scene.actuation_dim))
    eq = scene.solve(u)
    assert float(eq.converged.double().mean()) == 1.0
    assert bool(torch.isfinite(eq.positions).all())
    assert eq.positions.shape == (24, scene.n_joints + 2, 3)
    assert eq.tangents.shape == (24, scene.n_joints + 1, 3)
    assert eq.frames.shape == (24, scene.n_joints + 1, 3, 3)
    assert torch.allclose(
        eq.positions[:, -1].norm(dim=-1).max(), torch.tensor(scene.length, dtype=torch.float64), rtol=0.5
    )


def test_mapping_and_name_give_the_same_scene() -> None:
    a = Scene.from_config("mag3_planar")
    b = Scene.from_config(load_scene_config("mag3_planar"))
    u = np.array([[0.01, -0.02]])
    assert torch.equal(a.solve(u).theta, b.solve(u).theta)


def test_planar_scene_has_one_dof_per_joint_and_no_gravity_unless_set() -> None:
    scene = Scene.from_config("mag3_planar")
    assert scene.dof == 1 and not scene.has_fixed_loads
    assert Scene.from_config("mag3_planar_gravity").has_fixed_loads


def test_one_load_object_serves_several_scenes() -> None:
    # a bound load holds its scene's discretisation: scenes bind copies, never the caller's object

    base = Scene.from_config("mag3_planar_gravity")
    coarse, fine = (base.with_robot(n_joints=n) for n in (10, 40))
    u = np.array([[0.02, -0.01]])
    fresh = Scene.from_config(
        {
            **load_scene_config("mag3_planar_gravity"),
            "robot": {**load_scene_config("mag3_planar_gravity")["robot"], "n_joints": 10},
        }
    )
    assert torch.equal(coarse.solve(u).theta, fresh.solve(u).theta)
    assert fine.solve(u).theta.shape == (1, 40, 1)
