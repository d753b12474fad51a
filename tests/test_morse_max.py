"""The maximum over the sphere against a brute-force oracle (morphnet.morphology.morse).

``"max_exact"`` (the degenerate-cell maximum of the raw count) and ``"max"`` (the robust maximum of the
τ-count) are checked against an independent oracle: a dense sweep over 10⁶ Fibonacci directions of a
hemisphere (the count is even in ``v``: 2·10⁶ directions of the sphere) followed by a local refinement
around the best ones, counted by the definition in float64. Any direction's count is a lower bound of the
maximum, so neither may ever be below the oracle. Families: the shipped scenes' equilibria (unperturbed
and perturbed by 1e-15 … 1e-6), the independent Cosserat curves of ``/work/shared/data`` (resampled too),
exactly and nearly planar and helical sections, and random smooth curves of 21 … 500 links. The robust
label must also hold on a cap of its margin, lie in its own bracket, and survive perturbations of the
tangents below τ/2 wherever it is not flagged.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from morphnet import Scene
from morphnet.morphology import fused, morse
from morphnet.physics.config import list_scenes
from morphnet.physics.feasible import random_actuations

DT = torch.float64
SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "cosserat_mag3_spatial_curves.npz"


def unit(x: torch.Tensor) -> torch.Tensor:
    return x / torch.linalg.vector_norm(x, dim=-1, keepdim=True)


# ------------------------------------------------------------------------------------------- oracle


def hemisphere(n: int) -> torch.Tensor:
    """``n`` quasi-uniform directions with z > 0 (the upper half of a Fibonacci lattice of 2n points)."""
    i = torch.arange(2 * n, dtype=DT)
    z = 1.0 - (2.0 * i + 1.0) / (2 * n)
    r = torch.sqrt((1.0 - z * z).clamp(min=0.0))
    phi = i * math.pi * (3.0 - math.sqrt(5.0))
    return torch.stack([r * torch.cos(phi), r * torch.sin(phi), z], -1)[:n]


def count_by_definition(s: torch.Tensor, tau: float) -> torch.Tensor:
    """Sign changes of ``s (…, K)``: raw (``(s_{i-1}) (s_i) < 0``) for ``tau = 0``, else between consecutive
    entries with ``|s| > tau`` (a loop over the links, independent of the library's vectorised code)."""
    if tau == 0.0:
        return ((s[..., 1:] * s[..., :-1]) < 0).sum(-1)
    count = torch.zeros(s.shape[:-1], dtype=torch.long)
    last = torch.zeros(s.shape[:-1], dtype=s.dtype)  # sign of the last strong entry (0: none yet)
    for k in range(s.shape[-1]):
        strong = s[..., k].abs() > tau
        sign = torch.where(strong, s[..., k].sign(), torch.zeros_like(last))
        count += (strong & (last * sign < 0)).long()
        last = torch.where(strong, sign, last)
    return count


def oracle(t: torch.Tensor, tau: float, n_dirs: int = 1_000_000, top: int = 16, seed: int = 0):
    """Largest raw count and largest τ-count found over ``n_dirs`` directions of the sphere (the count is
    even in ``v``: ``n_dirs / 2`` of a hemisphere) plus a local refinement: two ``(B,)`` tensors.

    The sweep runs in float32 and only trusts directions farther than ``τ + 1e-6`` (sine) from every great
    circle (there a float32 sign is right and the τ-count is the raw count); the best ``top`` per curve are
    recounted in float64 and refined by random steps of 3e-2 … 1e-6 rad that keep any gain, once for each
    count.
    """
    t64 = unit(t.to(DT))
    t32 = t64.float()
    b, k = t.shape[:2]
    n_half = n_dirs // 2
    dirs = hemisphere(n_half)
    d32 = dirs.float()
    best_c = torch.full((b, top), -1, dtype=torch.long)
    best_i = torch.zeros((b, top), dtype=torch.long)
    block = max(256, (1 << 23) // max(b * k, 1))
    for d0 in range(0, n_half, block):
        s = torch.einsum("bkd,nd->bnk", t32, d32[d0 : d0 + block])
        c = ((s[..., 1:] > 0) != (s[..., :-1] > 0)).sum(-1)
        c = torch.where(s.abs().amin(-1) > tau + 1e-6, c, -1)
        idx = torch.arange(d0, d0 + s.shape[1]).expand(b, -1)
        allc, alli = torch.cat([best_c, c], 1), torch.cat([best_i, idx], 1)
        sel = allc.topk(top, dim=1).indices
        best_c, best_i = allc.gather(1, sel), alli.gather(1, sel)
    gen = torch.Generator().manual_seed(seed)
    found = []
    for level in (0.0, tau):

        def counts(u: torch.Tensor, level: float = level) -> torch.Tensor:
            return count_by_definition(torch.einsum("bkd,bmd->bmk", t64, u), level)

        v = dirs[best_i]  # (b, top, 3)
        c = counts(v)
        for radius in (3e-2, 1e-2, 3e-3, 1e-3, 3e-4, 1e-4, 3e-5, 1e-5, 3e-6, 1e-6):
            for _ in range(2):
                u = unit(v[:, :, None] + radius * torch.randn(b, top, 8, 3, dtype=DT, generator=gen))
                cu = counts(u.reshape(b, -1, 3)).reshape(b, top, 8)
                cj, j = cu.max(-1)
                better = cj > c
                pick = u.gather(2, j[..., None, None].expand(-1, -1, 1, 3))[:, :, 0]
                v = torch.where(better[..., None], pick, v)
                c = torch.where(better, cj, c)
        found.append(c.amax(1))
    return found[0], found[1]


def check(t: torch.Tensor, name: str, n_dirs: int = 1_000_000, robust_equals_exact: bool = False) -> None:
    """Both maxima against the oracle and the robust label's own guarantees."""
    exact = morse.describe(t, "max_exact")
    robust = morse.describe(t, "max")
    tau = float(robust.tau[0])
    raw, strong = oracle(t, tau, n_dirs)
    assert (exact.count >= raw).all(), (name, exact.count, raw)
    assert (robust.count >= strong).all(), (name, robust.count, strong)
    cross_check(t, exact, robust, name)
    assert torch.equal(morse.morse_number(t, exact.direction), exact.count), name
    assert torch.equal(morse.tau_count(t, robust.direction, robust.tau), robust.count), name
    lo, hi = robust.count_range[:, 0], robust.count_range[:, 1]
    assert ((lo <= robust.count) & (robust.count <= hi)).all(), name
    assert torch.equal(robust.ambiguous, robust.reason != 0), name
    # every direction within the margin has the label's τ-count
    gen = torch.Generator().manual_seed(1)
    e = unit(torch.randn(t.shape[0], 64, 3, dtype=DT, generator=gen))
    e = unit(e - (e * robust.direction[:, None]).sum(-1, keepdim=True) * robust.direction[:, None])
    ang = 0.999 * robust.margin[:, None, None] * torch.rand(t.shape[0], 64, 1, dtype=DT, generator=gen)
    u = torch.cos(ang) * robust.direction[:, None] + torch.sin(ang) * e
    cap = count_by_definition(torch.einsum("bkd,bmd->bmk", unit(t.to(DT)), u), tau)
    assert torch.equal(cap, robust.count[:, None].expand_as(cap)), name
    if robust_equals_exact:
        assert torch.equal(robust.count, exact.count), name
        assert not robust.ambiguous.any(), name


def cross_check(t: torch.Tensor, exact: morse.MorseResult, robust: morse.MorseResult, name: str) -> None:
    """Every direction's count bounds each maximum from below: the other maximum's direction and the
    sampled strategy's directions."""
    sampled = morse.describe(t, "sampled", n_directions=2000).direction
    for v in (robust.direction, sampled):
        assert (exact.count >= morse.morse_number(t, v)).all(), name
    for v in (exact.direction, sampled):
        assert (robust.count >= morse.tau_count(t, v, robust.tau)).all(), name


# ------------------------------------------------------------------------------------------- curves


def rotate_about(t: torch.Tensor, omega: torch.Tensor) -> torch.Tensor:
    """Rodrigues rotation of ``t (…, 3)`` by the rotation vectors ``omega (…, 3)``."""
    angle = torch.linalg.vector_norm(omega, dim=-1, keepdim=True)
    axis = omega / angle.clamp(min=1e-300)
    cos, sin = torch.cos(angle), torch.sin(angle)
    return (
        t * cos
        + torch.linalg.cross(axis, t, dim=-1) * sin
        + axis * (axis * t).sum(-1, keepdim=True) * (1 - cos)
    )


def integrate(omega: torch.Tensor) -> torch.Tensor:
    """Tangents ``(B, K, 3)`` from +z turned by the per-link rotation vectors ``omega (B, K - 1, 3)``
    (space frame)."""
    t = [torch.tensor([0.0, 0.0, 1.0], dtype=DT).expand(omega.shape[0], 3)]
    for k in range(omega.shape[1]):
        t.append(unit(rotate_about(t[-1], omega[:, k])))
    return torch.stack(t, 1)


def smooth_curves(batch: int, n_links: int, turning: float, gen: torch.Generator) -> torch.Tensor:
    """Random smooth spatial curves: the rotation rate is a random sum of 4 Fourier modes per axis, total
    turning about ``turning`` rad."""
    s = (torch.arange(n_links - 1, dtype=DT) + 0.5) / (n_links - 1)
    modes = torch.arange(4, dtype=DT)
    coef = torch.randn(batch, 3, 4, 2, dtype=DT, generator=gen) / (1 + modes)[:, None]
    phase = 2 * math.pi * modes[:, None] * s  # (4, K - 1)
    rate = (coef[..., 0, None] * torch.cos(phase) + coef[..., 1, None] * torch.sin(phase)).sum(
        -2
    )  # (b, 3, K-1)
    return integrate(rate.transpose(1, 2) * turning / (n_links - 1))


def sectioned_curves(batch: int, n_links: int, gen: torch.Generator, kinds: tuple[str, ...]) -> torch.Tensor:
    """Curves made of sections of constant rotation vector: ``"planar"`` (about the same axis as the first
    planar section), ``"helix"`` (a random axis: the tangent sweeps a cone) or ``"random"`` (a random
    walk)."""
    per = (n_links - 1) // len(kinds)
    omega = torch.zeros(batch, n_links - 1, 3, dtype=DT)
    normal = unit(torch.randn(batch, 3, dtype=DT, generator=gen) * torch.tensor([1.0, 1.0, 0.0], dtype=DT))
    for j, kind in enumerate(kinds):
        sl = slice(j * per, (j + 1) * per if j < len(kinds) - 1 else n_links - 1)
        rate = (0.6 + 2.0 * torch.rand(batch, 1, generator=gen, dtype=DT)) / (n_links - 1)
        if kind == "planar":
            omega[:, sl] = (rate * normal)[:, None]
        elif kind == "helix":
            omega[:, sl] = (rate * unit(torch.randn(batch, 3, dtype=DT, generator=gen)))[:, None]
        else:
            n = omega[:, sl].shape[1]
            omega[:, sl] = 0.4 * torch.randn(batch, n, 3, dtype=DT, generator=gen) / math.sqrt(n_links)
    return integrate(omega)


def perturb(t: torch.Tensor, eps: float, gen: torch.Generator) -> torch.Tensor:
    return unit(t + eps * torch.randn(t.shape, dtype=t.dtype, generator=gen)) if eps else t


@pytest.fixture(scope="module")
def scene_tangents() -> dict[str, torch.Tensor]:
    """Tangents of a few stable equilibria of every shipped scene."""
    out = {}
    for k, name in enumerate(list_scenes()):
        scene = Scene.from_config(name)
        u = random_actuations(*scene.bounds, scene.field_max, 6, np.random.default_rng(40 + k))
        eq = scene.solve(u)
        out[name] = eq.tangents[eq.converged & eq.stable].to(DT)[:3]
    return out


def cosserat_tangents(n_links: int | None = None) -> torch.Tensor:
    """Tangents of the two Cosserat curves, optionally resampled (by arc length) to ``n_links`` links."""
    if not SHARED.exists():
        pytest.skip(f"shared data not found: {SHARED}")
    p = torch.tensor(np.load(SHARED)["positions"], dtype=DT)  # (2, 101, 3)
    if n_links is not None:
        seg = torch.linalg.vector_norm(p[:, 1:] - p[:, :-1], dim=-1)
        s = torch.cat([torch.zeros(2, 1, dtype=DT), seg.cumsum(-1)], -1)
        q = []
        for i in range(2):
            grid = torch.linspace(0.0, float(s[i, -1]), n_links + 1, dtype=DT)
            q.append(torch.stack([torch.from_numpy(np.interp(grid, s[i], p[i, :, c])) for c in range(3)], -1))
        p = torch.stack(q)
    return unit(p[:, 1:] - p[:, :-1])


# -------------------------------------------------------------------------------------------- tests


def test_oracle_counts_by_definition() -> None:
    """The oracle's τ-count is the count of the sequence of strong entries; τ = 0 gives the raw count."""
    s = torch.tensor([[0.5, 1e-3, -0.5, 2e-3, -0.4, 0.3], [0.5, -1e-3, 0.5, -0.5, 0.0, 0.5]], dtype=DT)
    assert count_by_definition(s, 0.01).tolist() == [2, 2]
    assert count_by_definition(s, 0.0).tolist() == [4, 3]


def test_cosserat_curves() -> None:
    """The independent Cosserat curves (100 links): the exact maximum of the issue's example went to the
    base tangent's count 0 (every maximising cell below float64 resolution); both maxima now reach the
    oracle, and the robust label is 3 on both, unflagged, whatever the resampling and 1e-9 of noise."""
    t = cosserat_tangents()
    check(t, "cosserat")
    robust = morse.describe(t, "max")
    assert robust.count.tolist() == [3, 3] and not robust.ambiguous.any()
    gen = torch.Generator().manual_seed(2)
    for n_links in (21, 30, 50, 80):
        r = morse.describe(cosserat_tangents(n_links), "max")
        assert r.count.tolist() == [3, 3] and not r.ambiguous.any(), n_links
    noisy = perturb(t, 1e-9, gen)
    assert morse.describe(noisy, "max").count.tolist() == [3, 3]
    raw, _ = oracle(noisy, 1e-6, 200_000)
    assert (morse.describe(noisy, "max_exact").count >= raw).all()


@pytest.mark.parametrize("eps", [0.0, 1e-12])
def test_shipped_scenes_equilibria(scene_tangents, eps: float) -> None:
    """One equilibrium of every shipped scene, exact and perturbed by 1e-12 (independent Gaussian components,
    renormalised); the other perturbations and more equilibria in the slow sweep."""
    gen = torch.Generator().manual_seed(3)
    t = torch.cat([perturb(x[:1], eps, gen) for x in scene_tangents.values()])
    check(t, f"scenes {eps}")


@pytest.mark.slow
@pytest.mark.parametrize("eps", [0.0, 1e-15, 1e-12, 1e-9, 1e-6])
def test_shipped_scenes_equilibria_sweep(scene_tangents, eps: float) -> None:
    gen = torch.Generator().manual_seed(9)
    t = torch.cat([perturb(x, eps, gen) for x in scene_tangents.values()])
    check(t, f"scenes {eps}")


def test_mag3_spatial_many_perturbed() -> None:
    """200 mag3_spatial equilibria perturbed by 1e-12: neither maximum below another direction's count (the
    exact maximum used to fall to 1 or 2, unflagged, where other directions count 3); the robust label is
    the unperturbed one."""
    scene = Scene.from_config("mag3_spatial")
    eq = scene.solve(random_actuations(*scene.bounds, scene.field_max, 200, np.random.default_rng(11)))
    t = eq.tangents[eq.converged & eq.stable].to(DT)
    gen = torch.Generator().manual_seed(12)
    ref = morse.describe(t, "max")
    for eps in (1e-12, 1e-9):
        tp = perturb(t, eps, gen)
        exact, robust = morse.describe(tp, "max_exact"), morse.describe(tp, "max")
        cross_check(tp, exact, robust, f"mag3 {eps}")
        assert torch.equal(robust.count, ref.count) and not robust.ambiguous.any()


def test_mag3_spatial_labels_survive_rounding(scene_tangents) -> None:
    """mag3_spatial (its distal section is a planar arc: every circle of it passes through its pole): the
    robust label is the same on the float64 solution, perturbed by 1e-12 and rounded to float32."""
    t = scene_tangents["mag3_spatial"]
    gen = torch.Generator().manual_seed(4)
    ref = morse.describe(t, "max")
    for other in (perturb(t, 1e-12, gen), perturb(t, 1e-9, gen), t.float()):
        got = morse.describe(other, "max")
        assert torch.equal(got.count, ref.count) and not got.ambiguous.any()


SECTIONS = (
    ("planar",),
    ("planar", "helix"),
    ("helix", "helix"),
    ("random", "planar", "random"),
    ("helix", "planar", "helix"),
)


@pytest.mark.parametrize("eps", [0.0, 1e-12, 1e-8])
def test_planar_and_helical_sections(eps: float) -> None:
    """Exactly planar and helical sections (every circle of a planar section passes through its pole; a
    helix's circles envelope a cone) and, perturbed, nearly so."""
    gen = torch.Generator().manual_seed(5)
    t = torch.cat([sectioned_curves(1, 31, gen, kinds) for kinds in SECTIONS])
    check(perturb(t, eps, gen), f"sections {eps}")


@pytest.mark.parametrize(("n_links", "batch"), [(21, 4), (60, 2), (150, 1)])
def test_random_smooth_curves(n_links: int, batch: int) -> None:
    gen = torch.Generator().manual_seed(6)
    check(smooth_curves(batch, n_links, 8.0, gen), f"smooth {n_links}")


@pytest.mark.slow
@pytest.mark.parametrize("n_links", [21, 40, 80, 200, 500])
@pytest.mark.parametrize("eps", [0.0, 1e-15, 1e-12, 1e-9, 1e-6])
def test_random_smooth_and_sectioned_sweep(n_links: int, eps: float) -> None:
    """The heavier sweep: smooth and sectioned curves of 21 … 500 links, perturbed by 1e-15 … 1e-6."""
    gen = torch.Generator().manual_seed(7 + n_links)
    batch = 6 if n_links <= 80 else 2
    curves = [smooth_curves(batch, n_links, 10.0, gen)]
    curves.append(sectioned_curves(batch, n_links, gen, ("helix", "planar", "random")))
    for t in curves:
        check(perturb(t, eps, gen), f"sweep {n_links} {eps}")


def test_robust_label_is_stable_below_half_tau() -> None:
    """Perturbations of the tangents by less than τ/2 never change a label that is not flagged ambiguous
    (on either side); float32 rounding is such a perturbation."""
    gen = torch.Generator().manual_seed(8)
    t = torch.cat(
        [smooth_curves(40, 25, 8.0, gen), sectioned_curves(40, 25, gen, ("helix", "planar", "random"))]
    )
    ref = morse.describe(t, "max")
    tau = float(ref.tau[0])
    for other in (perturb(t, 0.2 * tau, gen), t.float(), perturb(t, 0.2 * tau, gen)):
        got = morse.describe(other, "max")
        clear = ~ref.ambiguous & ~got.ambiguous
        assert torch.equal(got.count[clear], ref.count[clear])
        assert float(clear.double().mean()) > 0.95


def test_compiled_planar_sweep_equals_the_torch_scan(monkeypatch: pytest.MonkeyPatch) -> None:
    """The in-plane maxima of the compiled sweep and of the torch scan: the same counts everywhere, the same
    cells on generic curves (on straight and exactly orthogonal links cells of zero width tie, and which of
    them comes first is decided by rounding, in both)."""
    if fused.numba is None:
        pytest.skip("numba is not installed")
    g = torch.Generator().manual_seed(5)
    for k in (2, 21, 64):
        phi = torch.cumsum(torch.randn(40, k, generator=g, dtype=DT) * 0.6, -1)
        phi[:4] = 0.0  # straight
        phi[4:8] = torch.where(torch.arange(k) % 2 == 0, 0.0, math.pi / 2)  # exactly orthogonal links
        plane = torch.stack((torch.sin(phi), torch.zeros_like(phi), torch.cos(phi)), -1)
        rot = torch.linalg.qr(torch.randn(3, 3, generator=g, dtype=DT))[0]
        y = torch.tensor([0.0, 1.0, 0.0], dtype=DT)
        for t, normal in ((plane, y.expand(40, 3)), (plane @ rot.T, (y @ rot.T).expand(40, 3))):
            tau = torch.rand(t.shape[0], 6, generator=g, dtype=DT) * 0.3
            tau[:, 0], tau[:, 1] = 0.0, 1.5
            best, dirs = morse._planar_maxima(t, normal.contiguous(), tau)
            with monkeypatch.context() as m:
                m.setattr(fused, "numba", None)
                ref_best, ref_dirs = morse._planar_maxima(t, normal.contiguous(), tau)
            assert torch.equal(best, ref_best)
            assert float((dirs - ref_dirs)[8:, 2:].abs().max()) <= 1e-12
