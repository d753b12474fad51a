"""Persistence-filtered Morse descriptor of measured points (morphnet.morphology.describe_points): equal to
the exact labeller on noise-free PRB chains of every shipped scene, robust on a noisy analytic arc, certified
bounds of the maximum over the sphere, masks, weights and input errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from morphnet import Scene, morse
from morphnet.morphology.measurements import synthetic
from morphnet.morphology.points import icosphere
from morphnet.physics.config import list_scenes
from morphnet.physics.feasible import random_actuations

DT = torch.float64


@pytest.fixture(scope="module")
def equilibria() -> dict[str, torch.Tensor]:
    """Link end points and tangents of random converged equilibria of every shipped scene."""
    out = {}
    for k, name in enumerate(list_scenes()):
        scene = Scene.from_config(name)
        u = random_actuations(*scene.bounds, scene.field_max, 120, np.random.default_rng(k))
        eq = scene.solve(u)
        out[name] = (eq.positions[eq.converged], eq.tangents[eq.converged])
    return out


@pytest.mark.parametrize("strategy", ["initial", "distal", "max", "fixed"])
def test_equals_describe_on_noise_free_chains(equilibria, strategy: str) -> None:
    v = torch.tensor([0.3, -0.5, 0.8], dtype=DT)
    for name, (positions, tangents) in equilibria.items():
        direction = v if strategy == "fixed" else strategy
        ref = morse.describe(tangents, direction)
        got = morse.describe_points(positions, direction, noise=0.0)
        assert len(ref.count) > 100
        assert torch.equal(got.count, ref.count), (name, strategy)
        if strategy != "max":  # (max: another maximising cell may be chosen among equal counts)
            assert torch.allclose(got.direction, ref.direction, atol=1e-12)
            assert torch.equal(got.critical[:, 1:-1], ref.critical), (name, strategy)  # points 1…N: joints
        assert not got.ambiguous.any() and bool(got.exact.all())


def test_sparse_link_points_with_little_noise_keep_the_chains_labels(equilibria) -> None:
    """On the link end points of PRB chains (spacing ≈ L/21) with 0.02 % L of noise, the fitted end
    tangents come from the straight end windows (a fixed five-point window tilted the tip tangent of a
    bent tip by ~10°: mag3_planar at u = (0.03, 0.02) T read M3 along distal where the chain has M0), and a
    count that changes as they tilt within their error is flagged: the labels agree with the chain's or are
    flagged, for both fitted strategies."""
    scene = Scene.from_config("mag3_planar")
    eq = scene.solve(torch.tensor([[0.03, 0.02]], dtype=DT))
    gen = torch.Generator().manual_seed(1)
    noisy = eq.positions + 1e-5 * torch.randn(eq.positions.shape, generator=gen, dtype=DT)
    assert int(morse.describe(eq.tangents, "distal").count[0]) == 0
    assert int(morse.describe_points(noisy, "distal", noise=1e-5).count[0]) == 0
    for name in ("mag3_planar", "mag3_spatial"):
        positions, tangents = equilibria[name]
        noisy = positions + 1e-5 * torch.randn(positions.shape, generator=gen, dtype=DT)
        for strategy in ("initial", "distal"):
            ref = morse.describe(tangents, strategy).count
            got = morse.describe_points(noisy, strategy, noise=1e-5)
            same = got.count == ref
            assert float((same | got.ambiguous).double().mean()) >= 0.98, (name, strategy)
            assert float(same.double().mean()) >= 0.9 and float(got.ambiguous.double().mean()) <= 0.2


def _arc(turning: float, n_curves: int, n_points: int, noise: float, seed: int):
    """Noisy measurements of a unit-length circular arc of total turning ``turning`` in the x–z plane."""
    s = torch.linspace(0.0, 1.0, 401, dtype=DT)
    phi = turning * s
    kappa = turning
    positions = torch.stack([(1 - torch.cos(phi)) / kappa, torch.zeros_like(s), torch.sin(phi) / kappa], -1)
    return synthetic(positions.expand(n_curves, -1, -1), n_points, noise, torch.Generator().manual_seed(seed))


def test_noisy_arc_keeps_the_true_critical_points() -> None:
    """Along the base tangent an arc of turning 1.8π has ⌊1.8 + ½⌋ = 2 critical points (docs/physics.md §6),
    at s = (π/2)/κ and (3π/2)/κ; raw sign changes of the noisy points count the noise."""
    turning, noise = 1.8 * math.pi, 0.005
    m = _arc(turning, 200, 60, noise, seed=0)
    got = morse.describe_points(m.points, "initial", noise=noise)
    seg = m.points[:, 1:] - m.points[:, :-1]
    raw = morse.describe(seg / seg.norm(dim=-1, keepdim=True), "initial")
    assert float((got.count == 2).double().mean()) >= 0.93
    assert float((raw.count == 2).double().mean()) < 0.05
    ok = got.count == 2
    true_s = torch.stack([m.arclength[i][got.critical[i]] for i in ok.nonzero()[:, 0]])
    want = torch.tensor([0.5 * math.pi, 1.5 * math.pi], dtype=DT) / turning
    # flat extrema: location noise ~√(2σ/κ) ≈ 0.04, plus the fitted base tangent's tilt (≈ 0.2 rad / κ)
    assert float((true_s - want).abs().max()) < 0.15 and float((true_s - want).mean(0).abs().max()) < 0.05
    # along the true base tangent the weaker pair (the minimum at 3π/2 and the tip) has persistence
    # (1 + sin 1.8π)/κ ≈ 14.6 σ; each measured height difference has noise √2 σ
    along = morse.describe_points(m.points, [0.0, 0.0, 1.0], noise=noise)
    assert float(along.smallest_kept.median()) == pytest.approx(
        (1 + math.sin(turning)) / turning / noise, abs=1.5
    )
    wrong = ~ok
    assert float(got.ambiguous[wrong].double().mean()) > float(got.ambiguous[ok].double().mean())
    clean = morse.describe_points(m.clean, [0.0, 0.0, 1.0], noise=0.0)  # noise-free samples of the arc
    assert bool((clean.count == 2).all()) and bool(torch.isinf(clean.margin).all())


def test_margin_and_ambiguity() -> None:
    """A dip of height h on a monotone curve: kept iff h > factor·σ; ambiguous near the threshold."""
    z = torch.linspace(0.0, 1.0, 11, dtype=DT)
    heights = []
    for h in (0.0, 0.02, 0.04, 0.045, 0.08):
        zz = z.clone()
        zz[6] = zz[5] - h  # a dip of depth h after point 5
        heights.append(zz)
    points = torch.stack(
        [torch.zeros(5, 11, dtype=DT), torch.zeros(5, 11, dtype=DT), torch.stack(heights)], -1
    )
    sigma = 0.01  # threshold 3√2 σ ≈ 0.0424
    got = morse.describe_points(points, [0.0, 0.0, 1.0], noise=sigma)
    assert got.count.tolist() == [0, 0, 0, 2, 2]
    assert got.ambiguous.tolist() == [False, False, True, True, False]  # within √2 σ of 3√2 σ
    assert got.smallest_kept[3] == pytest.approx(4.5) and got.largest_discarded[2] == pytest.approx(4.0)
    assert got.margin[4] == pytest.approx(8.0 - 3 * math.sqrt(2))
    assert torch.equal(got.upper, got.count) and got.critical_arclengths().shape == (5, 2)


def test_noise_free_max_is_the_robust_label(equilibria) -> None:
    """Noise-free points, "max": the robust label of the segment directions (count, critical joints,
    ambiguity), also where rounding-level changes of the points would move the raw maximum (mag3_spatial's
    planar tip arc, points perturbed by 1e-12 of the length)."""
    positions, tangents = equilibria["mag3_spatial"]
    gen = torch.Generator().manual_seed(4)
    scale = float((positions[:, -1] - positions[:, 0]).norm(dim=-1).max())
    moved = positions + 1e-12 * scale * torch.randn(positions.shape, generator=gen, dtype=positions.dtype)
    ref = morse.describe(tangents, "max")
    for points in (positions, moved):
        seg = points[:, 1:] - points[:, :-1]
        robust = morse.describe(seg / seg.norm(dim=-1, keepdim=True), "max")
        got = morse.describe_points(points, "max", noise=0.0)
        assert torch.equal(got.count, robust.count) and torch.equal(got.critical[:, 1:-1], robust.critical)
        assert torch.equal(got.ambiguous, robust.ambiguous)
        assert torch.equal(got.count, ref.count)


@pytest.mark.parametrize("scene_name", ["mag3_spatial", "mag3_planar"])
def test_max_over_sphere_is_bounded_and_attained(scene_name: str) -> None:
    scene = Scene.from_config(scene_name)
    u = random_actuations(*scene.bounds, scene.field_max, 6, np.random.default_rng(5))
    eq = scene.solve(u)
    noise = 0.004 * scene.length
    m = synthetic(eq.positions, 30, noise, torch.Generator().manual_seed(1))
    got = morse.describe_points(m.points, "max", noise=noise)
    assert bool((got.count <= got.upper).all())
    again = morse.describe_points(m.points, got.direction, noise=noise)
    assert torch.equal(again.count, got.count)  # attained at the returned direction
    dirs = morse.fibonacci_sphere(3000)
    for i in range(len(u)):
        dense = morse.describe_points(m.points[i : i + 1].expand(len(dirs), -1, -1), dirs, noise=noise)
        assert int(dense.count.max()) <= int(got.upper[i])  # a certified upper bound
    assert float(got.exact.double().mean()) >= 0.5


def test_icosphere_tiles_the_sphere() -> None:
    cells = icosphere(2)
    a, b, c = cells[:, 0], cells[:, 1], cells[:, 2]
    # spherical excess (Van Oosterom–Strackee)
    num = (a * torch.linalg.cross(b, c)).sum(-1).abs()
    den = 1 + (a * b).sum(-1) + (b * c).sum(-1) + (c * a).sum(-1)
    assert float((2 * torch.atan2(num, den)).sum()) == pytest.approx(4 * math.pi, rel=1e-12)
    v = morse.fibonacci_sphere(500)
    inside = torch.stack(
        [((torch.linalg.cross(p, q) * v[:, None]).sum(-1) >= -1e-12) for p, q in ((a, b), (b, c), (c, a))]
    ).all(0)
    assert bool((inside.sum(1) >= 1).all())


def test_mask_weights_and_nan() -> None:
    m = _arc(1.3 * math.pi, 8, 40, 0.004, seed=3)
    mask = torch.ones(8, 40, dtype=torch.bool)
    mask[:, ::3] = False
    holes = m.points.clone()
    holes[~mask] = float("nan")
    got = morse.describe_points(holes, "initial", noise=0.004, mask=mask)
    kept = morse.describe_points(m.points[:, mask[0]], "initial", noise=0.004)
    assert torch.equal(got.count, kept.count)
    assert torch.equal(got.critical[:, mask[0]], kept.critical) and not got.critical[~mask].any()
    assert bool(torch.isnan(got.arclength[~mask]).all())
    w = morse.describe_points(m.points, "initial", noise=0.008, weights=torch.full((8, 40), 4.0, dtype=DT))
    ref = morse.describe_points(m.points, "initial", noise=0.004)
    assert torch.equal(w.count, ref.count) and torch.allclose(w.margin, ref.margin)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"points": torch.zeros(2, 5)}, r"points must have shape \(B, K, 3\)"),
        ({"points": torch.full((1, 4, 3), float("nan"))}, r"points: non-finite value at sample 0, point 0"),
        ({"noise": -1.0}, r"noise must be"),
        ({"noise": float("nan")}, r"noise must be"),
        ({"mask": torch.tensor([[True, False, False, False]])}, r"mask: sample 0 has 1 valid point"),
        ({"weights": torch.zeros(1, 4)}, r"weights must be finite and positive"),
        ({"direction": "sideways"}, r"unknown direction strategy 'sideways'"),
        ({"direction": [0.0, 0.0, 0.0]}, r"direction must be non-zero"),
        ({"points": torch.zeros(1, 4, 3)}, r"points: the valid points of sample 0 all coincide"),
    ],
)
def test_bad_input_names_the_field(kwargs, match) -> None:
    args = {"points": torch.rand(1, 4, 3, dtype=DT), "direction": "initial", "noise": 0.01, **kwargs}
    with pytest.raises(ValueError, match=match):
        morse.describe_points(args.pop("points"), args.pop("direction"), **args)
