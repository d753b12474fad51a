"""The compiled kernels of the morphology (morphnet.morphology.fused) against the torch forms they replace.

The torch forms (``fused.numba`` patched to None) are the reference: the robust maximum of planar curves
(exactly and nearly planar, in random planes, straight, with repeated and exactly orthogonal links, at
tolerances whose bands nearly touch, tiny and large), the per-link fields of a robust label, and the
companion tangents of the error estimate (bit for bit, planar and spatial scenes).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import pytest
import torch

from morphnet import Scene
from morphnet.morphology import certify, fused, morse
from morphnet.physics.equilibrium import SolverOptions
from morphnet.physics.feasible import random_actuations

DT = torch.float64

pytestmark = pytest.mark.skipif(fused.numba is None, reason="numba is not installed")


def unit(x: torch.Tensor) -> torch.Tensor:
    return x / torch.linalg.vector_norm(x, dim=-1, keepdim=True)


def planar(n: int, k: int, scale: float, gen: torch.Generator) -> torch.Tensor:
    """``n`` curves of ``k`` links in the x–z plane with random turning angles of size ``scale``."""
    phi = torch.cumsum(torch.randn(n, k, generator=gen, dtype=DT) * scale, -1)
    return torch.stack((torch.sin(phi), torch.zeros_like(phi), torch.cos(phi)), -1)


def families(gen: torch.Generator) -> dict[str, torch.Tensor]:
    rot = torch.linalg.qr(torch.randn(3, 3, generator=gen, dtype=DT))[0]
    degenerate = planar(60, 21, 0.5, gen)
    degenerate[:20] = unit((degenerate[:20] * 4).round())  # repeated and exactly orthogonal links
    degenerate[20:30] = degenerate[20:30, :1]  # straight
    degenerate[30:40, 5:9] = degenerate[30:40, 5:6]  # a straight piece
    nearly = planar(40, 21, 0.4, gen)
    nearly[..., 1] = 1e-9 * torch.randn(40, 21, generator=gen, dtype=DT)  # within τ/20 of the plane
    off = planar(20, 21, 0.4, gen)
    off[..., 1] = 1e-4 * torch.randn(20, 21, generator=gen, dtype=DT)  # not planar: the torch path
    return {
        "smooth": planar(200, 21, 0.3, gen),
        "wild": planar(100, 21, 1.5, gen),
        "short": planar(40, 3, 0.8, gen),
        "long": planar(20, 64, 0.4, gen),
        "rotated": planar(100, 21, 0.4, gen) @ rot.T,
        "degenerate": unit(degenerate),
        "nearly": unit(nearly),
        "mixed": unit(torch.cat([off, planar(20, 21, 0.4, gen)])),
    }


def reference(monkeypatch: pytest.MonkeyPatch, fn, *args, **kwargs):
    with monkeypatch.context() as m:
        m.setattr(fused, "numba", None)
        return fn(*args, **kwargs)


@pytest.mark.parametrize("tau", [None, 1e-11, 3e-10, 1e-3, 0.05, 0.45])
def test_planar_robust_max_equals_the_torch_path(monkeypatch: pytest.MonkeyPatch, tau: float | None) -> None:
    """Counts, brackets, reasons and critical joints equal, directions and margins equal to rounding; on
    degenerate curves (repeated links: many links at the same smallest |v·t_k|) the margin ascent's steps are
    accepted or not by rounding, in both forms, so only the counts and brackets must agree there (and the
    direction must realise the count)."""
    gen = torch.Generator().manual_seed(11)
    for name, t in families(gen).items():
        got = morse.describe(t, "max", tau=tau)
        ref = reference(monkeypatch, morse.describe, t, "max", tau=tau)
        exact = ("count", "count_range", "tau")
        if name != "degenerate":
            exact += ("reason", "ambiguous", "critical")
            assert float((got.direction - ref.direction).abs().max()) <= 1e-12, (name, tau)
            assert float((got.margin - ref.margin).abs().max()) <= 1e-12, (name, tau)
        for field in exact:
            assert torch.equal(getattr(got, field), getattr(ref, field)), (name, tau, field)
        assert torch.equal(morse.tau_count(t, got.direction, got.tau), got.count), (name, tau)


def test_sweep_counts_every_cell_like_the_direct_scan(monkeypatch: pytest.MonkeyPatch) -> None:
    """The incremental sweep against the torch scan at tolerances around the gap where it switches to the
    direct scan (bands of width 2 asin τ close to ``GAP_SAFE``) and with breakpoints of different links
    closer than ``GAP_SAFE``."""
    gen = torch.Generator().manual_seed(3)
    t = planar(120, 21, 0.4, gen)
    in_plane = torch.tensor([1.0, 0.0, 1.0], dtype=DT)
    t[:40, 10] = unit(t[:40, 9] + 1e-10 * torch.randn(40, 3, generator=gen, dtype=DT) * in_plane)
    normal = torch.tensor([0.0, 1.0, 0.0], dtype=DT).expand(t.shape[0], 3).contiguous()
    half = math.sin(fused.GAP_SAFE / 2)
    tau = torch.tensor([0.3 * half, 0.5 * half, 0.51 * half, 2 * half, 1e-6, 0.2], dtype=DT)
    tau = tau.expand(t.shape[0], 6)
    best, dirs = morse._planar_maxima(t, normal, tau.contiguous())
    ref_best, ref_dirs = reference(monkeypatch, morse._planar_maxima, t, normal, tau.contiguous())
    assert torch.equal(best, ref_best)
    assert float((dirs - ref_dirs).abs().max()) <= 1e-12


def test_label_fields_equal_the_torch_forms() -> None:
    """Counts along a direction, holding-radius minima and critical joints, with links exactly at ±τ and
    exactly orthogonal to the direction."""
    gen = torch.Generator().manual_seed(5)
    t = unit(torch.randn(300, 17, 3, generator=gen, dtype=DT))
    v = unit(torch.randn(300, 3, generator=gen, dtype=DT))
    t[:50, 4] = unit(torch.linalg.cross(v[:50], t[:50, 4], dim=-1))  # orthogonal to v
    tau = torch.full((300,), 1e-3, dtype=DT)
    tau[50:100] = morse._dots(t[50:100], v[50:100])[:, 7].abs()  # link 7 exactly at the tolerance
    levels = torch.stack([tau / 2, tau, 2 * tau], -1)
    here = torch.empty(300, 3, dtype=torch.long)
    low = t.new_empty(300, 2)
    critical = torch.empty(300, 16, dtype=torch.bool)
    fused.label_fields(*(x.contiguous().numpy() for x in (t, v, levels, tau, here, low, critical)))
    s = morse._dots(t, v)
    assert torch.equal(here, morse._changes(morse._strong_sign(s[:, None], levels[..., None])))
    assert torch.equal(low, morse._strong_lows(s, levels[:, 1:]))
    assert torch.equal(critical, morse._strong_critical(s, tau[:, None]))


@pytest.mark.parametrize("name", ["mag3_planar", "mag3_spatial"])
def test_companion_tangents_are_bit_identical(monkeypatch: pytest.MonkeyPatch, name: str) -> None:
    """The error estimate (companion tangents compiled) equals the torch form bit for bit, including rest
    states (small rotation vectors: the series branch), where torch's vectorised norms use fused
    multiply-adds as the kernels do (AVX2 and later); to rounding elsewhere."""
    scene = Scene.from_config(name)
    u = torch.as_tensor(random_actuations(*scene.bounds, scene.field_max, 64, np.random.default_rng(2)))
    u[:4] = 0.0
    opts = SolverOptions(dtype=DT)
    eq = scene.solve(u, options=opts)
    got = certify.estimate_error(scene, eq, options=opts)
    ref = reference(monkeypatch, certify.estimate_error, scene, eq, options=opts)
    fused_norms = torch.backends.cpu.get_cpu_capability() in ("AVX2", "AVX512")
    for field in ("tangent", "tip", "min_eigenvalue", "extrapolated", "valid"):
        a, b = getattr(got, field), getattr(ref, field)
        assert torch.equal(a, b) if fused_norms else torch.allclose(a, b, rtol=1e-12, atol=1e-14), field


def test_distal_direction_is_bit_identical(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every rule of the distal direction: t_0's projection, the farthest link where t_0 is parallel to the
    tip, the least aligned world axis for straight curves (ties between axes included)."""
    gen = torch.Generator().manual_seed(4)
    t = unit(torch.randn(400, 21, 3, generator=gen, dtype=DT))
    t[:50] = t[:50, -1:]  # straight
    t[50:100, 0] = t[50:100, -1]  # t_0 parallel to the tip
    t[100:150] = unit(t[100:150] * torch.tensor([1.0, 0.0, 1.0], dtype=DT))  # planar
    t[150:160] = torch.tensor([0.0, 0.0, 1.0], dtype=DT)  # straight along an axis: tied axes
    t[160:170] = torch.tensor([1.0, 1.0, 0.0], dtype=DT) / math.sqrt(2)
    got = morse.distal_direction(t)
    assert torch.equal(got, reference(monkeypatch, morse.distal_direction, t))


def test_kernel_threads_leave_labels_and_certificates_bit_identical() -> None:
    """The label and certificate kernels (robust max, label fields, distal direction, companion tangents)
    run a large batch in chunks on the kernel threads: every label field, flag and error estimate equals
    the one-thread call's exactly."""
    scene = Scene.from_config("mag3_planar")
    u = torch.as_tensor(random_actuations(*scene.bounds, scene.field_max, 600, np.random.default_rng(3)))
    opts = SolverOptions(dtype=DT)
    eq = scene.solve(u, options=opts)
    strategies = ("initial", "distal", "max")

    def run(threads: int) -> tuple[Any, ...]:
        before = torch.get_num_threads()
        torch.set_num_threads(threads)
        try:
            labels, error = certify.label_equilibria(scene, eq, strategies, options=opts)
            flags, error = certify.certify(scene, eq, labels, options=opts, error=error)
            return labels, flags, error
        finally:
            torch.set_num_threads(before)

    def same(x: Any, y: Any) -> bool:
        """Every tensor field of two result dataclasses equal (NaNs in the same places)."""
        for f in dataclasses.fields(x):
            a, b = getattr(x, f.name), getattr(y, f.name)
            if isinstance(a, torch.Tensor) and not torch.equal(a, b):
                assert a.is_floating_point() and torch.equal(a.nan_to_num(7.0), b.nan_to_num(7.0)), f.name
        return True

    one, two = run(1), run(2)
    for s in strategies:
        assert same(one[0][s], two[0][s]) and torch.equal(one[1][s], two[1][s])
    assert same(one[2], two[2])
