"""Properties that need no reference (docs/physics.md §7.6) and batch/loop equivalence."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from morphnet.physics.config import list_scenes
from morphnet.physics.loads import TipForce, UniformField
from morphnet.physics.robot import Magnet, Robot
from morphnet.physics.scene import Scene
from tests.conftest import D, E, L, rod


def _mag3(planar: bool, scale_e: float = 1.0, scale_m: float = 1.0) -> Scene:
    robot = Robot(length=L, n_joints=12, youngs_modulus=E * scale_e, outer_diameter=D, planar=planar)
    m = 1.8e-3 * scale_m
    magnets = [Magnet(L / 3, (0, 0, m)), Magnet(2 * L / 3, (0, 0, -m)), Magnet(L, (0, 0, m))]
    return Scene(robot, magnets, [UniformField()])


def test_rotation_about_the_base_axis_rotates_the_equilibrium(rng: np.random.Generator) -> None:
    scene = _mag3(planar=False)
    u = rng.normal(size=(16, 3)) * 0.012
    gamma = 0.7
    rz = np.array([[math.cos(gamma), -math.sin(gamma), 0], [math.sin(gamma), math.cos(gamma), 0], [0, 0, 1]])
    eq = scene.solve(u)
    eq_rot = scene.solve(u @ rz.T)
    assert bool(eq.converged.all() and eq_rot.converged.all())
    rotated = eq.positions.numpy() @ rz.T
    assert np.abs(rotated - eq_rot.positions.numpy()).max() < 1e-10 * L


def test_flipping_moments_and_field_changes_nothing(rng: np.random.Generator) -> None:
    u = rng.normal(size=(16, 2)) * 0.015
    eq = _mag3(True).solve(u)
    flipped = _mag3(True, scale_m=-1.0).solve(-u)
    assert torch.allclose(eq.theta, flipped.theta, atol=1e-11)


def test_results_depend_only_on_dimensionless_groups(rng: np.random.Generator) -> None:
    u = rng.normal(size=(16, 2)) * 0.015
    eq = _mag3(True).solve(u)
    # 3× stiffer robot in a 3× stronger field: same β, same shape
    stiff = _mag3(True, scale_e=3.0).solve(3 * u)
    assert torch.allclose(eq.theta, stiff.theta, atol=1e-11)
    # twice as long and 2³× stiffer under a 2× larger tip force: same α = FL²/EI, shape scales with L
    small = Scene(rod(10), [], [TipForce()]).solve(np.array([[1e-4, -2e-4]]))
    big_robot = Robot(length=2 * L, n_joints=10, youngs_modulus=8 * E, outer_diameter=D)
    big = Scene(big_robot, [], [TipForce()]).solve(np.array([[2e-4, -4e-4]]))
    assert torch.allclose(small.theta, big.theta, atol=1e-11)
    assert torch.allclose(2 * small.positions, big.positions, atol=1e-12)


def test_planar_scene_equals_spatial_scene_with_in_plane_load(rng: np.random.Generator) -> None:
    u = rng.normal(size=(12, 2)) * 0.015
    planar = _mag3(True).solve(u)
    spatial = _mag3(False).solve(np.column_stack((u[:, 0], np.zeros(len(u)), u[:, 1])))
    assert bool(planar.converged.all() and spatial.converged.all())
    assert spatial.theta[..., [0, 2]].abs().max() < 1e-12  # no out-of-plane bending, no torsion
    assert torch.allclose(spatial.theta[..., 1:2], planar.theta, atol=1e-10)
    assert torch.allclose(spatial.positions, planar.positions, atol=1e-12)


def test_batched_solve_equals_per_sample_loop_and_chunking(rng: np.random.Generator) -> None:
    scene = _mag3(True)
    u = rng.normal(size=(24, 2)) * 0.02
    batched = scene.solve(u)
    chunked = scene.solve(u, chunk_size=5)
    single = [scene.solve(u[i : i + 1]) for i in range(len(u))]
    loop_theta = torch.cat([s.theta for s in single])
    assert torch.allclose(batched.theta, loop_theta, atol=1e-12)
    assert torch.equal(batched.theta, chunked.theta)
    assert torch.equal(batched.status, chunked.status)


def test_reported_stable_equilibria_are_stationary_minima(rng: np.random.Generator) -> None:
    scene = _mag3(False)
    u = rng.normal(size=(32, 3)) * 0.015
    eq = scene.solve(u)
    stable = eq.stable
    assert bool(stable.any())
    grad = scene.gradient(eq.theta[stable], u[stable.numpy()])
    assert float(grad.abs().max()) < 1e-9 * scene.energy_scale
    h = scene.hessian(eq.theta[stable], u[stable.numpy()])
    assert bool((torch.linalg.eigvalsh(h)[:, 0] > 0).all())


def test_results_are_bit_identical_whatever_the_batch_composition() -> None:
    """Datasets must not depend on chunking: no batch-size dependent BLAS paths or pow() rounding."""
    from morphnet.physics.config import load_scene_config
    from morphnet.physics.feasible import random_actuations

    # odd joint counts on purpose (7 → n = 7 or 21 unknowns: unaligned LAPACK batches); the tendon
    # scene keeps N = 20 (coarser chains zig-zag under tendon compression, see Tendon)
    for name, n in (
        ("mag3_planar", 7),
        ("mag3_spatial", 7),
        ("epm_planar", 7),
        ("mag3_planar_gravity", 7),
        ("tendon_spatial", 20),
    ):
        cfg = load_scene_config(name)
        cfg["robot"]["n_joints"] = n
        scene = Scene.from_config(cfg)
        u = random_actuations(*scene.bounds, scene.field_max, 9, np.random.default_rng(3))
        whole = scene.solve(u)
        assert bool(whole.converged.all()), name
        for chunk in (1, 4):
            part = scene.solve(u, chunk_size=chunk)
            for field in ("theta", "residual", "min_eigenvalue", "iterations", "status"):
                assert torch.equal(getattr(whole, field), getattr(part, field)), (name, chunk, field)
        shuffled = scene.solve(u[::-1].copy())
        assert torch.equal(whole.theta, shuffled.theta.flip(0)), name


def test_joint_split_is_a_function_of_the_section_ratios() -> None:
    """Scaling a robot (lengths and magnet positions, in floating point) never changes how its joints are
    shared among the sections; equal sections share from the ends inwards (symmetric where possible)."""
    factors = np.random.default_rng(7).uniform(0.1, 10.0, 200)
    for n in (10, 20, 21, 40):
        ref = None
        for f in (1.0, 0.37, *factors):
            length = L * f
            robot = Robot(length=length, n_joints=n, youngs_modulus=E, outer_diameter=D * f, planar=True)
            magnets = [Magnet(length / 3, (0, 0, 1e-3)), Magnet(2 * length / 3, (0, 0, -1e-3))]
            scene = Scene(robot, magnets, [])
            s = np.asarray(scene.discretisation.joint_s) / length
            if ref is None:
                ref = s
                counts = [int(((s > a / 3) & (s < (a + 1) / 3)).sum()) for a in range(3)]
                assert counts == counts[::-1] or counts[-1] == max(counts), (n, counts)
            np.testing.assert_allclose(s, ref, rtol=0, atol=1e-12, err_msg=f"N = {n}, scale {f}")


def test_tie_break_only_at_exact_symmetry() -> None:
    """A field anti-parallel to the rest tangent: from rest the robot turns toward the side B_x points,
    however small |B_x| is against |B|; only B_x = 0 exactly falls to the documented tie-break (+x)."""
    robot = Robot(length=L, n_joints=12, youngs_modulus=E, outer_diameter=D, planar=True)
    scene = Scene(robot, [Magnet(L, (0, 0, 1.8e-3))], [UniformField()])
    bx = [-3e-16, 3e-16, -1e-18, 1e-13, 0.0]
    eq = scene.solve([[b, -0.03] for b in bx])
    assert bool(eq.converged.all())
    tip_x = eq.positions[:, -1, 0].numpy() / L
    assert np.all(np.abs(tip_x) > 0.5)  # bent: the straight state is unstable at this field
    np.testing.assert_array_equal(np.sign(tip_x), [-1, 1, -1, 1, 1])


def test_default_rule_follows_the_branch_from_rest_where_a_fine_ramp_does() -> None:
    """Two actuations whose coarse ramp used to land on another branch than the quasi-static one: an EPM
    scene built spatial (the planar answer stays stable in 3-D along a fine ramp of the moment) and the planar
    EPM scene at N = 320 (N = 20, 160 and 640 agree)."""
    from morphnet.physics.config import load_scene_config
    from morphnet.tracing.trace import trace

    cfg = load_scene_config("epm_planar")
    cfg["robot"]["planar"] = False
    cfg["loads"][0].pop("position_bounds")
    spatial = Scene.from_config(cfg)
    p = torch.tensor([-0.08616843678087183, 0.0, 0.19408790261010606], dtype=torch.float64)
    m = torch.tensor([84.73578685265153, 0.0, -5.019905234277175], dtype=torch.float64)
    ramp = torch.stack([torch.cat([p, m * s]) for s in torch.linspace(1e-3, 1.0, 100, dtype=torch.float64)])
    fine = trace(spatial, ramp[None])
    assert not bool(fine.jumped.any()) and bool(fine.stable[0, -1])
    eq = spatial.solve(ramp[-1:])
    assert bool(eq.converged[0])
    torch.testing.assert_close(eq.positions[0, -1], fine.positions[0, -1, -1], atol=1e-9 * L, rtol=0)
    planar = Scene.from_config("epm_planar")
    u = [[0.0080109158034056, 0.1296612609368701, -79.4454973474489, -37.88601330161174]]
    tips = [planar.with_robot(n_joints=n).solve(u).positions[0, -1] for n in (20, 320)]
    assert float((tips[0] - tips[1]).abs().max()) < 1e-3 * planar.length


@pytest.mark.parametrize("name", list_scenes())
def test_default_rule_lands_where_a_fine_ramp_from_rest_does(name: str) -> None:
    """On every shipped scene: where a fine quasi-static ramp from rest meets no fold, the default rule's
    equilibrium is its end point (the branch the rule promises)."""
    from morphnet.physics.feasible import random_actuations
    from morphnet.tracing.paths import line
    from morphnet.tracing.trace import trace

    scene = Scene.from_config(name)
    u = torch.as_tensor(random_actuations(*scene.bounds, scene.field_max, 6, np.random.default_rng(11)))
    start = torch.zeros_like(u)
    epm = scene.actuation_slices().get("DipoleField")
    if epm is not None:  # the ramp keeps the magnet where it is and turns its moment up
        position = slice(epm.start, epm.start + (epm.stop - epm.start) // 2)
        start[:, position] = u[:, position]
    ramp = trace(scene, line(start, u, 24))
    smooth = ~ramp.jumped.any(1) & ramp.stable[:, -1]
    assert int(smooth.sum()) >= 3, name
    eq = scene.solve(u)
    gap = (eq.theta - ramp.theta[:, -1]).abs().amax((-1, -2))
    assert float(gap[smooth].max()) < 1e-7, (name, gap)
