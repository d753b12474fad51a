"""Inverse solver: objective, IFT gradients, known solutions, random feasible targets,
infeasibility, reduced vs full-space agreement, warm-start protocol, CLI."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.stats import qmc

from morphnet import inverse
from morphnet.inverse.problem import spec_rows as _spec_rows
from morphnet.inverse.target import objective_terms, residual_jacobian, residuals
from morphnet.inverse.warmstart import as_prediction, score
from morphnet.morphology import morse
from morphnet.physics.feasible import FeasibleSet
from morphnet.physics.scene import Scene
from morphnet.physics.sensitivity import forward_sensitivity, mixed_derivative
from morphnet.util.hydra import conf_dir


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    """These problems are small and overhead-bound: one intra-op thread is fastest on a shared CPU."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def planar():
    return Scene.from_config("mag3_planar")


@pytest.fixture(scope="module")
def tip():
    return Scene.from_config("tip_magnet_planar")


def beta_per_tesla(scene) -> float:
    return float(np.linalg.norm(scene.magnets[0].moment)) * scene.length / scene.robot.nominal_EI


def independently_verified(scene, u: torch.Tensor, target: inverse.Target) -> bool:
    """Re-check a returned actuation without the inverse module's code: default-rule solve + labeller."""
    eq = scene.solve(u[None])
    if not (bool(eq.converged[0]) and bool(eq.stable[0])):
        return False
    direction = target.direction
    if not isinstance(direction, str):
        v = np.asarray(direction, dtype=float).reshape(-1)
        direction = torch.as_tensor(np.array([v[0], 0.0, v[1]]) if v.size == 2 else v)
    res = morse.describe(eq.tangents, direction)
    if target.count is not None:
        return int(res.count[0]) == int(target.count) and float(res.margin[0]) >= target.margin
    s = torch.einsum("bkd,bd->bk", eq.tangents, res.direction)[0]
    for j in target.joints:
        if not bool(res.critical[0, j - 1]):
            return False
        if math.asin(min(1.0, float(min(abs(s[j - 1]), abs(s[j]))))) < target.margin:
            return False
    return True


class NearestPoolRanker:
    """Tiny stand-in surrogate for the tests: exact default-rule equilibria on a coarse Sobol pool,
    answered by the nearest pool point, in the surrogate's output structure (class probabilities per
    strategy and the per-link projections ``v·t_k`` along the initial tangent; no θ)."""

    def __init__(self, scene, n: int = 128, seed: int = 99) -> None:
        fmax = scene.field_max
        pts = qmc.Sobol(scene.actuation_dim, scramble=True, seed=seed).random(4 * n) * 2 - 1
        pts = pts[np.linalg.norm(pts, axis=1) <= 1][:n]
        self.u = torch.as_tensor(pts * fmax)
        eq = scene.solve(self.u)
        t = eq.tangents
        self.proj = t @ t.new_tensor([0.0, 0.0, 1.0])
        self.counts = {s: r.count for s, r in morse.label_all(t, ("initial", "distal")).items()}
        self.scale = fmax
        self.calls = 0

    def predict(self, u):
        self.calls += 1
        u = torch.as_tensor(u, dtype=torch.float64)
        nn = torch.cdist(u / self.scale, self.u / self.scale).argmin(-1)
        probs = {s: torch.nn.functional.one_hot(c[nn], 4).double() for s, c in self.counts.items()}
        return {"probabilities": probs, "projections": {"initial": self.proj[nn]}}


# ------------------------------------------------------------------------------------ targets
def test_target_validation(planar):
    with pytest.raises(ValueError, match="exactly one"):
        inverse.Target(joint=3, count=1)
    with pytest.raises(ValueError, match="exactly one"):
        inverse.Target()
    with pytest.raises(ValueError, match=">= 1"):
        inverse.Target(joint=0)
    with pytest.raises(ValueError, match="strategy"):
        inverse.Target(joint=3, direction="max")
    with pytest.raises(ValueError, match="non-zero"):
        inverse.Target(joint=3, direction=[0, 0, 0])
    with pytest.raises(ValueError, match="unknown key"):
        inverse.Target.from_mapping({"joint": 3, "dirction": "initial"})
    assert inverse.Target(count="S").count == 2
    assert inverse.Target.from_mapping({"joints": [3, 5], "direction": [1, 0]}).joints == [3, 5]
    with pytest.raises(ValueError, match="joint 21 > N"):
        inverse.solve(planar, inverse.Target(joint=21))
    with pytest.raises(ValueError, match="never counts"):
        inverse.solve(planar, inverse.Target(joint=20, direction="distal"))


def test_objective_sign_change_identity(planar):
    """(v·t_{i-1})(v·t_i) = a_i² − c_i²/4: J's zero of a_i is a strict sign change when c_i ≠ 0."""
    u = torch.tensor([[0.05, -0.03], [0.0, 0.07]], dtype=torch.float64)
    eq = planar.solve(u)
    spec = _spec_rows(planar, [inverse.Target(joint=9)])[0].select(torch.zeros(2, dtype=torch.long))
    terms = objective_terms(eq.tangents, spec)
    torch.testing.assert_close(terms["product"], terms["a"] ** 2 - terms["c"] ** 2 / 4)
    r = residuals(eq.tangents, spec)
    torch.testing.assert_close((r**2).sum(-1), terms["J"])


# ------------------------------------------------------------------------------------ derivatives
@pytest.mark.parametrize(
    ("name", "target", "u"),
    [
        (
            "mag3_planar",
            inverse.Target(joint=10, direction=[0.6, 0.0, 0.8], alpha=1e-3, epsilon=1e-3),
            [0.05, 0.03],
        ),
        ("mag3_planar", inverse.Target(joint=5, direction="distal", alpha=1e-3), [-0.02, 0.06]),
        ("mag3_planar", inverse.Target(count=2), [0.03, 0.06]),
        ("mag3_spatial", inverse.Target(joint=12, direction="initial", alpha=1e-3), [0.05, 0.02, 0.03]),
    ],
)
def test_reduced_gradient_matches_finite_differences(name, target, u):
    """Adjoint dJ/du against central differences of J(θ*(u)) with tight warm-started solves."""
    scene = Scene.from_config(name)
    ut = torch.tensor([u], dtype=torch.float64)
    eq = scene.solve(ut, tol=1e-13)
    spec = _spec_rows(scene, [target])[0]
    if target.count is not None:
        spec.roles = torch.where(torch.arange(20) == 9, 1.0, -1.0)[None].double()
    _, dj = inverse.objective_theta_gradient(scene, eq.theta, spec)
    grad, pd = inverse.adjoint_gradient(scene, eq.theta, ut, dj)
    assert bool(pd.all())
    fd = []
    for k in range(scene.actuation_dim):
        h = 2e-6
        vals = []
        for sgn in (1, -1):
            up = ut.clone()
            up[0, k] += sgn * h
            e = scene.solve(up, theta0=eq.theta, method="direct", tol=1e-13)
            vals.append(float(objective_terms(e.tangents, spec)["J"][0]))
        fd.append((vals[0] - vals[1]) / (2 * h))
    fd_t = torch.tensor([fd], dtype=torch.float64)
    torch.testing.assert_close(grad, fd_t, rtol=1e-5, atol=1e-6 * float(fd_t.abs().max()))
    # the forward sensitivities and the residual Jacobian give the same gradient
    sens, _ = forward_sensitivity(scene, eq.theta, ut)
    torch.testing.assert_close((dj[:, :, None] * sens).sum(1), grad, rtol=1e-9, atol=1e-12)
    r, jr = residual_jacobian(scene, eq.theta, spec, sens)
    torch.testing.assert_close(2 * (jr * r[..., None]).sum(1), grad, rtol=1e-9, atol=1e-12)
    if target.count is None:  # the public convenience wrapper gives the same J and gradient
        j_pub, g_pub = inverse.reduced_gradient(scene, ut, eq.theta, target)
        torch.testing.assert_close(g_pub, grad, rtol=1e-12, atol=1e-15)
        torch.testing.assert_close(j_pub, objective_terms(eq.tangents, spec)["J"])


def test_mixed_derivative_matches_finite_differences(planar):
    u = torch.tensor([[0.04, -0.05]], dtype=torch.float64)
    theta = planar.solve(u).theta
    m = mixed_derivative(planar, theta, u)
    cols = []
    for k in range(2):
        h = 1e-6
        up, um = u.clone(), u.clone()
        up[0, k] += h
        um[0, k] -= h
        gp = planar.evaluate(theta, planar.internal_actuation(up), 1)[1]
        gm = planar.evaluate(theta, planar.internal_actuation(um), 1)[1]
        cols.append((gp - gm) / (2 * h))
    torch.testing.assert_close(m, torch.stack(cols, -1), rtol=1e-7, atol=1e-6)


# ------------------------------------------------------------------------------------ feasible set
def test_projection_box_ball():
    scene = Scene.from_config("mag3_planar")
    lo, hi = np.array([-0.08, -0.01]), np.array([0.08, 0.08])
    fs = FeasibleSet.build(scene, lo[None], hi[None], np.array([0.08]))
    rng = np.random.default_rng(0)
    pts = torch.as_tensor(rng.normal(size=(60, 2)) * 1.5)
    proj = fs.select(torch.zeros(60, dtype=torch.long)).project(pts)
    assert bool(fs.select(torch.zeros(60, dtype=torch.long)).contains(proj, 1e-9).all())
    # brute force: nearest admissible grid point is never closer than the projection
    g = np.stack(np.meshgrid(np.linspace(-1, 1, 201), np.linspace(-0.125, 1, 151)), -1).reshape(-1, 2)
    g = g[np.linalg.norm(g, axis=1) <= 1]
    best = np.min(np.linalg.norm(pts.numpy()[:, None] - g[None], axis=-1), axis=1)
    dist = np.linalg.norm(pts.numpy() - proj.numpy(), axis=1)
    assert np.all(dist <= best + 1e-9)
    # an active ball removes the radial direction from the free subspace
    x = torch.tensor([[0.6, 0.8]], dtype=torch.float64)
    g0 = torch.tensor([[-0.6, -0.8]], dtype=torch.float64) + torch.tensor([[0.8, -0.6]]) * 0.3
    p = fs.free_projector(x, g0)
    torch.testing.assert_close(p[0] @ x[0], torch.zeros(2, dtype=torch.float64), atol=1e-12, rtol=0)


# ------------------------------------------------------------------------------------ known solutions
@pytest.mark.parametrize("formulation", ["reduced", "full"])
def test_tip_magnet_known_field_1d(tip, formulation):
    """Transverse field B_x only: the tip angle solves θ_L = β cos θ_L; the joint-N bisector (at
    (N−½)θ_L/N, all joint angles equal under a tip couple) is made ⟂ v, so B* is known in closed form."""
    n = tip.n_joints
    theta_l = 0.8
    psi = (n - 0.5) / n * theta_l
    v = [math.cos(psi), 0.0, -math.sin(psi)]
    b_star = theta_l / math.cos(theta_l) / beta_per_tesla(tip)
    target = inverse.Target(joint=n, direction=v, alpha=0.0, lower=[0.0, 0.0], upper=[0.03, 0.0])
    res = inverse.solve(tip, target, formulation=formulation, stop="optimal", starts=[[0.02, 0.0]])
    assert bool(res.success[0]), res.reasons
    assert abs(float(res.u[0, 0]) - b_star) < 1e-9 * b_star + 1e-12
    assert float(res.u[0, 1]) == 0.0
    assert independently_verified(tip, res.u[0], target)


def test_tip_magnet_known_tip_angle_2d(tip):
    """Along the base tangent, joint N is critical at its centre when (N−½)θ_L/N = π/2; every returned
    field must give that tip angle, and the PRB tip angle must solve θ_L = β sin(φ − θ_L)."""
    n = tip.n_joints
    target = inverse.Target(joint=n, direction="initial", alpha=0.0)
    res = inverse.solve(tip, target, stop="optimal", n_starts=2)
    assert bool(res.success[0]), res.reasons
    u = res.u[0].numpy()
    b, phi = float(np.linalg.norm(u)), math.atan2(u[0], u[1])
    tip_angle = float(res.equilibrium.theta[0].sum())
    assert abs(abs(tip_angle) - math.pi / 2 * n / (n - 0.5)) < 1e-7  # either mirror image
    assert abs(tip_angle - beta_per_tesla(tip) * b * math.sin(phi - tip_angle)) < 1e-9


def test_reduced_and_full_space_agree(planar):
    """Same start, same 1-D admissible set (B_z fixed): both formulations reach the same actuation."""
    target = inverse.Target(joint=17, direction="initial", alpha=0.0, lower=[0.0, -0.04], upper=[0.08, -0.04])
    start = [[0.03, -0.04]]
    red = inverse.solve(planar, target, stop="optimal", starts=start)
    full = inverse.solve(planar, target, formulation="full", stop="optimal", starts=start)
    assert bool(red.success[0]) and bool(full.success[0]), (red.reasons, full.reasons)
    torch.testing.assert_close(red.u, full.u, atol=1e-8, rtol=0)
    assert float(red.objective[0]) < 1e-12 and float(full.objective[0]) < 1e-12


# ------------------------------------------------------------------------------------ random targets
def test_random_feasible_targets_planar(planar):
    # 16 targets: with 8 the solve counts of warm and cold starts were within a few of each other
    targets, witness = inverse.random_targets(planar, 16, seed=3)
    assert witness.shape == (16, 2)
    ranker = NearestPoolRanker(planar)
    warm = inverse.solve(planar, targets, ranker, pool_size=512)
    assert ranker.calls == 1  # one prediction for the whole pool, shared by all targets
    cold = inverse.solve(planar, targets)
    assert bool(warm.success.all()), warm.reasons
    assert int(cold.success.sum()) >= 12, cold.reasons
    for res in (warm, cold):
        for i in res.success.nonzero()[:, 0].tolist():
            assert independently_verified(planar, res.u[i], targets[i])
            assert res.reasons[i] == "verified"
    assert int(warm.iterations.sum()) < int(cold.iterations.sum())
    assert int(warm.solves.sum()) < int(cold.solves.sum())


def test_random_feasible_targets_on_the_gauss_layout(planar):
    # the inverse solver works on whatever chain the scene carries: Gauss links with zero-length load links
    gauss = planar.with_robot(layout="gauss")
    targets, _ = inverse.random_targets(gauss, 6, seed=4)
    res = inverse.solve(gauss, targets, NearestPoolRanker(gauss), pool_size=256)
    assert int(res.success.sum()) >= 5, res.reasons
    for i in res.success.nonzero()[:, 0].tolist():
        assert independently_verified(gauss, res.u[i], targets[i])


def test_multi_joint_count_and_vector_targets(planar):
    targets = [
        inverse.Target(joint=[8, 17]),
        inverse.Target(count="C"),
        inverse.Target(count=1, direction="distal"),
        inverse.Target(joint=10, direction=[1.0, 0.0]),
    ]
    ranker = inverse.PoolRanker(planar, n=256)
    res = inverse.solve(planar, targets, ranker, pool_size=1024)
    assert bool(res.success.all()), res.reasons
    for i, tg in enumerate(targets):
        assert independently_verified(planar, res.u[i], tg)
    assert int(res.morse.count[1]) == 1


# ------------------------------------------------------------------------------------ infeasible
def test_infeasible_within_tiny_field_is_certified(planar):
    target = inverse.Target(joint=10, field_max=1e-4)
    res = inverse.solve(planar, [target, inverse.Target(joint=20)])
    assert int(res.status[0]) == int(inverse.InverseStatus.INFEASIBLE)
    assert res.reasons[0].startswith("infeasible within bounds")
    assert not bool(res.success[0]) and int(res.iterations[0]) == 0
    assert bool(res.success[1])
    # the certificate's premise: no equilibrium in the ball turns further than the bound
    phi = inverse.turning_bound(planar, 1e-4)
    rng = np.random.default_rng(0)
    d = rng.normal(size=(64, 2))
    u = d / np.linalg.norm(d, axis=1, keepdims=True) * 1e-4
    angles = torch.cat((torch.zeros(64, 1), planar.solve(u).theta[..., 0].cumsum(1)), 1).abs()
    assert bool((angles <= torch.as_tensor(phi) + 1e-12).all())


def test_turning_bound_holds_for_strong_fields(planar):
    phi = torch.as_tensor(inverse.turning_bound(planar, 0.08))
    rng = np.random.default_rng(1)
    d = rng.normal(size=(64, 2))
    u = d / np.linalg.norm(d, axis=1, keepdims=True) * 0.08 * rng.uniform(size=(64, 1))
    eq = planar.solve(u)
    angles = torch.acos((eq.tangents @ torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)).clamp(-1, 1))
    assert bool((angles <= phi + 1e-9).all())


def test_uncertified_unreachable_target_fails_with_reason(planar):
    """Joint 15 along the distal direction is not reached within |B| ≤ 80 mT; no certificate applies, so
    the target fails with the search's reason (never a false success)."""
    res = inverse.solve(planar, inverse.Target(joint=15, direction="distal"), max_iter=8, n_starts=2)
    assert not bool(res.success[0])
    assert int(res.status[0]) in (
        int(inverse.InverseStatus.NOT_CRITICAL),
        int(inverse.InverseStatus.MAX_ITER),
    )
    assert res.reasons[0]


# ------------------------------------------------------------------------------------ failure reasons
def test_kink_bound_certifies_a_local_margin_no_joint_can_reach(planar):
    """A local margin m at joint i needs |θ_i| ≥ 2m; joint 10 bends at most 1.019 rad at 80 mT, so a
    0.6 rad margin is certified infeasible — and no sampled equilibrium in the ball bends it further."""
    res = inverse.solve(planar, inverse.Target(joint=10, margin=0.6))
    assert int(res.status[0]) == int(inverse.InverseStatus.INFEASIBLE) and int(res.iterations[0]) == 0
    assert "joint 10 bends at most" in res.reasons[0]
    kink = np.diff(inverse.turning_bound(planar, 0.08))[9]
    assert 1.0 < kink < 1.2
    rng = np.random.default_rng(3)
    d = rng.normal(size=(256, 2))
    u = d / np.linalg.norm(d, axis=1, keepdims=True) * 0.08 * rng.uniform(0.5, 1.0, size=(256, 1))
    assert float(planar.solve(u).theta[:, 9, 0].abs().max()) <= kink


def test_margin_short_of_the_required_one_is_reported_as_such(planar):
    """Joint 10 does become critical, with less than the 0.5 rad asked for: the status and the reason
    say so (not "not critical"), and the returned shape is critical there with a margin below 0.5."""
    res = inverse.solve(planar, inverse.Target(joint=10, margin=0.5), n_starts=2, max_iter=20)
    assert int(res.status[0]) == int(inverse.InverseStatus.MARGIN_TOO_SMALL)
    assert "critical with local margin" in res.reasons[0] and "< required 0.5" in res.reasons[0]
    assert "not critical" not in res.reasons[0]
    assert 0.0 < float(res.local_margin[0]) < 0.5


def test_unreached_joint_and_budget_reasons(planar):
    """Joint 15 along the distal direction is never made critical: every stop names the joint; with a
    budget of two iterations and one start the status is MAX_ITER."""
    res = inverse.solve(planar, inverse.Target(joint=15, direction="distal"), max_iter=8, n_starts=2)
    assert int(res.status[0]) == int(inverse.InverseStatus.NOT_CRITICAL)
    assert all(part.endswith("joint 15 not critical") for part in res.reasons[0].split("; "))
    assert float(res.local_margin[0]) < 0
    short = inverse.solve(planar, inverse.Target(joint=15, direction="distal"), max_iter=2, n_starts=1)
    assert int(short.status[0]) == int(inverse.InverseStatus.MAX_ITER)
    assert short.reasons[0].startswith("max iterations: joint 15 not critical")


def test_count_target_reason_names_the_count_reached(planar):
    """Cold starts that end on another count say which (the search fails for want of starts, not of a
    solution: twice the starts verify it)."""
    res = inverse.solve(planar, inverse.Target(count=2), n_starts=4)
    assert int(res.status[0]) == int(inverse.InverseStatus.NOT_CRITICAL)
    assert all(", not 2" in part for part in res.reasons[0].split("; ")), res.reasons
    assert int(res.morse.count[0]) != 2
    more = inverse.solve(planar, inverse.Target(count=2), n_starts=8)
    assert bool(more.success[0]) and independently_verified(planar, more.u[0], inverse.Target(count=2))


# ------------------------------------------------------------------------------------ warm-start protocol
def test_prediction_structures_and_scores(planar):
    from morphnet.learning.surrogate import Prediction as SurrogatePrediction

    u = torch.tensor([[0.05, -0.03], [0.0, 0.0], [0.02, -0.07]], dtype=torch.float64)
    eq = planar.solve(u)
    t = eq.tangents
    proj = t @ t.new_tensor([0.0, 0.0, 1.0])
    target = inverse.Target(joint=20)
    spec = _spec_rows(planar, [target])[0]
    for raw in (
        {"projections": {"initial": proj}},
        {"regression": proj},
        type("P", (), {"projections": proj, "probabilities": {"initial": torch.ones(3, 3) / 3}})(),
        SurrogatePrediction(
            classes={},
            probabilities={},
            class_names={},
            regression=proj,
            regression_name="projections_initial",
        ),
        SurrogatePrediction(
            classes={}, probabilities={}, class_names={}, regression=eq.theta, regression_name="theta"
        ),
    ):
        pred = as_prediction(raw)
        sc = score(planar, pred, target, spec)
        assert sc.shape == (3,)
        assert int(sc.argmax()) == int(
            inverse.objective_terms(t, spec.select(torch.zeros(3, dtype=torch.long)))["s"][:, 19:21]
            .prod(-1)
            .argmin()
        )
    probs_only = as_prediction(
        {"probabilities": {"initial": torch.tensor([[0.9, 0.1], [0.2, 0.8], [0.5, 0.5]])}}
    )
    assert int(score(planar, probs_only, target, spec).argmax()) == 1
    count_spec = _spec_rows(planar, [inverse.Target(count=1)])[0]
    assert int(score(planar, probs_only, inverse.Target(count=1), count_spec).argmax()) == 1


def test_differentiable_ranker_refinement(planar):
    ranker = inverse.PoolRanker(planar, n=128, kind="kernel")
    targets, _ = inverse.random_targets(planar, 3, seed=5)
    res = inverse.solve(planar, targets, ranker, pool_size=256, refine_steps=5)
    assert bool(res.success.all()), res.reasons


# ------------------------------------------------------------------------------------ CLI
def test_cli_writes_result_and_figures(tmp_path, monkeypatch):
    from hydra import compose, initialize_config_dir

    from morphnet.cli.inverse import run

    tfile = tmp_path / "targets.json"
    tfile.write_text(json.dumps([{"joint": 20, "direction": "initial"}, {"joint": 10, "field_max": 1e-4}]))
    monkeypatch.chdir(tmp_path)
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        cfg = compose(
            "inverse", overrides=[f"targets_file={tfile}", "scene=tip_magnet_planar", "options.n_starts=2"]
        )
    summary = run(cfg)
    assert summary["targets"] == 2.0
    data = json.loads(Path(tmp_path / "result.json").read_text())
    assert data["results"][0]["success"] and data["results"][0]["status"] == "success"
    assert data["results"][1]["status"] == "infeasible"
    assert set(data["results"][0]["u"]) == {"B_x", "B_z"}
    assert 20 in data["results"][0]["critical_joints"]
    assert (tmp_path / "target_000.png").stat().st_size > 1000
    assert np.load(tmp_path / "u_star.npy").shape == (2, 2)


def test_cli_rejects_unknown_option(tmp_path, monkeypatch):
    from hydra import compose, initialize_config_dir

    from morphnet.cli.inverse import run

    monkeypatch.chdir(tmp_path)
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        cfg = compose("inverse", overrides=["+options.bogus=1", "plot=false", "save=false"])
    with pytest.raises(ValueError, match=r"options\.bogus: unknown key"):
        run(cfg)


# ------------------------------------------------------------------------------------ slow
@pytest.mark.slow
def test_random_feasible_targets_spatial():
    scene = Scene.from_config("mag3_spatial")
    targets, _ = inverse.random_targets(scene, 10, seed=2)
    ranker = inverse.PoolRanker(scene, n=512)
    res = inverse.solve(scene, targets, ranker)
    assert bool(res.success.all()), res.reasons
    for i, tg in enumerate(targets):
        assert independently_verified(scene, res.u[i], tg)


@pytest.mark.slow
def test_full_space_on_random_targets(planar):
    targets, _ = inverse.random_targets(planar, 6, seed=4)
    res = inverse.solve(planar, targets, formulation="full")
    assert int(res.success.sum()) >= 5, res.reasons
    for i in res.success.nonzero()[:, 0].tolist():
        assert independently_verified(planar, res.u[i], targets[i])


def test_batched_equals_individual(planar):
    """A target's result does not depend on the other targets of the call (cold and warm)."""
    targets, _ = inverse.random_targets(planar, 4, seed=7)
    ranker = inverse.PoolRanker(planar, n=128)
    for rk in (None, ranker):
        batch = inverse.solve(planar, targets, rk, pool_size=256)
        for i, tg in enumerate(targets):
            one = inverse.solve(planar, [tg], rk, pool_size=256)
            assert bool(one.success[0]) == bool(batch.success[i])
            assert torch.equal(one.u[0], batch.u[i]), (i, one.u[0], batch.u[i])
            assert int(one.iterations[0]) == int(batch.iterations[i])


def test_bench_suite_quick(tmp_path):
    """The ``inverse`` suite of ``morphnet-bench``: table, data and the success-vs-time plot."""
    from morphnet.bench import inverse as suite

    cfg = {
        "scenes": ["mag3_planar"],
        "n": 3,
        "latency": 1,
        "scipy_n": 1,
        "ranker": "pool",
        "pool_ranker": 128,
        "options": {"max_iter": 30},
        "quick_overrides": {},
    }
    rep = suite.run(cfg, tmp_path, quick=True, echo=lambda s: None)
    assert rep.name == "inverse"
    assert "| scene | method |" in rep.markdown and "warm vs cold" in rep.markdown
    rows = {r["method"]: r for r in rep.data["rows"]}
    assert set(rows) == {"cold", "warm", "scipy"}
    for r in rows.values():
        assert 0.0 <= r["success"] <= 1.0 and r["batch_per_target_s"] > 0 and "latency_median_s" in r
        assert len(r["load_average"]) == 3
    assert rep.figures and rep.figures[0].exists() and rep.figures[0].suffix == ".png"
    with pytest.raises(ValueError, match="unknown key"):
        suite.config_from({"nn": 3}, quick=False)
    with pytest.raises(ValueError, match="unknown method"):
        suite.config_from({"methods": ["hot"]}, quick=False)
    assert suite.config_from({}, quick=True).scenes == ["mag3_planar"]


def test_bench_suite_trains_then_reuses_a_real_surrogate(tmp_path, restore_threads):
    """By default the warm starts of the ``inverse`` suite come from a real surrogate (θ head), trained
    once into ``cache_dir`` and reused by the next run with the same settings."""
    from morphnet.bench import inverse as suite
    from morphnet.learning.surrogate import Surrogate

    cfg = {
        "scenes": ["mag3_planar"],
        "n": 2,
        "latency": 0,
        "methods": ["cold", "warm"],
        "surrogate": {"n_train": 1500, "n_test": 300, "epochs": 2, "solver": "direct"},
        "cache_dir": str(tmp_path / "cache"),
        "options": {"max_iter": 30},
        "quick_overrides": {},
    }
    lines: list[str] = []
    first = suite.run(cfg, tmp_path / "a", quick=True, echo=lines.append)
    label = first.data["scenes"]["mag3_planar"]["ranker"]
    assert label.startswith("default surrogate ") and label.endswith("(trained now)")
    (ckpt,) = (tmp_path / "cache").glob("mag3_planar-*/train/checkpoints/surrogate.pt")
    sur = Surrogate.load(ckpt, scene="mag3_planar")
    assert sur.regression == "theta" and sur.domain.source == "training data"
    assert {r["method"] for r in first.data["rows"]} == {"cold", "warm"}
    assert any("training the default warm-start surrogate" in line for line in lines)
    again = suite.run(cfg, tmp_path / "b", quick=True, echo=lines.append)
    assert again.data["scenes"]["mag3_planar"]["ranker"] == label.replace("(trained now)", "(reused)")
    assert (
        again.data["scenes"]["mag3_planar"]["ranker_setup_s"]
        < first.data["scenes"]["mag3_planar"]["ranker_setup_s"]
    )
    with pytest.raises(ValueError, match=r"inverse\.surrogate\.epoch: unknown key"):
        suite.config_from({"surrogate": {"epoch": 3}}, quick=False)
    with pytest.raises(ValueError, match=r"inverse\.ranker must be one of surrogate, pool"):
        suite.config_from({"ranker": "oracle"}, quick=False)
