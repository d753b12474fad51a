"""Certified labels: the discretisation error estimate against continuum references (the tip-force elastica,
exact chains of arcs, the spatial Kirchhoff rod), the certificate's geometry against brute force (random
admissible perturbations, sign assignments), and the flags' consistency with the solver's status."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import torch

from morphnet import references as ref
from morphnet.bench.prb import EI, MAG3, MAG3_SPATIAL, L, _field, magnets_scene, tip_force_scene
from morphnet.morphology import morse
from morphnet.morphology.certify import (
    SAFETY,
    _bands,
    _coplanar_groups,
    _exceeds,
    _fixed_check,
    _max_changes,
    _robust_max_certified,
    angle_between,
    certifiable_tau,
    certify,
    certify_labels,
    companion_scene,
    estimate_error,
    tangents_at_sigma,
    transfer,
)
from morphnet.physics.scene import Scene


def _ratio(true: torch.Tensor, estimate: torch.Tensor) -> float:
    """Largest true error / (safety × estimate) over the links."""
    return float((true / (SAFETY * estimate).clamp_min(1e-300)).max())


def test_elastica_error_estimate_against_the_continuum() -> None:
    """Tip-force elastica (one section): the continuum tangent at σ_k = k L/N is the PRB's link k tangent up
    to the estimated error; the Richardson estimate is accurate (within 15 %) and the bound holds."""
    scene = tip_force_scene(20)
    levels = [(1.0, math.pi / 2), (5.0, math.pi / 2), (10.0, 2.5), (3.0, 1.0)]
    u = np.stack([a * EI / L**2 * np.array([math.sin(p), math.cos(p)]) for a, p in levels])
    eq = scene.solve(u)
    err = estimate_error(scene, eq)
    assert bool(err.valid.all())
    for i, (alpha, psi) in enumerate(levels):
        theta = np.asarray(ref.elastica_tip_force(alpha, psi, n_samples=21)["theta"])
        t = torch.as_tensor(np.stack([np.sin(theta), 0 * theta, np.cos(theta)], -1))
        true = angle_between(eq.tangents[i], t)
        assert float(true.max()) > 1e-5  # a real discretisation error
        assert 0.85 < float(true.max() / err.max_tangent[i]) < 1.15
        assert _ratio(true, err.tangent[i]) < 1.0


def _scene(name: str, layout: str) -> Scene:
    base = Scene.from_config(name)
    return base.with_robot(layout=layout)


@pytest.mark.parametrize("layout", ["hencky", "gauss"])
def test_exact_arcs_have_no_tangent_error(layout: str) -> None:
    """Point magnets in a uniform field (planar): the continuum is a chain of arcs and the PRB tangents at σ
    are exact (Hencky and Gauss), so the estimate is round-off and every label of a converged sample is
    certified — and equals the exact curve's label."""
    scene = _scene("mag3_planar", layout)
    rng = np.random.default_rng(5)
    u = rng.uniform(-0.06, 0.06, size=(300, 2))
    eq = scene.solve(u)
    labels = morse.label_all(eq.tangents, ("initial", "distal", "max"))
    flags, err = certify(scene, eq, labels)
    assert float(err.max_tangent.max()) < 1e-10
    sigma = err.sigma.numpy() * scene.length
    r = ref.point_magnets_planar(
        scene.length, scene.ei_ref, [m.s for m in scene.magnets], [m.moment for m in scene.magnets], u
    )
    theta = torch.as_tensor(ref.arcs_theta(r["node_s"], r["node_angle"], sigma))
    exact = torch.stack((theta.sin(), torch.zeros_like(theta), theta.cos()), -1)
    assert float(angle_between(eq.tangents, exact).max()) < 1e-9
    s = np.union1d(np.linspace(0, scene.length, 201), r["node_s"])
    th = torch.as_tensor(ref.arcs_theta(r["node_s"], r["node_angle"], s))
    curve = torch.stack((th.sin(), torch.zeros_like(th), th.cos()), -1)
    ok = torch.as_tensor(r["converged"]) & (torch.as_tensor(r["min_eigenvalue"]) > 0)
    for strategy, f in flags.items():
        assert float(f.double().mean()) > 0.98, strategy
        truth = morse.describe(curve, strategy).count
        assert bool((labels[strategy].count[f & ok] == truth[f & ok]).all()), strategy


def test_spatial_error_estimate_against_the_kirchhoff_rod() -> None:
    """mag3_spatial's geometry (three magnets, the middle one transverse) against the spatial Kirchhoff rod
    (shooting), sampled at σ (the grid L/126 holds every σ_k of N = 20): the bound holds at every link."""
    scene = magnets_scene(20, planar=False)
    sigma = np.r_[0.0, scene.discretisation.joint_spans[:, 1]] / L * 126
    idx = np.rint(sigma).astype(int)
    np.testing.assert_allclose(idx, sigma, atol=1e-9)
    magnets = [ref.RodMagnet(s, m) for s, m in zip(MAG3, MAG3_SPATIAL, strict=True)]
    u = np.stack([_field(b, False) for b in ((20.0, 30.0, -10.0), (-30.0, 10.0, 35.0))])
    eq = scene.solve(u)
    err = estimate_error(scene, eq)
    for i in range(len(u)):
        rod = ref.kirchhoff_rod(L, EI, EI / 1.5, magnets=magnets, field=u[i], n_samples=127)
        assert rod["converged"]
        true = angle_between(eq.tangents[i], torch.as_tensor(rod["tangents"])[idx])
        assert float(true.max()) > 1e-6
        assert _ratio(true, err.tangent[i]) < 1.0


@pytest.mark.parametrize("layout", ["hencky", "gauss"])
def test_companion_and_transfer(layout: str) -> None:
    """The companion keeps the sections; the warm start transfers an arc exactly (constant curvature per
    section), so the fine chain's tangent field at σ is the coarse one's."""
    scene = _scene("mag3_planar", layout)
    comp = companion_scene(scene)
    assert comp.n_joints == 10
    np.testing.assert_allclose(comp.discretisation.sections, scene.discretisation.sections)
    eq = scene.solve([[0.03, -0.02]])
    eq_c = comp.solve([[0.03, -0.02]], theta0=transfer(scene, comp, eq.theta))
    assert int(eq_c.iterations[0]) <= 2
    assert float(angle_between(eq.tangents, tangents_at_sigma(scene, comp, eq_c)).max()) < 1e-9


def test_max_changes_against_brute_force() -> None:
    gen = torch.Generator().manual_seed(0)
    for k in range(1, 8):
        for _ in range(150):
            free = torch.rand(k, generator=gen) < 0.4
            sign = torch.rand(k, generator=gen) < 0.5
            cut = torch.rand(k, generator=gen) < 0.3
            best = 0
            slots = free.nonzero()[:, 0].tolist()
            for combo in itertools.product((False, True), repeat=len(slots)):
                sg = sign.clone()
                sg[slots] = torch.tensor(combo, dtype=torch.bool)
                best = max(best, sum(int(sg[i] != sg[i - 1]) for i in range(1, k) if not cut[i]))
            assert int(_max_changes(free[None], sign[None], cut[None])[0]) == best


def _walks(n: int, k: int, planar: bool, gen: torch.Generator) -> torch.Tensor:
    """Random-walk tangents ``(n, k, 3)`` turning about 0.35 rad per link (planar: in the x–z plane)."""
    if planar:
        phi = (0.35 * torch.randn(n, k, generator=gen, dtype=torch.float64)).cumsum(1)
        return torch.stack((phi.sin(), torch.zeros_like(phi), phi.cos()), -1)
    t = [torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64).expand(n, 3)]
    for _ in range(k - 1):
        step = 0.35 * torch.randn(n, 3, generator=gen, dtype=torch.float64)
        nxt = t[-1] + step - (step * t[-1]).sum(-1, keepdim=True) * t[-1]
        t.append(nxt / torch.linalg.vector_norm(nxt, dim=-1, keepdim=True))
    return torch.stack(t, 1)


def _perturb(t: torch.Tensor, angle: torch.Tensor, planar: bool, gen: torch.Generator) -> torch.Tensor:
    """Each tangent of ``t (n, K, 3)`` rotated by ``angle (n, K)`` about a random axis ⟂ it (planar: about
    y, either way)."""
    if planar:
        side = torch.sign(torch.rand(angle.shape, generator=gen, dtype=t.dtype) - 0.5)
        phi = torch.atan2(t[..., 0], t[..., 2]) + side * angle
        return torch.stack((phi.sin(), torch.zeros_like(phi), phi.cos()), -1)
    axis = torch.linalg.cross(t, torch.randn(t.shape, generator=gen, dtype=t.dtype), dim=-1)
    axis = axis / torch.linalg.vector_norm(axis, dim=-1, keepdim=True)
    return t * angle.cos()[..., None] + torch.linalg.cross(axis, t, dim=-1) * angle.sin()[..., None]


@pytest.mark.parametrize("planar", [True, False])
def test_relaxed_maximum_is_sound(planar: bool) -> None:
    """Where ``_exceeds`` says no admissible curve beats the exact maximum, none of many random perturbations
    within the bands (each link rotated by up to its bound: the independent-perturbation model) has a larger
    exact maximum over the sphere; and with wide bands it does find curves that beat it."""
    gen = torch.Generator().manual_seed(3)
    t = _walks(40, 9, planar, gen)
    count = morse.describe(t, "max").count
    bound = torch.full(t.shape[:2], 0.02, dtype=t.dtype)
    ok = ~_exceeds(t, torch.sin(bound), count, planar, coplanar=False)
    assert 0 < int(ok.sum()) < len(t)  # both outcomes occur: the check below is not vacuous
    trials = 200
    rows = ok.nonzero()[:, 0].repeat_interleave(trials)
    angle = bound[rows] * torch.rand(rows.numel(), t.shape[1], generator=gen, dtype=t.dtype).sqrt()
    top = morse.describe(_perturb(t[rows], angle, planar, gen), "max").count.reshape(-1, trials).amax(-1)
    assert bool((top <= count[ok]).all())
    wide = ~_exceeds(t, torch.full_like(bound, math.sin(0.3)), count, planar, coplanar=False)
    assert int(wide.sum()) < int(ok.sum())


@pytest.mark.parametrize("factor", [2.0, 0.5])
def test_robust_max_certificate_is_sound(factor: float) -> None:
    """Where the robust ``max`` certificate accepts a label (τ = 2 c: links within their bands are weak at
    τ − c; τ = c / 2: they take either sign), no random perturbation within the bands (each link rotated by
    up to its bound) has another robust label at the same τ; and it does reject some labels."""
    gen = torch.Generator().manual_seed(13)
    t = _walks(60, 9, False, gen)
    bound = torch.full(t.shape[:2], 0.01, dtype=t.dtype)
    c = torch.sin(bound)
    r = morse.describe(t, "max", tau=factor * float(c[0, 0]))
    ok = _robust_max_certified(t, r, c, c, planar=False)
    assert 0 < int(ok.sum()) < len(t)
    trials = 100
    rows = ok.nonzero()[:, 0].repeat_interleave(trials)
    angle = bound[rows] * torch.rand(rows.numel(), t.shape[1], generator=gen, dtype=t.dtype)
    got = morse.describe(_perturb(t[rows], angle, False, gen), "max", tau=r.tau[rows]).count
    assert torch.equal(got, r.count[rows])


def test_mag3_spatial_max_certified_at_its_tolerance() -> None:
    """mag3_spatial: its distal section is a planar arc whose circles all pass through its pole, so the
    exact maximum is never certified; the robust label at :func:`certifiable_tau` (twice the error bands)
    is, almost everywhere, and it is the label at the default τ."""
    scene = Scene.from_config("mag3_spatial")
    u = np.random.default_rng(3).uniform(-0.045, 0.045, size=(24, 3))
    eq = scene.solve(u)
    labels = morse.label_all(eq.tangents, ("max", "max_exact"))
    flags, err = certify(scene, eq, labels)
    assert not bool(flags["max_exact"].any())
    tau = certifiable_tau(eq.tangents, err)
    robust = morse.describe(eq.tangents, "max", tau=tau)
    assert bool((tau > morse.TAU).all()) and torch.equal(robust.count, labels["max"].count)
    flags, _ = certify(scene, eq, {"max": robust})
    assert float(flags["max"].double().mean()) > 0.9


def test_grazing_interval_is_not_certified() -> None:
    """A direction almost tangent to the curve at a sample where the curve turns back: the samples agree in
    sign, but a continuum curve through them may cross the plane ⟂ v twice in between (its second
    difference exceeds 8× the margin), so the label is not certified; a curve bending the other way at the
    same margin (an arc: f'' = −κ² f bends away from zero) is."""

    def planar(phi: list[float]) -> torch.Tensor:
        p = torch.tensor(phi, dtype=torch.float64)
        return torch.stack((p.sin(), torch.zeros_like(p), p.cos()), -1)[None]

    v = torch.tensor([[0.0, 0.0, 1.0]], dtype=torch.float64)
    inner = torch.ones(7, dtype=torch.bool)
    inner[[0, -1]] = False
    bound = torch.full((1, 7), 1e-6, dtype=torch.float64)
    back = planar([0.0, 0.4, 0.8, 1.2, 1.53, 1.2, 0.9])  # f = cos φ: 0.04 at the turning link
    assert not bool(_fixed_check(back, v, bound, inner, distal=False)[0])
    assert int(morse.morse_number(back, v)[0]) == 0  # the samples alone see no crossing
    arc = planar([0.0, 0.4, 0.8, 1.2, 1.53, 1.86, 2.19])  # an arc through the same samples crosses once
    assert bool(_fixed_check(arc, v, bound, inner, distal=False)[0])
    assert int(morse.morse_number(arc, v)[0]) == 1


def test_tdcr_coplanar_sections_certify_max() -> None:
    """The TDCR's segments bend in one plane each (tendons only): the coplanar groups bound the relaxed
    count at their poles, so its max labels certify; without groups (independent per-link perturbations)
    the poles make every label uncertain."""
    scene = Scene.from_config("tdcr_2seg")
    u = np.random.default_rng(0).uniform(0, 4, size=(16, 6))
    eq = scene.solve(u)
    labels = morse.label_all(eq.tangents, ("initial", "distal", "max"))
    flags, err = certify(scene, eq, labels)
    assert float(flags["max"].double().mean()) > 0.9
    c = _bands(eq.tangents, SAFETY * err.tangent, err.inner)
    groups = _coplanar_groups(eq.tangents, c)
    assert groups is not None and bool((groups.links.sum(-1)[:, :2] >= 9).all())
    count = labels["max"].count
    assert not bool(_exceeds(eq.tangents, c, count, planar=False).any())
    assert bool(_exceeds(eq.tangents, c, count, planar=False, coplanar=False).all())


def test_flags_follow_the_solver_status() -> None:
    """Certified implies converged and stable; a sample given a bad warm start (MAX_ITER) is not certified,
    and errors are infinite where the companion did not converge."""
    scene = Scene.from_config("mag3_planar")
    u = np.array([[0.02, 0.03], [0.05, -0.05], [-0.03, 0.01]])
    eq = scene.solve(u, max_iter=1, method="direct")
    labels = morse.label_all(eq.tangents, ("initial",))
    flags, err = certify(scene, eq, labels)
    assert bool((flags["initial"] <= (eq.converged & eq.stable)).all())
    assert not bool(flags["initial"][~eq.converged].any())
    bad = ~err.valid
    assert bool(torch.isinf(err.tangent[bad]).all())


def test_certify_labels_rejects_a_small_safety() -> None:
    scene = Scene.from_config("mag3_planar")
    eq = scene.solve([[0.02, 0.03]])
    err = estimate_error(scene, eq)
    with pytest.raises(ValueError, match="safety"):
        certify_labels(eq.tangents, morse.label_all(eq.tangents, ("initial",)), err, planar=True, safety=0.5)
