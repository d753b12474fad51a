"""Tests of the discrete Morse descriptor (morphnet.morphology.morse)."""

from __future__ import annotations

import math

import pytest
import torch

from morphnet.morphology import morse

DT = torch.float64


# ------------------------------------------------------------------------------------------ curves


def gen(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def unit(x: torch.Tensor) -> torch.Tensor:
    return x / torch.linalg.vector_norm(x, dim=-1, keepdim=True)


def planar_tangents(phi: torch.Tensor) -> torch.Tensor:
    """Tangents in the x–z plane at angles ``phi (B, K)`` from +z."""
    return torch.stack([torch.sin(phi), torch.zeros_like(phi), torch.cos(phi)], -1)


def arc(theta_total: float, n_links: int) -> torch.Tensor:
    """Discrete circular arc: link k at angle k θ_L / (K - 1) from +z, shape (1, K, 3)."""
    return planar_tangents(torch.linspace(0.0, theta_total, n_links, dtype=DT)[None])


def spatial_walk(batch: int, n_links: int, step: float, g: torch.Generator) -> torch.Tensor:
    """Random walk of unit tangents starting at +z, turning about ``step`` rad per link."""
    t = torch.zeros(batch, n_links, 3, dtype=DT)
    t[:, 0, 2] = 1.0
    for k in range(1, n_links):
        t[:, k] = unit(t[:, k - 1] + step * torch.randn(batch, 3, dtype=DT, generator=g))
    return t


def planar_walk(batch: int, n_links: int, step: float, g: torch.Generator) -> torch.Tensor:
    incr = step * torch.randn(batch, n_links, dtype=DT, generator=g)
    incr[:, 0] = 0.0
    return planar_tangents(incr.cumsum(-1))


def rotation(g: torch.Generator) -> torch.Tensor:
    q, r = torch.linalg.qr(torch.randn(3, 3, dtype=DT, generator=g))
    q = q * torch.sign(torch.diagonal(r))
    return q if torch.det(q) > 0 else -q


def rotate(t: torch.Tensor, r: torch.Tensor) -> torch.Tensor:
    return t @ r.T


# ---------------------------------------------------------------------------------------- oracles


def hemisphere(n: int) -> torch.Tensor:
    """About n quasi-uniform directions on the upper hemisphere (Fibonacci lattice of 2n points)."""
    i = torch.arange(2 * n, dtype=DT)
    z = 1.0 - (2.0 * i + 1.0) / (2 * n)
    r = torch.sqrt(1.0 - z * z)
    phi = i * math.pi * (3.0 - math.sqrt(5.0))
    d = torch.stack([r * torch.cos(phi), r * torch.sin(phi), z], -1)
    return d[z > 0]


def brute_counts(t: torch.Tensor, dirs: torch.Tensor) -> torch.Tensor:
    """Counts (B, D) of every curve along every direction, by the definition (independent code)."""
    s = torch.einsum("bkd,nd->bkn", t, dirs)
    return ((s[:, :-1] * s[:, 1:]) < 0).sum(1)


def dense_max(t: torch.Tensor, n_dirs: int = 50_000) -> torch.Tensor:
    """Maximum count over ~n_dirs hemisphere directions, float32 sign tests.

    The count is even in v, so this is a search over 2 n_dirs (default 1e5) directions of the sphere.
    """
    dirs = hemisphere(n_dirs).to(torch.float32)
    out = []
    step = max(1, (1 << 22) // (t.shape[1] * dirs.shape[0]))
    for c0 in range(0, t.shape[0], step):
        s = torch.matmul(t[c0 : c0 + step].to(torch.float32), dirs.T) > 0  # (b, K, D)
        out.append((s[:, 1:] != s[:, :-1]).sum(1, dtype=torch.uint8).amax(-1).long())  # K <= 256
    return torch.cat(out)


def cap_counts(
    t: torch.Tensor, v: torch.Tensor, radius: torch.Tensor, n: int, g: torch.Generator
) -> torch.Tensor:
    """Counts (B, n) at random directions within angle ``radius (B,)`` of ``v (B, 3)``."""
    e = torch.randn(t.shape[0], n, 3, dtype=DT, generator=g)
    e = unit(e - (e * v[:, None]).sum(-1, keepdim=True) * v[:, None])
    ang = radius[:, None, None] * torch.rand(t.shape[0], n, 1, dtype=DT, generator=g)
    u = torch.cos(ang) * v[:, None] + torch.sin(ang) * e
    s = torch.einsum("bkd,bnd->bkn", t, u)
    return ((s[:, :-1] * s[:, 1:]) < 0).sum(1)


# ----------------------------------------------------------------------------------- fixed direction


@pytest.mark.parametrize("n_links", [2, 7, 21, 64])
def test_circular_arc_along_base_tangent(n_links: int) -> None:
    thetas = [0.1, 1.0, 1.5, 1.6, 3.0, 4.6, 4.8, 6.0, 7.7, 7.9, 10.9, 11.1, 20.0]
    for theta in thetas:
        t = arc(theta, n_links)
        count = morse.describe(t).count.item()
        assert morse.morse_number(t, (0.0, 0.0, 1.0)).item() == count
        # sign(cos φ) = (-1)^band, band = floor(φ/π + 1/2): the chain counts the band-parity changes ...
        band = torch.floor(torch.linspace(0.0, theta, n_links, dtype=DT) / math.pi + 0.5)
        assert count == int((band.remainder(2).diff() != 0).sum()), theta
        # ... which is the continuum count once the chain resolves the arc (turning < π per joint).
        if theta / (n_links - 1) < math.pi:
            assert count == math.floor(theta / math.pi + 0.5), theta


def test_discrete_chain_counts_band_changes() -> None:
    # sign(cos φ) = (-1)^band with band = floor(φ/π + 1/2); with |Δφ| < π a joint counts iff the band changes.
    g = gen(1)
    incr = (torch.rand(400, 30, dtype=DT, generator=g) - 0.5) * 1.9 * math.pi * 0.999
    incr[:, 0] = 0.0
    phi = incr.cumsum(-1)
    band = torch.floor(phi / math.pi + 0.5)
    expected = (band[:, 1:] != band[:, :-1]).sum(-1)
    res = morse.describe(planar_tangents(phi))
    assert torch.equal(res.count, expected)
    assert torch.equal(res.critical, band[:, 1:] != band[:, :-1])


@pytest.mark.parametrize("periods", [1, 2, 3])
def test_sine_curves(periods: int) -> None:
    n_links = 301
    s = (torch.arange(n_links, dtype=DT) + 0.3) / n_links
    phi = 2.0 * torch.sin(2.0 * math.pi * periods * s)  # amplitude 2 rad > π/2
    t = planar_tangents(phi[None])
    # Along +z: |φ| crosses π/2 four times per period. Along +x: φ crosses 0 at the 2m - 1 interior zeros.
    assert morse.morse_number(t, (0.0, 0.0, 1.0)).item() == 4 * periods
    assert morse.morse_number(t, (1.0, 0.0, 0.0)).item() == 2 * periods - 1


def test_invariances() -> None:
    g = gen(2)
    t = spatial_walk(300, 15, 0.5, g)
    v = unit(torch.randn(300, 3, dtype=DT, generator=g))
    count = morse.morse_number(t, v)
    assert torch.equal(morse.morse_number(t, -v), count)
    assert torch.equal(morse.morse_number(t, 3.7 * v), count)
    # Refining the chain (each link split into pieces with the same tangent) changes nothing.
    fine = t.repeat_interleave(3, dim=1)
    assert torch.equal(morse.morse_number(fine, v), count)
    assert torch.equal(morse.describe(fine).count, morse.describe(t).count)
    assert torch.equal(morse.describe(fine[:60], "max").count, morse.describe(t[:60], "max").count)
    # Rotating tangents and direction together changes nothing.
    r = rotation(g)
    assert torch.equal(morse.morse_number(rotate(t, r), v @ r.T), count)
    assert torch.equal(morse.describe(rotate(t, r)).count, morse.describe(t).count)
    assert torch.equal(morse.describe(rotate(t[:100], r), "max").count, morse.describe(t[:100], "max").count)


def test_batch_of_directions_matches_loop() -> None:
    g = gen(3)
    t = spatial_walk(20, 9, 0.7, g)
    v = unit(torch.randn(20, 3, dtype=DT, generator=g))
    batched = morse.morse_number(t, v)
    looped = torch.cat([morse.morse_number(t[i : i + 1], v[i]) for i in range(20)])
    assert torch.equal(batched, looped)


def test_margin_is_distance_to_nearest_circle() -> None:
    g = gen(4)
    t = spatial_walk(200, 11, 0.5, g)
    v = unit(torch.randn(3, dtype=DT, generator=g))
    res = morse.describe(t, v)
    expected = torch.asin((t @ v).abs().amin(-1))
    torch.testing.assert_close(res.margin, expected)
    # Inside the margin the count cannot change.
    counts = cap_counts(t, res.direction, 0.999 * res.margin, 200, g)
    assert torch.equal(counts, res.count[:, None].expand_as(counts))


def test_link_orthogonal_to_direction() -> None:
    # s = (1, 0, -1): a perturbed direction would count one joint; the exact one counts none.
    t = torch.tensor([[[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]], dtype=DT)
    res = morse.describe(t, (0.0, 0.0, 1.0))
    assert res.count.item() == 0
    assert not res.critical.any()
    assert res.margin.item() == 0.0
    assert res.ambiguous.item()
    assert morse.morse_number(t, (0.1, 0.0, 1.0)).item() == 1


def test_straight_and_single_link_curves() -> None:
    straight = torch.zeros(3, 6, 3, dtype=DT)
    straight[..., 2] = 1.0
    for name in morse.STRATEGIES:
        res = morse.describe(straight, name)
        assert torch.equal(res.count, torch.zeros(3, dtype=torch.long)), name
        assert res.critical.shape == (3, 5)
    assert torch.allclose(morse.describe(straight, "max").margin, torch.full((3,), math.pi / 2, dtype=DT))
    # Distal direction of a straight curve: every link is orthogonal to it (documented: ambiguous).
    assert morse.describe(straight, "distal").ambiguous.all()
    single = straight[:, :1]
    for name in morse.STRATEGIES:
        res = morse.describe(single, name)
        assert res.count.tolist() == [0, 0, 0] and res.critical.shape == (3, 0), name
    # A reversed link counts for every direction off its circle; "max" finds that single-circle value.
    flip = torch.tensor([[[0.0, 0.0, 1.0], [0.0, 0.0, -1.0], [0.0, 0.0, 1.0]]], dtype=DT)
    assert morse.describe(flip, "max").count.item() == 2


# ------------------------------------------------------------------------------------------ distal


def test_distal_j_arcs_count_zero() -> None:
    for n_links in (2, 5, 21, 100):
        for theta in (0.2, 1.0, 2.5, 3.1, math.pi - 1e-12, math.pi):
            res = morse.describe(arc(theta, n_links), "distal")
            assert res.count.item() == 0, (n_links, theta)
            v = res.direction[0]
            assert abs(float(v @ arc(theta, n_links)[0, -1])) < 1e-12


def test_distal_tip_link_never_counts() -> None:
    g = gen(5)
    t = spatial_walk(2000, 12, 0.6, g)
    res = morse.describe(t, "distal")
    assert not res.critical[:, -1].any()
    assert torch.equal(res.count, morse.morse_number(t[:, :-1], res.direction))
    tip = (res.direction * t[:, -1]).sum(-1)
    assert tip.abs().max() < 1e-12
    s = torch.einsum("bkd,bd->bk", t[:, :-1], res.direction)
    torch.testing.assert_close(res.margin, torch.asin(s.abs().amin(-1)))


def test_distal_s_curve_and_fallback() -> None:
    # Tangent angle rises from 0 to 0.8π, then falls to 0.3π: v ⟂ t_tip sees one interior crossing.
    s = torch.linspace(0.0, 1.0, 41, dtype=DT)
    phi = torch.where(s < 0.5, 1.6 * math.pi * s, 0.8 * math.pi - (s - 0.5) * math.pi)
    assert morse.describe(planar_tangents(phi[None]), "distal").count.item() == 1
    # Full circle: t_0 ∥ t_tip, the farthest link (φ = π, the middle) defines v, which lies along ±x.
    res = morse.describe(arc(2.0 * math.pi, 21), "distal")
    assert abs(abs(res.direction[0, 0].item()) - 1.0) < 1e-12
    assert res.count.item() == 1


# ------------------------------------------------------------------------------------------- max


def _max_suite(g: torch.Generator) -> list[tuple[str, torch.Tensor]]:
    """Named groups of equal-K curves: spatial, planar and (near-)degenerate."""
    groups = []
    for n_links, batch in ((3, 400), (4, 400), (5, 300), (6, 300), (9, 150), (13, 100), (21, 100)):
        groups.append(("spatial", spatial_walk(batch, n_links, 0.45, g)))
    for n_links in (5, 12, 21):
        groups.append(("planar", rotate(planar_walk(60, n_links, 0.5, g), rotation(g))))  # random plane
    dup = spatial_walk(60, 8, 0.5, g)
    groups.append(("duplicates", dup[:, [0, 1, 1, 2, 3, 4, 4, 4, 5, 6, 7]]))
    mixed = planar_walk(60, 16, 0.5, g)
    mixed[:, 8:] = spatial_walk(60, 8, 0.5, g) @ rotation(g).T
    groups.append(("half planar", mixed))  # the planar half's circles share a vertex
    # Near-degenerate: tiny cells exist that a dense search cannot see, so only exact >= dense holds.
    near = spatial_walk(60, 10, 0.5, g)
    near[:, 5] = unit(near[:, 2] + 1e-7 * torch.randn(60, 3, dtype=DT, generator=g))
    groups.append(("nearly parallel", near))
    almost = planar_walk(60, 14, 0.5, g)
    groups.append(("almost planar", unit(almost + 1e-6 * torch.randn(almost.shape, dtype=DT, generator=g))))
    almost = rotate(planar_walk(60, 12, 0.5, g), rotation(g))
    almost = unit(almost + 1e-11 * torch.randn(almost.shape, dtype=DT, generator=g))
    almost[:30, 7] = -almost[:30, 2]  # antiparallel links: one great circle
    groups.append(("almost planar, near the thresholds", almost))
    straight = torch.zeros(5, 12, 3, dtype=DT)
    straight[..., 2] = 1.0
    batch = [spatial_walk(40, 12, 0.5, g), almost[:40], planar_walk(40, 12, 0.5, g), straight]
    groups.append(("almost planar, mixed batch", torch.cat(batch)))  # all arrangement types in one chunk
    return groups


def test_exact_max_against_dense_search() -> None:
    g = gen(6)
    total = equal = 0
    for name, t in _max_suite(g):
        res = morse.describe(t, "max_exact")
        dense = dense_max(t)
        assert (res.count >= dense).all(), (
            name,
            t.shape,
            res.count[res.count < dense],
            dense[res.count < dense],
        )
        if not name.startswith(("nearly", "almost")):
            total += t.shape[0]
            equal += int((res.count == dense).sum())
            assert not res.ambiguous.any(), name
        # The returned direction reproduces the count, and so does every direction within its margin.
        assert torch.equal(morse.morse_number(t, res.direction), res.count), name
        assert (res.margin > 0).all(), name
        counts = cap_counts(t, res.direction, 0.999 * res.margin, 64, g)
        assert torch.equal(counts, res.count[:, None].expand_as(counts)), name
    assert equal / total > 0.97, (equal, total)


def test_exact_max_margin_is_near_best() -> None:
    # Compare the margin with the best margin over dense maximising directions (a lower bound on the best).
    g = gen(7)
    t = spatial_walk(300, 11, 0.45, g)
    res = morse.describe(t, "max")
    dirs = hemisphere(20_000)
    s = torch.einsum("bkd,nd->bkn", t, dirs)
    counts = ((s[:, :-1] * s[:, 1:]) < 0).sum(1)
    margin = torch.asin(s.abs().amin(1))
    best = torch.where(counts == res.count[:, None], margin, 0.0).amax(-1)
    ratio = res.margin / best.clamp(min=1e-300)
    assert (ratio[best > 0] > 0.5).float().mean() > 0.9
    assert ratio[best > 0].median() > 0.9


def test_planar_max_is_exact() -> None:
    # Planar: the maximum equals the best count over in-plane directions (lunes meet the plane).
    g = gen(8)
    t = planar_walk(200, 15, 0.6, g)
    psi = torch.linspace(0.0, math.pi, 20_001, dtype=DT)[:-1] + 1.234e-5
    dirs = torch.stack([torch.sin(psi), torch.zeros_like(psi), torch.cos(psi)], -1)
    assert torch.equal(morse.describe(t, "max").count, brute_counts(t, dirs).amax(-1))


def test_max_set_directions_are_maximisers() -> None:
    g = gen(9)
    t = torch.cat([spatial_walk(50, 9, 0.5, g), rotate(planar_walk(50, 9, 0.5, g), rotation(g))])
    res = morse.describe(t, "max_exact", return_max_set=True)
    ms = res.max_set
    assert ms is not None and ms.directions.shape[:2] == ms.valid.shape and ms.valid.any(-1).all()
    counts = torch.einsum("bkd,bcd->bkc", t, ms.directions)
    counts = ((counts[:, :-1] * counts[:, 1:]) < 0).sum(1)
    assert torch.equal(torch.where(ms.valid, counts, -1).amax(-1), res.count)
    assert (counts[ms.valid] == res.count[:, None].expand_as(counts)[ms.valid]).all()
    assert morse.describe(t, "max_exact").max_set is None
    with pytest.raises(ValueError, match="max_exact"):
        morse.describe(t, "max", return_max_set=True)


def tau_counts(s: torch.Tensor, tau: float) -> torch.Tensor:
    """τ-counts (…,) of projections ``s (…, K)``: sign changes between consecutive links with |s| > τ."""
    sign = torch.where(s.abs() > tau, s.sign(), torch.zeros_like(s))
    out = torch.zeros(s.shape[:-1], dtype=torch.long)
    last = torch.zeros(s.shape[:-1], dtype=s.dtype)
    for k in range(s.shape[-1]):
        out += (last * sign[..., k] < 0).long()
        last = torch.where(sign[..., k] != 0, sign[..., k], last)
    return out


def test_robust_max_against_dense_search() -> None:
    """The robust maximum is never below a dense search of the τ-count, is attained at its direction and
    holds on the cap of its margin; away from degenerate arrangements it is the exact maximum, unflagged."""
    g = gen(6)
    dirs = hemisphere(5_000)
    for name, t in _max_suite(g):
        res = morse.describe(t, "max")
        tau = float(res.tau[0])
        assert tau == morse.TAU
        dense = torch.cat(
            [tau_counts(torch.einsum("bkd,nd->bnk", x, dirs), tau).amax(-1) for x in t.split(50)]
        )
        assert (res.count >= dense).all(), (name, res.count[res.count < dense], dense[res.count < dense])
        assert torch.equal(morse.tau_count(t, res.direction, res.tau), res.count), name
        lo, hi = res.count_range.unbind(-1)
        assert ((lo <= res.count) & (res.count <= hi)).all(), name
        assert torch.equal(res.ambiguous, res.reason != 0), name
        assert torch.equal((lo < res.count) | (hi > res.count), (res.reason & 6) != 0), name
        v = res.direction
        e = unit(torch.randn(t.shape[0], 32, 3, dtype=DT, generator=g))
        e = unit(e - (e * v[:, None]).sum(-1, keepdim=True) * v[:, None])
        ang = 0.999 * res.margin[:, None, None] * torch.rand(t.shape[0], 32, 1, dtype=DT, generator=g)
        u = torch.cos(ang) * v[:, None] + torch.sin(ang) * e
        cap = tau_counts(torch.einsum("bkd,bnd->bnk", t, u), tau)
        assert torch.equal(cap, res.count[:, None].expand_as(cap)), name
        if not name.startswith(("nearly", "almost")):
            assert torch.equal(res.count, morse.describe(t, "max_exact").count), name
            assert not res.ambiguous.any(), name


def _vertex_inputs(t: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """Component-first tables of :func:`morse._vertex_counts` for unit tangents ``t``."""
    pairs = morse._pair_tables(t.shape[1], t.device)
    tl = t.permute(2, 1, 0).contiguous()
    ta, tb = tl[:, pairs.a], tl[:, pairs.b]
    cross = torch.linalg.cross(ta, tb, dim=0)
    size = torch.linalg.vector_norm(cross, dim=0)
    thr = morse.CONCURRENT_ABS + morse.CONCURRENT_REL / size
    return tl, cross / size, ta, tb, thr, size > morse.PARALLEL_EPS


def test_fast_and_general_wedge_counts_agree() -> None:
    t = spatial_walk(64, 10, 0.6, gen(10))
    tl, n, ta, tb, thr, _ = _vertex_inputs(t)
    nt = morse._dots0(tl, n)
    pairs = morse._pair_tables(10, t.device)
    sign = torch.where(nt.abs() > thr, nt.sign(), 0.0)
    fast = morse._wedge_counts_fast(sign, pairs)
    assert torch.equal(fast, morse._wedge_counts_general(tl, n, ta, tb, thr)[0])
    # ... and both match an explicit direction just off the vertex inside each wedge.
    ra, rb = torch.linalg.cross(tb, n, dim=0), torch.linalg.cross(n, ta, dim=0)
    for w, (s1, s2) in enumerate(zip(morse._SIGMA1, morse._SIGMA2, strict=True)):
        s = morse._dots0(tl, n + 1e-9 * (s1 * ra + s2 * rb))
        assert torch.equal(((s[1:] * s[:-1]) < 0).sum(0).to(fast.dtype), fast[w])


def test_float32_vertex_pass_matches_float64() -> None:
    g = gen(16)
    t = spatial_walk(200, 12, 0.5, g)
    # Links 5 and 9 nearly coplanar with links 2 and 3 (1e-6 off): float32 cannot decide those signs.
    for k in (5, 9):
        mix = torch.rand(100, 2, 1, dtype=DT, generator=g) - 0.5
        off = 1e-6 * torch.randn(100, 3, dtype=DT, generator=g)
        t[:100, k] = unit(mix[:, 0] * t[:100, 2] + mix[:, 1] * t[:100, 3] + off)
    t[150:, 7] = t[150:, 4]  # duplicates: parallel pairs and links through vertices
    inputs = _vertex_inputs(t)
    valid = inputs[-1]
    single, clear_single = morse._vertex_counts(*inputs, single=True)
    double, clear_double = morse._vertex_counts(*inputs, single=False)
    general, clear_general = morse._wedge_counts_general(*inputs[:-1])
    for counts in (double, general):
        assert torch.equal(torch.where(valid, single, -1), torch.where(valid, counts, -1))
    torch.testing.assert_close(clear_single[valid], clear_general[valid], rtol=1e-5, atol=1e-7)
    torch.testing.assert_close(clear_double[valid], clear_general[valid])


def test_sampled_never_exceeds_max() -> None:
    g = gen(11)
    t = spatial_walk(400, 15, 0.5, g)
    exact = morse.describe(t, "max").count
    for n in (20, 300):
        res = morse.describe(t, "sampled", n_directions=n)
        assert (res.count <= exact).all()
        assert torch.equal(morse.morse_number(t, res.direction), res.count)
    assert (morse.describe(t, "sampled", n_directions=3000).count == exact).float().mean() > 0.8


# ----------------------------------------------------------------------------------- misc and errors


def test_float32_input() -> None:
    t = spatial_walk(50, 10, 0.5, gen(12)).to(torch.float32)
    for name in morse.STRATEGIES:
        res = morse.describe(t, name)
        assert res.direction.dtype == torch.float32 and res.margin.dtype == torch.float32
        if name != "distal":
            assert torch.equal(morse.morse_number(t, res.direction), res.count)


def test_sphere_map_matches_morse_number() -> None:
    t = spatial_walk(4, 8, 0.6, gen(13))
    counts, dirs = morse.sphere_map(t, (12, 20))
    assert counts.shape == (4, 12, 20) and dirs.shape == (12, 20, 3)
    torch.testing.assert_close(torch.linalg.vector_norm(dirs, dim=-1), torch.ones(12, 20, dtype=DT))
    assert dirs[0, 0, 2] > 0.98 and dirs[-1, 0, 2] < -0.98
    flat = dirs.reshape(-1, 3)
    for i in range(4):
        expected = morse.morse_number(t[i : i + 1].expand(flat.shape[0], -1, -1), flat)
        assert torch.equal(counts[i].reshape(-1), expected)
    assert morse.sphere_map(t, 5)[0].shape == (4, 5, 10)


def test_class_names() -> None:
    assert [morse.class_name(c) for c in range(5)] == ["J", "C", "S", "S+1", "S+2"]
    assert morse.class_name(torch.tensor(1), "initial") == "C"
    assert morse.class_name(4, "max") == "M4"
    assert morse.class_name(2, "distal") == "M2"
    assert morse.class_name(1, "max", names={0: "flat", 1: "bent"}) == "bent"
    assert morse.class_name(3, "max", names={0: "flat", 1: "bent"}) == "bent+2"
    with pytest.raises(ValueError, match="non-negative"):
        morse.class_name(-1)


def test_label_all() -> None:
    t = spatial_walk(10, 6, 0.5, gen(14))
    out = morse.label_all(t, tol=1e-3)
    assert set(out) == {"initial", "distal", "max"}
    assert torch.equal(out["initial"].count, morse.describe(t).count)
    out = morse.label_all(t, ("sampled",), n_directions=50)
    assert set(out) == {"sampled"}


def test_input_validation() -> None:
    t = spatial_walk(2, 4, 0.5, gen(15))
    with pytest.raises(ValueError, match="'sideways'"):
        morse.describe(t, "sideways")
    with pytest.raises(ValueError, match="tangents"):
        morse.describe(t[0], "initial")
    with pytest.raises(ValueError, match="tangents"):
        morse.describe(t[:, :0])
    with pytest.raises(ValueError, match="tangents"):
        morse.morse_number(t[..., :2], (0.0, 0.0, 1.0))
    with pytest.raises(ValueError, match="v must be non-zero"):
        morse.morse_number(t, (0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="v must have shape"):
        morse.morse_number(t, torch.ones(3, 3))
    with pytest.raises(ValueError, match="direction"):
        morse.describe(t, (0.0, 0.0))
    bad = t.clone()
    bad[1, 2, 0] = float("nan")
    for name in (*morse.STRATEGIES, (1.0, 0.0, 0.0)):
        with pytest.raises(ValueError, match="tangents contains non-finite"):
            morse.describe(bad, name)
    with pytest.raises(ValueError, match="tangents contains non-finite"):
        morse.morse_number(bad, (0.0, 0.0, 1.0))


def test_sphere_map_tau_counts_match_tau_count_and_stay_below_the_robust_max() -> None:
    """With ``tau`` the map holds the τ-count of every grid direction (the definition, per direction), and
    the robust maximum bounds it from above (it is the maximum over the whole sphere)."""
    t = spatial_walk(3, 10, 0.5, gen(17))
    tau = torch.tensor([1e-6, 0.05, 0.2], dtype=DT)
    counts, dirs = morse.sphere_map(t, (16, 32), tau=tau)
    flat = dirs.reshape(-1, 3)
    robust = morse.describe(t, "max", tau=tau)
    for i in range(3):
        expected = morse.tau_count(t[i : i + 1].expand(flat.shape[0], -1, -1), flat, float(tau[i]))
        assert torch.equal(counts[i].reshape(-1), expected)
        assert int(counts[i].max()) <= int(robust.count[i])
    assert not torch.equal(counts[2], morse.sphere_map(t, (16, 32))[0][2])  # τ = 0.2 drops weak links
