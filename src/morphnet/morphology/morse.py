"""Discrete Morse descriptor of a robot centreline (docs/physics.md §6).

The centreline is a chain of ``K`` links with unit tangents ``t_0 … t_{K-1}`` (link 0 is the base link);
joint ``i`` (``1 ≤ i ≤ N = K - 1``) sits between links ``i - 1`` and ``i``. Along a unit direction ``v``
the height function ``f(s) = p(s)·v`` has a critical point at joint ``i`` when
``(v·t_{i-1}) (v·t_i) < 0`` (strict); the ends never count. The count is constant on the open cells of
the arrangement of the great circles ``t_k^⊥`` on the sphere of directions, so the angular margin
``min_k asin|v·t_k|`` is the smallest rotation of ``v`` that could change it.

Degenerate-input rule: a link exactly orthogonal to ``v`` gives a zero factor, so the joints next to it
are not counted (the count at ``v`` is then at most the count of every nearby direction); such samples
have margin 0 and are flagged ambiguous.

Direction strategies (see :func:`describe`): ``"initial"`` (base tangent), ``"distal"`` (orthogonal to
the tip link), ``"max"`` (the robust maximum over the sphere: the largest τ-count, which skips links with
``|v·t_k| ≤ τ``, well posed under perturbations of the tangents below the tolerance), ``"max_exact"``
(the exact maximum of the raw count over the cells of the arrangement, thin cells included),
``"sampled"`` (the seed's search over quasi-uniform directions) and any fixed vector.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, NamedTuple

import torch
from torch import Tensor

from morphnet.morphology import fused
from morphnet.physics.so3 import dot

__all__ = [
    "CLASS_NAMES",
    "REASONS",
    "STRATEGIES",
    "TAU",
    "MaxSet",
    "MorseResult",
    "as_direction",
    "class_name",
    "default_tau",
    "describe",
    "distal_direction",
    "fibonacci_sphere",
    "label_all",
    "morse_number",
    "sphere_map",
    "tau_count",
]

STRATEGIES = ("initial", "distal", "max", "max_exact", "sampled")

CLASS_NAMES: dict[str, dict[int, str]] = {"initial": {0: "J", 1: "C", 2: "S"}}

# Numerical knobs. Tangents are unit vectors, so every threshold below is the sine of an angle.
PARALLEL_EPS = 1e-9
"""Two links with ``|t_a × t_b|`` below this share one great circle: their pair makes no vertex."""
CONCURRENT_ABS = 1e-12
CONCURRENT_REL = 1e-14
"""A great circle passes through the vertex ``n_ab`` when ``|n_ab·t_c| ≤ ABS + REL / |t_a × t_b|``: the
relative part covers the rounding error of ``n_ab``, which grows as the pair becomes parallel."""
ROBUST_MARGIN = 1e-13
"""Candidate directions of the exact maximum closer than this (radians) to a circle are not trusted."""
NEAR_PLANAR = 1e-7
"""Non-planar curves with every ``|n·t_k| ≤`` this for the plane normal ``n`` of their most spread pair
also get the planar (lune-midpoint) candidates of that plane in the exact maximum."""
DISTAL_EPS = 1e-9
"""``|t_0 × t_tip|`` below this switches the distal direction to its fallback rule."""

TAU = 1e-6
"""Default tolerance τ of the robust ``"max"`` (sine of an angle): float32 rounds unit tangents by about
1e-7, so labels of float32 and float64 copies of a shape agree; coarser dtypes raise it
(:func:`default_tau`)."""
TAU_EPS = 8.0
"""The default τ is at least this many ε of the tangents' dtype."""
CORNER_CAP = 1e-2
"""Pairs whose robust-maximum corners may lie farther than this (rad) from their vertex (nearly parallel
links) are evaluated exactly instead of through the vertex's wedge counts."""

AMBIGUOUS_MARGIN = 1
AMBIGUOUS_TOLERANCE = 2
AMBIGUOUS_THIN = 4
AMBIGUOUS_UNRESOLVED = 8
REASONS = {
    AMBIGUOUS_MARGIN: "margin",
    AMBIGUOUS_TOLERANCE: "tolerance",
    AMBIGUOUS_THIN: "thin",
    AMBIGUOUS_UNRESOLVED: "unresolved",
}
"""Bits of :attr:`MorseResult.reason`: ``margin`` below ``tol``; ``tolerance``: the maximum at ``τ/2``
exceeds the label (a perturbation of the tangents below ``τ/2`` may raise it); ``thin``: the maximum at
``τ + ρ`` is below it (no cap of radius ``ρ`` holds the label); ``unresolved``: no direction realising
the maximum was found (the count is the enumerated maximum)."""

_TOP_CANDIDATES = 8  # maximising vertex-cell candidates realised per sample for the margin choice
_PLANAR_FRACTION = 0.1  # curves within this fraction of τ/2 of a plane take the in-plane bracket
_WALK = tuple(0.5 * 4.0**-q for q in range(22))  # arc angles tried from a corner (down to ~1e-13 rad)
_TABLE_ELEMENTS = 1 << 24  # bound on K × P × curves of one chunk of the robust maximum
_LOWER_DIRECTIONS = 256  # sampled directions whose τ-counts bound the robust maximum from below
_FLOAT32_SLACK = 1e-5  # bound on |float32 − float64| of a dot product of unit vectors, with room
_ARC_FRACTIONS = (0.25, 0.5, 0.75)  # arc points tried between a vertex and the first circle crossed
_REFINE_ITERS = 4  # ascent steps of _refine_margin
_FIXED_CHUNK = 16384  # curves per chunk of a fixed-direction evaluation
_BLOCK_ELEMENTS = 1 << 21  # elements per (curves × links × directions) block of a direction scan
_SIGMA1 = (1.0, 1.0, -1.0, -1.0)  # wedge order at a vertex: (σ_a, σ_b) = ++, +-, -+, --
_SIGMA2 = (1.0, -1.0, 1.0, -1.0)


@dataclass
class MaxSet:
    """Maximising candidate directions of the exact ``"max"`` strategy.

    One direction per visited (vertex, adjacent cell) pair whose count equals the maximum; a cell is
    usually listed once per vertex of it, so the set is not deduplicated.

    Attributes:
        directions: ``(B, C, 3)`` unit directions, padded.
        valid: ``(B, C)`` bool, True where ``directions`` is a maximiser (False on padding).
    """

    directions: Tensor
    valid: Tensor


@dataclass
class MorseResult:
    """Per-sample Morse descriptor along one direction per sample.

    Attributes:
        count: ``(B,)`` long, number of critical joints.
        direction: ``(B, 3)`` unit direction ``v`` used.
        critical: ``(B, N)`` bool, column ``i - 1`` is joint ``i`` (``N = K - 1``).
        margin: ``(B,)`` radians, ``min_k asin|v·t_k|`` (the tip link is left out for ``"distal"``).
        ambiguous: ``(B,)`` bool, ``margin < tol`` (``"max"``: ``reason != 0``).
        max_set: maximising candidates (``"max_exact"`` with ``return_max_set=True``), otherwise None.
        reason: ``(B,)`` int bits of :data:`REASONS` saying why a sample is ambiguous (0 where it is not).
        tau: ``(B,)`` the tolerance τ of the τ-count (``"max"``), otherwise None.
        count_range: ``(B, 2)`` long (``"max"``): the largest τ-counts at ``τ + ρ`` and at ``τ/2``, which
            bracket ``count``; the label is well posed where they are equal.
    """

    count: Tensor
    direction: Tensor
    critical: Tensor
    margin: Tensor
    ambiguous: Tensor
    max_set: MaxSet | None = None
    reason: Tensor | None = None
    tau: Tensor | None = None
    count_range: Tensor | None = None


# ----------------------------------------------------------------------------------------- validation


def _as_tangents(tangents: Tensor | Sequence) -> Tensor:
    """Returns ``tangents`` as a floating ``(B, K, 3)`` tensor, K ≥ 1, or raises ValueError."""
    t = torch.as_tensor(tangents)
    if not t.is_floating_point():
        t = t.to(torch.float64)
    if t.ndim != 3 or t.shape[-1] != 3 or t.shape[1] < 1:
        raise ValueError(f"tangents must have shape (B, K, 3) with K >= 1, got {tuple(t.shape)}")
    return t


def _check_finite(x: Tensor, name: str) -> None:
    if not bool(torch.isfinite(x).all()):
        raise ValueError(f"{name} contains non-finite values")


def as_direction(v: Tensor | Sequence[float], t: Tensor, name: str = "v") -> Tensor:
    """Returns ``v`` normalised, shape ``(3,)`` or ``(B, 3)``, in ``t``'s dtype and device."""
    v = torch.as_tensor(v, dtype=t.dtype, device=t.device)
    if v.shape not in ((3,), (t.shape[0], 3)):
        raise ValueError(f"{name} must have shape (3,) or (B, 3) = {(t.shape[0], 3)}, got {tuple(v.shape)}")
    _check_finite(v, name)
    norm = torch.linalg.vector_norm(v, dim=-1, keepdim=True)
    if bool((norm == 0).any()):
        raise ValueError(f"{name} must be non-zero")
    return v / norm


# ------------------------------------------------------------------------------------ fixed direction


def _dots(t: Tensor, v: Tensor) -> Tensor:
    """``v·t_k`` of every link.

    Args:
        t: ``(B, K, 3)`` tangents.
        v: ``(3,)`` or ``(B, 3)`` direction.

    Returns:
        ``(B, K)`` dot products.

    Written elementwise (not ``matmul``/``bmm``, whose kernels depend on the batch shape), so a label
    never depends on which other curves share the batch.
    """
    w = v if v.ndim == 2 else v[None]
    return t[..., 0] * w[:, None, 0] + t[..., 1] * w[:, None, 1] + t[..., 2] * w[:, None, 2]


def _chunks(n: int) -> Iterator[slice]:
    """Slices of ``_FIXED_CHUNK`` curves (the per-chunk temporaries stay in cache)."""
    for c0 in range(0, n, _FIXED_CHUNK):
        yield slice(c0, c0 + _FIXED_CHUNK)


def _check_sum(s: Tensor) -> None:
    """Raises if ``s`` has a non-finite entry (one reduction; NaN and ±inf survive a sum)."""
    if not bool(torch.isfinite(s.sum())):
        raise ValueError("tangents contains non-finite values")


def morse_number(tangents: Tensor, v: Tensor | Sequence[float]) -> Tensor:
    """Counts the joints ``i`` with ``(v·t_{i-1}) (v·t_i) < 0``.

    Args:
        tangents: ``(B, K, 3)`` unit link tangents.
        v: ``(3,)`` or ``(B, 3)`` direction, normalised here (only its direction matters).

    Returns:
        ``(B,)`` long counts.

    Raises:
        ValueError: bad shapes, a zero ``v`` or non-finite input.
    """
    t = _as_tangents(tangents)
    v = as_direction(v, t)
    count = torch.empty(t.shape[0], dtype=torch.long, device=t.device)
    for c in _chunks(t.shape[0]):
        s = _dots(t[c], v if v.ndim == 1 else v[c])
        _check_sum(s)
        count[c] = ((s[:, :-1] * s[:, 1:]) < 0).sum(-1, dtype=_count_dtype(t.shape[1]))
    return count


def _evaluate(t: Tensor, v: Tensor, tol: float, exclude_tip: bool = False) -> MorseResult:
    """Full descriptor along unit ``v`` ((3,) or (B, 3)); ``exclude_tip`` zeroes the tip-link factor."""
    n_curves, n_links = t.shape[:2]
    critical = torch.empty(n_curves, n_links - 1, dtype=torch.bool, device=t.device)
    count = torch.empty(n_curves, dtype=torch.long, device=t.device)
    margin = torch.full((n_curves,), math.pi / 2, dtype=t.dtype, device=t.device)
    for c in _chunks(n_curves):
        s = _dots(t[c], v if v.ndim == 1 else v[c])
        _check_sum(s)
        if exclude_tip:
            s[:, -1] = 0.0
        crit = (s[:, :-1] * s[:, 1:]) < 0
        critical[c], count[c] = crit, crit.sum(-1, dtype=_count_dtype(n_links))
        s_margin = s[:, :-1] if exclude_tip else s
        if s_margin.shape[1] > 0:
            margin[c] = torch.asin(s_margin.abs().amin(-1).clamp(max=1.0))
    ambiguous = margin < tol
    return MorseResult(
        count=count,
        direction=v.expand(n_curves, 3).clone(),
        critical=critical,
        margin=margin,
        ambiguous=ambiguous,
        reason=ambiguous.to(torch.int8) * AMBIGUOUS_MARGIN,
    )


def distal_direction(t: Tensor) -> Tensor:
    """Unit direction orthogonal to the tip tangent, in the plane of ``t_0`` and ``t_tip``.

    ``v = normalise(t_0 - (t_0·t_tip) t_tip)``. Fallback when ``|t_0 × t_tip| ≤ DISTAL_EPS``: the same
    projection of the link tangent with the largest component orthogonal to ``t_tip`` (lowest index on
    ties); if every link is parallel to ``t_tip`` (straight curve), the projection of the world axis
    least aligned with ``t_tip`` (x before y before z on ties).

    Args:
        t: ``(B, K, 3)`` unit tangents.

    Returns:
        ``(B, 3)`` unit directions.
    """
    if fused.compiled(t):
        out = t.new_empty(t.shape[0], 3)
        fused.distal_directions(t.contiguous().numpy(), DISTAL_EPS, out.numpy())
        return out
    tip = t[:, -1]
    proj = t - dot(t, tip[:, None])[..., None] * tip[:, None]  # (B, K, 3)
    size = torch.linalg.vector_norm(proj, dim=-1)  # (B, K)
    k_far = size.argmax(-1)
    u_far = proj[torch.arange(t.shape[0], device=t.device), k_far]
    axis = torch.eye(3, dtype=t.dtype, device=t.device)[tip.abs().argmin(-1)]
    u_axis = axis - (axis * tip).sum(-1, keepdim=True) * tip
    u = torch.where(
        (size[:, :1] > DISTAL_EPS),
        proj[:, 0],
        torch.where(size.amax(-1, keepdim=True) > DISTAL_EPS, u_far, u_axis),
    )
    return u / torch.linalg.vector_norm(u, dim=-1, keepdim=True)


# --------------------------------------------------------------------------------- direction scans


def fibonacci_sphere(
    n: int, *, dtype: torch.dtype = torch.float64, device: torch.device | None = None
) -> Tensor:
    """Deterministic quasi-uniform unit directions (Fibonacci lattice).

    Args:
        n: number of directions, ≥ 1.
        dtype: floating dtype.
        device: torch device.

    Returns:
        ``(n, 3)`` unit vectors.
    """
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    i = torch.arange(n, dtype=dtype, device=device)
    z = 1.0 - (2.0 * i + 1.0) / n
    r = torch.sqrt((1.0 - z * z).clamp(min=0.0))
    phi = i * (math.pi * (3.0 - math.sqrt(5.0)))
    return torch.stack([r * torch.cos(phi), r * torch.sin(phi), z], -1)


def _blocks(n_curves: int, n_links: int, n_dirs: int) -> Iterator[tuple[slice, slice]]:
    """Yields (curve, direction) slices whose blocks hold about ``_BLOCK_ELEMENTS`` elements."""
    per_curve = n_links * n_dirs
    bc = max(1, _BLOCK_ELEMENTS // max(per_curve, 1))
    dc = n_dirs if bc > 1 else max(1, _BLOCK_ELEMENTS // max(n_links, 1))
    for b0 in range(0, n_curves, bc):
        for d0 in range(0, n_dirs, dc):
            yield slice(b0, b0 + bc), slice(d0, d0 + dc)


def _count_dtype(n_links: int) -> torch.dtype:
    """Narrowest integer dtype for counts of ``n_links - 1`` joints (narrow sums are much faster)."""
    return torch.uint8 if n_links <= 256 else torch.int32


def _block_counts(t: Tensor, dirs: Tensor) -> tuple[Tensor, Tensor]:
    """Counts and smallest ``|v·t_k|`` of every curve along every direction.

    Args:
        t: ``(b, K, 3)`` tangents.
        dirs: ``(d, 3)`` unit directions.

    Returns:
        ``(b, d)`` long counts and ``(b, d)`` ``min_k |v·t_k|``.
    """
    s = torch.matmul(t, dirs.T)  # (b, K, d)
    count = ((s[:, :-1] * s[:, 1:]) < 0).sum(1, dtype=_count_dtype(t.shape[1]))
    return count.long(), s.abs().amin(1)


def _sampled_direction(t: Tensor, n_directions: int) -> Tensor:
    """Best of ``n_directions`` Fibonacci directions: largest count, then largest margin."""
    dirs = fibonacci_sphere(n_directions, dtype=t.dtype, device=t.device)
    best_key = torch.full(t.shape[:1], -math.inf, dtype=t.dtype, device=t.device)
    best_idx = torch.zeros(t.shape[:1], dtype=torch.long, device=t.device)
    for cs, ds in _blocks(t.shape[0], t.shape[1], n_directions):
        count, small = _block_counts(t[cs], dirs[ds])
        key, idx = (2.0 * count + small).max(-1)  # small ≤ 1 < 2: lexicographic (count, margin)
        better = key > best_key[cs]
        best_key[cs] = torch.where(better, key, best_key[cs])
        best_idx[cs] = torch.where(better, idx + ds.start, best_idx[cs])
    return dirs[best_idx]


def sphere_map(
    tangents: Tensor, resolution: int | tuple[int, int] = 90, tau: float | Tensor | None = None
) -> tuple[Tensor, Tensor]:
    """Counts over a latitude–longitude grid of directions, for plots.

    Grid cells are sampled at their centres: polar angle ``θ_i = (i + ½) π / n_theta`` from +z and
    azimuth ``φ_j = (j + ½) 2π / n_phi`` from +x, so the poles themselves are never sampled.

    Args:
        tangents: ``(B, K, 3)`` unit link tangents.
        resolution: ``n_theta`` (then ``n_phi = 2 n_theta``) or ``(n_theta, n_phi)``.
        tau: None for the raw count; else the τ-count (:func:`tau_count`, the count the robust
            ``"max"`` maximises), a float or ``(B,)``.

    Returns:
        ``counts (B, n_theta, n_phi)`` long and ``directions (n_theta, n_phi, 3)``.
    """
    t = _as_tangents(tangents)
    _check_finite(t, "tangents")
    n_theta, n_phi = (resolution, 2 * resolution) if isinstance(resolution, int) else resolution
    if n_theta < 1 or n_phi < 1:
        raise ValueError(f"resolution must be positive, got {resolution}")
    theta = (torch.arange(n_theta, dtype=t.dtype, device=t.device) + 0.5) * (math.pi / n_theta)
    phi = (torch.arange(n_phi, dtype=t.dtype, device=t.device) + 0.5) * (2.0 * math.pi / n_phi)
    th, ph = torch.meshgrid(theta, phi, indexing="ij")
    directions = torch.stack(
        [torch.sin(th) * torch.cos(ph), torch.sin(th) * torch.sin(ph), torch.cos(th)], -1
    )
    flat = directions.reshape(-1, 3)
    counts = torch.empty(t.shape[0], flat.shape[0], dtype=torch.long, device=t.device)
    tau_t = None if tau is None else _per_sample(tau, t, "tau").to(t.dtype)
    for cs, ds in _blocks(t.shape[0], t.shape[1], flat.shape[0]):
        if tau_t is None:
            counts[cs, ds] = _block_counts(t[cs], flat[ds])[0]
        else:
            s = torch.einsum("bkc,dc->bdk", t[cs], flat[ds])  # (b, d, K)
            counts[cs, ds] = _changes(_strong_sign(s, tau_t[cs, None, None]))
    return counts.reshape(t.shape[0], n_theta, n_phi), directions


# --------------------------------------------------------------------------------------- exact max


class _Pairs(NamedTuple):
    """Index tables of the link pairs ``a < b`` of a K-link chain (``P = K (K - 1) / 2`` pairs)."""

    a: Tensor  # (P,) long
    b: Tensor  # (P,) long
    neighbours: Tensor  # (4P,) long: flat index c P + p of the links c = a-1, a+1, b-1, b+1 of pair p
    on_chain: Tensor  # (4, P) float: 1 where that neighbour exists (a-1 and b+1 may fall off the chain)
    adjacent: Tensor  # (P,) float: 1 where b = a + 1 (the pair shares a joint)
    own: Tensor  # (2P,) long: flat index of the entries (a, p) and (b, p)
    touching: Tensor  # (P,) float: number of joints touching link a or b


@lru_cache(maxsize=64)
def _pair_tables(n_links: int, device: torch.device) -> _Pairs:
    """Index tables of the link pairs of a ``n_links``-link chain, for ``(K, P, B)`` tables."""
    a, b = torch.triu_indices(n_links, n_links, offset=1, device=device)
    p = torch.arange(a.numel(), device=device)
    nbr = torch.stack([(a - 1).clamp(min=0), a + 1, b - 1, (b + 1).clamp(max=n_links - 1)])
    on_chain = torch.stack([a >= 1, a >= 0, b >= 0, b + 1 <= n_links - 1]).to(torch.float64)
    adjacent = (b == a + 1).to(torch.float64)
    return _Pairs(
        a=a,
        b=b,
        neighbours=(nbr * a.numel() + p).flatten(),
        on_chain=on_chain,
        adjacent=adjacent,
        own=torch.cat([a * a.numel() + p, b * a.numel() + p]),
        touching=on_chain.sum(0) - adjacent,
    )


def _cross0(x: Tensor, y: Tensor) -> Tensor:
    """Cross products of component-first ``(3, …)`` vectors."""
    return torch.stack([x[1] * y[2] - x[2] * y[1], x[2] * y[0] - x[0] * y[2], x[0] * y[1] - x[1] * y[0]])


def _dots0(tl: Tensor, n: Tensor) -> Tensor:
    """``(K, P, B)`` table ``t_k·n_p`` from component-first ``tl (3, K, B)`` and ``n (3, P, B)``."""
    d = tl[0][:, None] * n[0][None]
    d.addcmul_(tl[1][:, None], n[1][None])
    return d.addcmul_(tl[2][:, None], n[2][None])


def _wedge_counts_fast(sign: Tensor, pairs: _Pairs) -> Tensor:
    """Counts of the four cells at every vertex when only links ``a``, ``b`` pass through it.

    At the vertex ``n = t_a × t_b / |t_a × t_b|`` the cell in the wedge ``(σ_a, σ_b)`` has the sign
    ``σ_a`` on link ``a``, ``σ_b`` on link ``b`` and ``sign(n·t_c)`` (non-zero) on every other link.
    With zeros on ``a`` and ``b``, a joint elsewhere counts iff ``(1 - s_i s_{i+1}) / 2`` is 1, the
    ``touching`` joints give 1/2 each, and only they depend on the wedge (through the neighbours' signs).

    Args:
        sign: ``(K, P, B)`` float, ``sign(n_p·t_k)``: 0 on links ``a``, ``b``, ±1 elsewhere.
        pairs: :func:`_pair_tables` of this K.

    Returns:
        ``(4, P, B)`` counts (float) in wedge order ``++, +-, -+, --``.
    """
    n_links, n_pairs, n_curves = sign.shape
    products = (sign[1:] * sign[:-1]).sum(0)  # (P, B)
    tch, adj = pairs.touching.to(sign.dtype)[:, None], pairs.adjacent.to(sign.dtype)[:, None]
    base = (n_links - 1 - tch - products) / 2  # joints away from a and b with a sign change
    g = sign.view(-1, n_curves).index_select(0, pairs.neighbours).view(4, n_pairs, n_curves)
    pos = g * pairs.on_chain.to(sign.dtype)[..., None]  # neighbour signs, 0 off the chain
    neg = pos.clamp(max=0.0).neg_()  # 1 where the neighbour is negative
    pos = pos.clamp_(min=0.0)
    a_pos, a_neg = neg[0] + neg[1] + base, pos[0] + pos[1] + base  # σ_a = +1 counts negative neighbours
    b_pos, b_neg = neg[2] + neg[3], pos[2] + pos[3]
    return torch.stack([a_pos + b_pos, a_pos + b_neg + adj, a_neg + b_pos + adj, a_neg + b_neg])


def _wedge_counts_general(
    tl: Tensor, n: Tensor, ta: Tensor, tb: Tensor, thr: Tensor
) -> tuple[Tensor, Tensor]:
    """Counts of the four cells at every vertex, any number of circles through it.

    A circle ``c`` through the vertex (``|n·t_c| ≤ thr``) takes the sign of ``w·t_c`` with the wedge
    bisector ``w = σ_a r_a + σ_b r_b`` (``r_a = t_b × n``, ``r_b = n × t_a``: ``r_a·t_b = r_b·t_a = 0``),
    the limit of ``v = n + δ w`` as ``δ → 0+``. Duplicate and coplanar links are handled exactly.

    Args:
        tl: ``(3, K, B)`` component-first tangents.
        n: ``(3, P, B)`` unit vertices.
        ta: ``(3, P, B)`` tangent ``t_a`` of each pair.
        tb: ``(3, P, B)`` tangent ``t_b``.
        thr: ``(P, B)`` concurrency thresholds.

    Returns:
        ``(4, P, B)`` counts (float) in wedge order ``++, +-, -+, --`` and ``(P, B)`` vertex clearances
        ``min |n·t_c|`` over the links ``c`` off the vertex (1 if none).
    """
    nt = _dots0(tl, n)  # (K, P, B)
    ra, rb = _dots0(tl, _cross0(tb, n)), _dots0(tl, _cross0(n, ta))
    mag = nt.abs()
    off_vertex = mag > thr
    sn = nt.sign()
    counts = []
    for s1, s2 in zip(_SIGMA1, _SIGMA2, strict=True):
        s = torch.where(off_vertex, sn, (s1 * ra + s2 * rb).sign())
        counts.append(((s[1:] * s[:-1]) < 0).sum(0, dtype=tl.dtype))
    return torch.stack(counts), torch.where(off_vertex, mag, 1.0).amin(0)


def _vertex_counts(
    tl: Tensor, n: Tensor, ta: Tensor, tb: Tensor, thr: Tensor, valid: Tensor, single: bool = True
) -> tuple[Tensor, Tensor]:
    """Counts of the four cells at every vertex ``+n_ab``.

    The sign tests run in float32 first: a float32 dot product is within ``_FLOAT32_SLACK`` of the
    float64 one, so a link with ``|n·t_c| ≥ thr + _FLOAT32_SLACK`` in float32 misses the vertex in
    float64 too, with the same sign. Curves with another link within that slack of a vertex (or a
    parallel pair) are redone in float64, and those with a link through a vertex there
    (``|n·t_c| ≤ thr``) by :func:`_wedge_counts_general`.

    Args:
        tl: ``(3, K, B)`` component-first unit tangents.
        n: ``(3, P, B)`` unit vertices.
        ta: ``(3, P, B)`` tangent ``t_a`` of every pair.
        tb: ``(3, P, B)`` tangent ``t_b``.
        thr: ``(P, B)`` concurrency thresholds.
        valid: ``(P, B)`` bool, pairs that are not parallel.
        single: use the float32 first pass.

    Returns:
        ``(4, P, B)`` counts (float) in wedge order ``++, +-, -+, --`` (meaningless where not valid) and
        ``(P, B)`` vertex clearances (see :func:`_wedge_counts_general`).
    """
    pairs = _pair_tables(tl.shape[1], tl.device)
    dtype = torch.float32 if single else tl.dtype
    limit = thr + _FLOAT32_SLACK if single else thr
    y = _dots0(tl.to(dtype), (n / limit).to(dtype))  # (K, P, B): (n·t) / limit
    sign = y.sign()
    sign.view(-1, y.shape[-1]).index_fill_(0, pairs.own, 0.0)
    y.abs_().view(-1, y.shape[-1]).index_fill_(0, pairs.own, math.inf)
    clearance = y.amin(0).to(tl.dtype).mul_(limit).clamp_(max=1.0)  # (P, B)
    counts = _wedge_counts_fast(sign, pairs).to(tl.dtype)
    redo = (clearance <= limit).any(0) | ~valid.all(0)
    if bool(redo.any()):
        i = redo.nonzero()[:, 0]
        sub = (tl[..., i], n[..., i], ta[..., i], tb[..., i], thr[..., i])
        counts[..., i], clearance[..., i] = (
            _vertex_counts(*sub, valid[..., i], single=False) if single else _wedge_counts_general(*sub)
        )
    return counts, clearance


def _realise(
    t: Tensor, n: Tensor, ta: Tensor, tb: Tensor, thr: Tensor, wedge: Tensor
) -> tuple[Tensor, Tensor, Tensor]:
    """Turns (vertex, wedge) cells into directions strictly inside them.

    From the vertex ``n`` the great-circle arc ``v(θ) = cos θ n + sin θ w`` (``w`` the unit wedge
    bisector) stays in the cell for ``0 < θ < θ*``, ``θ*`` the first zero of any ``v(θ)·t_c``; the
    direction kept is the arc point of ``_ARC_FRACTIONS · θ*`` with the largest margin.

    Args:
        t: ``(B, K, 3)`` tangents.
        n: ``(B, C, 3)`` unit vertices.
        ta: ``(B, C, 3)`` tangent ``t_a`` of each vertex pair.
        tb: ``(B, C, 3)`` tangent ``t_b``.
        thr: ``(B, C, 1)`` concurrency thresholds of the vertices.
        wedge: ``(B, C)`` long wedge index (order ``++, +-, -+, --``).

    Returns:
        ``(B, C, 3)`` directions, ``(B, C)`` counts (float) and ``(B, C)`` margins (radians).
    """
    s1 = torch.tensor(_SIGMA1, dtype=t.dtype, device=t.device)[wedge][..., None]
    s2 = torch.tensor(_SIGMA2, dtype=t.dtype, device=t.device)[wedge][..., None]
    w = s1 * torch.linalg.cross(tb, n) + s2 * torch.linalg.cross(n, ta)
    w = w / torch.linalg.vector_norm(w, dim=-1, keepdim=True).clamp(min=torch.finfo(t.dtype).tiny)
    tt = t.transpose(1, 2)
    nt, wt = torch.bmm(n, tt), torch.bmm(w, tt)  # (B, C, K)
    # v(θ)·t_c = nt cos θ + wt sin θ vanishes in (0, π) where cot θ = -wt / nt; the first zero has the
    # largest cotangent. Circles through the vertex (|nt| ≤ thr) are crossed again only at θ = π.
    off = nt.abs() > thr
    cot = torch.where(off, -wt / torch.where(off, nt, 1.0), -math.inf).amax(-1)  # (B, C)
    theta_max = torch.atan2(torch.ones_like(cot), cot)
    theta = theta_max[..., None] * torch.tensor(_ARC_FRACTIONS, dtype=t.dtype, device=t.device)  # (B, C, Q)
    cos, sin = torch.cos(theta)[..., None], torch.sin(theta)[..., None]
    d = cos * nt[:, :, None] + sin * wt[:, :, None]  # (B, C, Q, K)
    small, q = d.abs().amin(-1).max(-1)  # (B, C)
    d = d.gather(2, q[..., None, None].expand(*q.shape, 1, d.shape[-1]))[:, :, 0]
    th = theta.gather(2, q[..., None])
    v = torch.cos(th) * n + torch.sin(th) * w
    count = ((d[..., :-1] * d[..., 1:]) < 0).sum(-1, dtype=t.dtype)
    return v, count, torch.asin(small.clamp(max=1.0))


def _distinct(rank: Tensor) -> Tensor:
    """``rank (B, C)`` with ties broken by index (below 1e-6), so that every ``topk`` prefix is the same
    ordering: rounds of candidates realised by growing ``topk`` never skip or repeat one."""
    return rank - torch.arange(rank.shape[-1], dtype=rank.dtype, device=rank.device) * (1e-6 / rank.shape[-1])


def _general_candidates(
    t: Tensor,
    tl: Tensor,
    ta: Tensor,
    tb: Tensor,
    cross: Tensor,
    size: Tensor,
    keep: int | None,
    robust: float = ROBUST_MARGIN,
) -> tuple[Tensor, Tensor, Tensor]:
    """Maximising cell candidates of a non-planar arrangement, realised as directions.

    Every cell of an arrangement of at least two distinct great circles has a vertex ``±n_ab`` on its
    boundary and fills the angular sector between two consecutive circles there, i.e. one of the four
    wedges of some pair ``(a, b)`` through that vertex; by the antipodal symmetry of the count only
    ``+n_ab`` is needed. The wedge counts (:func:`_vertex_counts`) are exact limits. The maximising
    wedges are ranked by a margin proxy, ``clearance · h / (1 + h)`` with the vertex clearance (sine of
    the distance to the nearest other circle) and ``h = sin(opening / 2)``, the wedge's half-opening
    (``h² = (1 + σ_a σ_b t_a·t_b) / 2``); the best ``keep`` (all when None) are realised by
    :func:`_realise`. Where none of them is realised robustly (margin above ``robust``: a maximising cell
    thinner than float64 resolves), the next wedges in order of count and proxy follow, in rounds, until
    a robustly realised count is at least the count of every wedge not yet realised.

    Args:
        t: ``(B, K, 3)`` unit tangents.
        tl: ``(3, K, B)`` the same, component-first.
        ta: ``(3, P, B)`` tangent ``t_a`` of every pair.
        tb: ``(3, P, B)`` tangent ``t_b``.
        cross: ``(3, P, B)`` ``t_a × t_b``.
        size: ``(P, B)`` ``|t_a × t_b|``.
        keep: number of maximising wedges realised per sample in the first round, or None for all of them.
        robust: margin (sine) above which a realised direction's count is trusted.

    Returns:
        ``(B, C, 3)`` directions, ``(B, C)`` counts (float, -1 on padding), ``(B, C)`` margins.
    """
    n_pairs = size.shape[0]
    valid = size > PARALLEL_EPS
    safe = size.clamp(min=PARALLEL_EPS)
    n = cross / safe
    thr = CONCURRENT_ABS + CONCURRENT_REL / safe  # (P, B)
    counts, clearance = _vertex_counts(tl, n, ta, tb, thr, valid)  # (4, P, B), (P, B)
    counts = torch.where(valid, counts, -1.0).permute(2, 0, 1).reshape(t.shape[0], -1)  # (B, 4P)
    is_max = counts == counts.amax(-1, keepdim=True)
    dot = ta[0] * tb[0] + ta[1] * tb[1] + ta[2] * tb[2]  # (P, B)
    h_same = torch.sqrt(((1.0 + dot) / 2).clamp(min=0.0))  # σ_a σ_b = +1
    h_diff = torch.sqrt(((1.0 - dot) / 2).clamp(min=0.0))
    q_same, q_diff = clearance * h_same / (1.0 + h_same), clearance * h_diff / (1.0 + h_diff)
    proxy = torch.stack([q_same, q_diff, q_diff, q_same]).permute(2, 0, 1).reshape(t.shape[0], -1)
    k = int(is_max.sum(-1).max()) if keep is None else min(keep, counts.shape[1])
    # Wedges in order of count, then proxy, realised in rounds (each 4× wider) until the best robustly
    # realised count reaches the count of the next wedge in line: maximising wedges whose cells are too
    # thin to realise must not hide a lower count that is robust.
    rank = _distinct(counts + torch.where(counts >= 0, proxy.clamp(0.0, 0.5), 0.0))
    n, ta, tb = (x.permute(2, 1, 0) for x in (n, ta, tb))  # (B, P, 3)
    thr = thr.T  # (B, P)
    width = counts.shape[1]
    rows = torch.arange(t.shape[0], device=t.device)
    best = torch.full((t.shape[0],), -1.0, dtype=t.dtype, device=t.device)
    out_v, out_c, out_m = [], [], []
    start = 0
    while rows.numel() and start < width:
        stop = min(start + k, width)
        top = rank[rows].topk(min(stop + 1, width), dim=-1).indices
        idx = top[:, start:stop]
        wedge_count = counts[rows].gather(1, idx)
        pair = idx % n_pairs
        take = pair[..., None].expand(-1, -1, 3)
        v, count, margin = _realise(
            t[rows],
            n[rows].gather(1, take),
            ta[rows].gather(1, take),
            tb[rows].gather(1, take),
            thr[rows].gather(1, pair)[..., None],
            idx // n_pairs,
        )
        ok = wedge_count >= 0
        count, margin = torch.where(ok, count, -1.0), torch.where(ok, margin, 0.0)
        full_v = t.new_zeros(t.shape[0], stop - start, 3)
        full_c = t.new_full((t.shape[0], stop - start), -1.0)
        full_m = t.new_zeros(t.shape[0], stop - start)
        full_v[rows], full_c[rows], full_m[rows] = v, count, margin
        out_v.append(full_v)
        out_c.append(full_c)
        out_m.append(full_m)
        best[rows] = torch.maximum(best[rows], torch.where(margin > robust, count, -1.0).amax(-1))
        following = counts[rows].gather(1, top[:, stop : stop + 1])[:, 0] if stop < width else -1.0
        rows = rows[best[rows] < following]
        start, k = stop, 4 * k
    return torch.cat(out_v, 1), torch.cat(out_c, 1), torch.cat(out_m, 1)


def _planar_candidates(t: Tensor, normal: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Cell candidates of a planar curve: every cell is a lune between consecutive meridians.

    All circles pass through ``±normal``; each lune crosses the curve's plane in an arc between two
    consecutive zero angles ``ψ_k = angle(t_k) + π/2 (mod π)`` of ``v(ψ)·t_k``. The arc midpoint is
    the lune's point of largest margin (half the lune's angle).

    Args:
        t: ``(B, K, 3)`` unit tangents, all orthogonal to ``normal``.
        normal: ``(B, 3)`` unit plane normals.

    Returns:
        ``(B, K, 3)`` directions, ``(B, K)`` counts (float) and ``(B, K)`` margins (radians).
    """
    e1 = t[:, 0] - (t[:, 0] * normal).sum(-1, keepdim=True) * normal
    e1 = e1 / torch.linalg.vector_norm(e1, dim=-1, keepdim=True)
    e2 = torch.linalg.cross(normal, e1)
    angle = torch.atan2((t * e2[:, None]).sum(-1), (t * e1[:, None]).sum(-1))
    zeros = torch.remainder(angle + math.pi / 2, math.pi).sort(-1).values  # (B, K)
    gaps = torch.cat([zeros[:, 1:] - zeros[:, :-1], zeros[:, :1] + math.pi - zeros[:, -1:]], -1)
    psi = zeros + gaps / 2
    v = torch.cos(psi)[..., None] * e1[:, None] + torch.sin(psi)[..., None] * e2[:, None]
    d = torch.bmm(v, t.transpose(1, 2))  # (B, K, K)
    count = ((d[..., :-1] * d[..., 1:]) < 0).sum(-1, dtype=t.dtype)
    return v, count, torch.asin(d.abs().amin(-1).clamp(max=1.0))


def _refine_margin(t: Tensor, v: Tensor, mask: Tensor | None = None) -> Tensor:
    """Moves each ``v`` towards the centre of its cell, never decreasing its margin.

    Projected ascent of a soft minimum of ``σ_k t_k·v`` (``σ_k`` the signs at the start); a step is
    kept only if the hard minimum grows, so every sign, hence the count, is preserved.

    Args:
        t: ``(B, K, 3)`` unit tangents.
        v: ``(B, 3)`` unit directions with no link orthogonal to them.
        mask: optional ``(B, K)`` bool: only these links enter the minimum (the strong links of the
            robust maximum; the others may change sign).

    Returns:
        ``(B, 3)`` unit directions.
    """
    sign = torch.einsum("bkd,bd->bk", t, v).sign()
    st = sign[..., None] * t  # (B, K, 3): cell interior is {u: st·u > 0}

    def dots(u: Tensor) -> Tensor:
        d = torch.einsum("bkd,bd->bk", st, u)
        return d if mask is None else d.masked_fill(~mask, math.inf)

    m = dots(v).amin(-1)
    step = m.clamp(min=1e-12, max=1.0)
    tiny = torch.finfo(t.dtype).tiny
    for _ in range(_REFINE_ITERS):
        d = dots(v)
        z = ((d - m[:, None]) / (0.25 * m[:, None]).clamp(min=tiny)).clamp(max=30.0)  # no denormals
        weight = torch.softmax(-z, -1)
        g = torch.einsum("bk,bkd->bd", weight, st)
        g = g - (g * v).sum(-1, keepdim=True) * v
        g = g / torch.linalg.vector_norm(g, dim=-1, keepdim=True).clamp(min=tiny)
        u = v + step[:, None] * g
        u = u / torch.linalg.vector_norm(u, dim=-1, keepdim=True)
        mu = dots(u).amin(-1)
        better = mu > m
        v = torch.where(better[:, None], u, v)
        m = torch.where(better, mu, m)
        step = torch.where(better, 1.5 * step, 0.5 * step)
    return v


def _select(
    t: Tensor, v: Tensor, count: Tensor, margin: Tensor, robust: float = ROBUST_MARGIN
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Adds the base tangent as a candidate and picks the largest count, then the largest margin.

    Candidates closer than ``robust`` (sine; ``ROBUST_MARGIN`` for float64 input) to a circle rank below
    every robust one.

    Args:
        t: ``(B, K, 3)`` unit tangents.
        v: ``(B, C, 3)`` candidate directions.
        count: ``(B, C)`` their counts (float, -1 on padding).
        margin: ``(B, C)`` their margins.

    Returns:
        chosen ``(B, 3)`` directions and the candidates ``(B, C + 1, 3)``, counts, margins with the
        base tangent appended.
    """
    s0 = torch.bmm(t, t[:, 0, :, None])[..., 0]  # (B, K)
    v = torch.cat([v, t[:, :1]], 1)
    count = torch.cat([count, ((s0[:, :-1] * s0[:, 1:]) < 0).sum(-1, keepdim=True, dtype=t.dtype)], 1)
    margin = torch.cat([margin, torch.asin(s0.abs().amin(-1, keepdim=True).clamp(max=1.0))], 1)
    key = 4.0 * count + margin - 1e3 * (margin <= robust)
    pick = key.argmax(-1)
    chosen = v.gather(1, pick[:, None, None].expand(-1, 1, 3))[:, 0]
    return chosen, v, count, margin


def _group_candidates(
    t: Tensor, keep: int | None, robust: float = ROBUST_MARGIN
) -> list[tuple[Tensor, Tensor, Tensor, Tensor]]:
    """Splits a chunk by arrangement type and returns each group's cell candidates.

    Groups: a single circle (all links parallel within ``PARALLEL_EPS``, including K = 1), whose two
    antipodal cells are represented by ``t_0`` alone (added by :func:`_select`); planar curves
    (:func:`_planar_candidates`); all other curves (:func:`_general_candidates`).

    Args:
        t: ``(B, K, 3)`` float64 unit tangents.
        keep: maximising wedges realised per general sample (None: all).
        robust: margin (sine) above which a realised candidate is trusted.

    Returns:
        ``(index (b,), directions (b, C, 3), counts (b, C), margins (b, C))`` per non-empty group.
    """
    pairs = _pair_tables(t.shape[1], t.device)
    everyone = torch.arange(t.shape[0], device=t.device)
    empty = t.new_zeros(t.shape[0], 0, 3)
    if pairs.a.numel() == 0:
        return [(everyone, empty, empty[..., 0], empty[..., 0])]
    tl = t.permute(2, 1, 0).contiguous()  # (3, K, B)
    ta, tb = tl.index_select(1, pairs.a), tl.index_select(1, pairs.b)  # (3, P, B)
    cross = _cross0(ta, tb)
    size = torch.sqrt(cross[0] ** 2 + cross[1] ** 2 + cross[2] ** 2)  # (P, B)
    s_max, p_max = size.max(0)
    safe = s_max.clamp(min=PARALLEL_EPS)
    normal = cross[:, p_max, everyone].T / safe[:, None]  # (B, 3)
    off_plane = torch.bmm(t, normal[..., None])[..., 0].abs().amax(-1)
    spread = s_max > PARALLEL_EPS
    planar = spread & (off_plane <= CONCURRENT_ABS + CONCURRENT_REL / safe)
    groups = []
    i = (~spread).nonzero()[:, 0]
    if i.numel() > 0:
        groups.append((i, empty[i], empty[i][..., 0], empty[i][..., 0]))
    i = planar.nonzero()[:, 0]
    if i.numel() > 0:
        groups.append((i, *_planar_candidates(t[i], normal[i])))
    general = spread & ~planar
    if not bool(general.any()):
        return groups
    i = everyone if bool(general.all()) else general.nonzero()[:, 0]
    whole = i.numel() == t.shape[0]
    ti = t if whole else t[i]
    tl, ta, tb, cross, size = (x if whole else x[..., i] for x in (tl, ta, tb, cross, size))
    v, count, margin = _general_candidates(ti, tl, ta, tb, cross, size, keep, robust)
    # Nearly planar curves: every vertex lies in a cluster around the plane normal, at a scale close to
    # the concurrency thresholds; the lune midpoints of the plane are robust extra candidates there.
    near = (off_plane[i] <= NEAR_PLANAR).nonzero()[:, 0]
    if near.numel() > 0:
        pv, pc, pm = _planar_candidates(ti[near], normal[i][near])
        width = pc.shape[1]
        v = torch.cat([v, v.new_zeros(v.shape[0], width, 3)], 1)
        count = torch.cat([count, count.new_full((count.shape[0], width), -1.0)], 1)
        margin = torch.cat([margin, margin.new_zeros(margin.shape[0], width)], 1)
        v[near, -width:], count[near, -width:], margin[near, -width:] = pv, pc, pm
    groups.append((i, v, count, margin))
    return groups


def _pad(x: Tensor, width: int, value: float) -> Tensor:
    """Pads dim 1 of a ``(B, C, …)`` tensor to ``width`` with ``value``."""
    return torch.nn.functional.pad(x, (0, 0) * (x.ndim - 2) + (0, width - x.shape[1]), value=value)


def _exact_max(t: Tensor, chunk_size: int, return_max_set: bool) -> tuple[Tensor, MaxSet | None]:
    """Directions inside a maximising cell of the arrangement of the circles ``t_k^⊥``.

    Why an open cell: at a direction on some circles the links through it have zero factors, so
    their joints do not count, while every other factor keeps its sign in a neighbourhood; hence the
    count at ``v`` is at most the count of any adjacent open cell, and the maximum is attained on one.
    Each chunk is split by :func:`_group_candidates`; the best candidate (:func:`_select`) is then
    centred in its cell by :func:`_refine_margin`. Only candidates whose margin exceeds the input's
    resolution (``ROBUST_MARGIN`` in float64, ``8 ε`` of a coarser dtype) are trusted, so the count is
    reproduced at the returned direction in the input's dtype.

    Args:
        t: ``(B, K, 3)`` tangents (normalised here, in float64).
        chunk_size: curves per chunk (bounds memory).
        return_max_set: also collect every maximising candidate.

    Returns:
        ``(B, 3)`` unit directions (float64) and the :class:`MaxSet` or None.
    """
    robust = max(ROBUST_MARGIN, 8.0 * torch.finfo(t.dtype).eps)
    t = t.to(torch.float64)
    t = t / torch.linalg.vector_norm(t, dim=-1, keepdim=True)
    chosen = torch.empty(t.shape[0], 3, dtype=t.dtype, device=t.device)
    sets: list[tuple[Tensor, Tensor]] = []
    for c0 in range(0, t.shape[0], chunk_size):
        tc = t[c0 : c0 + chunk_size]
        picked = []
        for i, v, count, margin in _group_candidates(tc, None if return_max_set else _TOP_CANDIDATES, robust):
            ti = tc if i.numel() == tc.shape[0] else tc[i]
            pick, v, count, margin = _select(ti, v, count, margin, robust)
            chosen[c0 + i] = _refine_margin(ti, pick)
            count = torch.where(margin > robust, count, -1.0)
            is_max = count == count.amax(-1, keepdim=True)
            picked.append((i, v, is_max))
        if return_max_set:
            width = max(v.shape[1] for _, v, _ in picked)
            dirs = t.new_zeros(tc.shape[0], width, 3)
            ok = torch.zeros(tc.shape[0], width, dtype=torch.bool, device=t.device)
            for i, v, is_max in picked:
                dirs[i, : v.shape[1]] = v
                ok[i, : v.shape[1]] = is_max
            sets.append((dirs, ok))
    if not return_max_set:
        return chosen, None
    width = max((d.shape[1] for d, _ in sets), default=1)
    return chosen, MaxSet(
        directions=torch.cat([_pad(d, width, 0.0) for d, _ in sets]) if sets else t.new_zeros(0, width, 3),
        valid=torch.cat([_pad(o, width, False) for _, o in sets])
        if sets
        else torch.zeros(0, width, dtype=torch.bool, device=t.device),
    )


# -------------------------------------------------------------------------------------- robust max


def _changes(sign: Tensor) -> Tensor:
    """Sign changes between consecutive non-zero entries of ``sign (…, K)`` (values −1, 0, 1).

    The non-zero signs are carried forward over the zeros by a running maximum of ``2 k + (sign > 0)``
    over the non-zero entries ``k`` (its parity is the sign of the last one); then adjacent entries are
    compared. In int8/int16, without gathers.
    """
    k = sign.shape[-1]
    if k < 2:
        return torch.zeros(sign.shape[:-1], dtype=torch.long, device=sign.device)
    s8 = sign.to(torch.int8)
    key_dtype = torch.int16 if 2 * k < 32767 else torch.int32
    key = torch.arange(0, 2 * k, 2, dtype=key_dtype, device=sign.device) + (s8 > 0)
    key = key.masked_fill_(s8 == 0, -1).cummax(-1).values
    filled = ((key & 1) * 2 - 1).masked_fill_(key < 0, 0).to(torch.int8)
    return ((filled[..., 1:] * filled[..., :-1]) < 0).sum(-1)


def _strong_sign(s: Tensor, tau: Tensor) -> Tensor:
    """``sign(s)`` where ``|s| > tau`` (the strong links), 0 elsewhere (NaN: 0), as int8; ``tau`` broadcasts
    to ``s``."""
    return (s > tau).to(torch.int8) - (s < -tau).to(torch.int8)


def _strong_critical(s: Tensor, tau: Tensor) -> Tensor:
    """``(B, K − 1)`` joints of the strong sign changes of ``s (B, K)`` (``tau (B, 1)``).

    A change between consecutive strong links ``k < j`` is placed at the first joint ``m ∈ (k, j]`` with
    ``σ_k s_m ≤ 0`` (joint ``j`` when no weak link lies between them).
    """
    sign = _strong_sign(s, tau)
    n_links = s.shape[-1]
    idx = torch.arange(n_links, device=s.device).expand(s.shape)
    strong = sign != 0
    prev = torch.where(strong, idx, -1).cummax(-1).values[..., :-1]  # last strong link before joint i
    nxt = torch.where(strong, idx, n_links).flip(-1).cummin(-1).values.flip(-1)[..., 1:]  # first at/after
    prev_sign = sign.gather(-1, prev.clamp(min=0)) * (prev >= 0)
    next_sign = sign.gather(-1, nxt.clamp(max=n_links - 1)) * (nxt < n_links)
    off = prev_sign * s[..., 1:] <= 0  # σ_k s_i ≤ 0 at link i (joint i)
    joint = idx[..., 1:]
    last_off = torch.where(off, joint, -1).cummax(-1).values
    before = torch.cat([torch.full_like(last_off[..., :1], -1), last_off[..., :-1]], -1)
    return (prev_sign * next_sign < 0) & off & (before <= prev)


def tau_count(tangents: Tensor, v: Tensor | Sequence[float], tau: float | Tensor) -> Tensor:
    """The τ-count: sign changes of ``v·t_k`` between consecutive links with ``|v·t_k| > τ``.

    Links with ``|v·t_k| ≤ τ`` (weak) are skipped: the count is the fewest critical joints of any chain
    whose ``v·t_k`` lie within ``τ`` of these (docs/physics.md §6.3). Evaluated in float64.

    Args:
        tangents: ``(B, K, 3)`` unit link tangents.
        v: ``(3,)`` or ``(B, 3)`` direction, normalised here.
        tau: tolerance ``≥ 0``, a float or ``(B,)``.

    Returns:
        ``(B,)`` long counts.
    """
    t = _as_tangents(tangents).to(torch.float64)
    v = as_direction(v, t)
    tau_t = _per_sample(tau, t, "tau")
    count = torch.empty(t.shape[0], dtype=torch.long, device=t.device)
    for c in _chunks(t.shape[0]):
        s = _dots(t[c], v if v.ndim == 1 else v[c])
        _check_sum(s)
        count[c] = _changes(_strong_sign(s, tau_t[c, None]))
    return count


def _per_sample(x: float | Tensor, t: Tensor, name: str) -> Tensor:
    """``x`` as a float64 ``(B,)`` tensor of finite values ``≥ 0``."""
    out = torch.as_tensor(x, dtype=torch.float64, device=t.device)
    out = out.expand(t.shape[0]) if out.ndim == 0 else out
    if out.shape != (t.shape[0],):
        raise ValueError(f"{name} must be a float or a ({t.shape[0]},) tensor, got shape {tuple(out.shape)}")
    if not bool((torch.isfinite(out) & (out >= 0)).all()) or bool((out >= 0.5).any()):
        raise ValueError(f"{name} must be finite, >= 0 and < 0.5")
    return out.contiguous()


def default_tau(dtype: torch.dtype = torch.float64, tangent_error: float | Tensor | None = None) -> Tensor:
    """Default tolerance τ of the robust ``"max"``: ``max(TAU, TAU_EPS·ε(dtype), 2·tangent_error)``.

    Perturbations of the tangents below ``τ/2`` cannot change a label that is not flagged ambiguous, so
    ``τ`` is twice a known tangent error (e.g. the certificate's bound ``SAFETY·ê``, largest over the
    links), and never below the input's rounding.

    Args:
        dtype: the tangents' dtype.
        tangent_error: optional bound on the angular error of every tangent (rad), a float or ``(B,)``.

    Returns:
        A 0-d or ``(B,)`` float64 tensor.
    """
    floor = max(TAU, TAU_EPS * torch.finfo(dtype).eps)
    if tangent_error is None:
        return torch.tensor(floor, dtype=torch.float64)
    err = torch.as_tensor(tangent_error, dtype=torch.float64)
    return torch.clamp(2.0 * torch.sin(err.clamp(min=0.0, max=math.pi / 2)), min=floor)


class _Corners(NamedTuple):
    """The four corners ``v·t_a = σ_a τ, v·t_b = σ_b τ`` near the vertex ``+n_ab`` of link pairs."""

    v: Tensor  # (…, 4, 3) corner directions (wedge order ++, +-, -+, --)
    x: Tensor  # (…, 4) coefficient of t_a
    y: Tensor  # (…, 4) coefficient of t_b
    gamma: Tensor  # (…, 4) coefficient of n
    exists: Tensor  # (…, 4) bool: the two small circles cross


def _corners(ta: Tensor, tb: Tensor, n: Tensor, d: Tensor, tau: Tensor) -> _Corners:
    """Corners of pairs ``(…, 3)`` (``d = t_a·t_b``, ``tau (…)``) in the plane ``v = γ n + x t_a + y t_b``.

    ``x, y`` solve the Gram system ``[1 d; d 1] (x, y) = τ (σ_a, σ_b)``; ``|x t_a + y t_b|² =
    2τ² / (1 + d σ_a σ_b)`` and ``γ = √(1 − that)``: the corner exists where it is below 1.
    """
    s1 = torch.tensor(_SIGMA1, dtype=ta.dtype, device=ta.device)
    s2 = torch.tensor(_SIGMA2, dtype=ta.dtype, device=ta.device)
    det = (1.0 - d * d).clamp(min=PARALLEL_EPS**2)[..., None]
    tau4 = tau[..., None]
    x = tau4 * (s1 - d[..., None] * s2) / det
    y = tau4 * (s2 - d[..., None] * s1) / det
    w2 = 2.0 * tau4 * tau4 / (1.0 + d[..., None] * s1 * s2).clamp(min=PARALLEL_EPS**2)
    exists = w2 < 1.0
    gamma = torch.sqrt((1.0 - w2).clamp(min=0.0))
    v = gamma[..., None] * n[..., None, :] + x[..., None] * ta[..., None, :] + y[..., None] * tb[..., None, :]
    return _Corners(v, x, y, gamma, exists)


def _corner_signs(
    nt: Tensor, ga: Tensor, gb: Tensor, d: Tensor, a: Tensor, b: Tensor, thr: Tensor, tau: Tensor
) -> tuple[Tensor, Tensor]:
    """Signs of the strong links in the region beyond each corner where links ``a`` and ``b`` are strong,
    as exact limits.

    At the corner ``v = γ n + x t_a + y t_b`` link ``c`` has ``v·t_c = γ n·t_c + x t_a·t_c + y t_b·t_c``; it
    is strong with that sign where ``|v·t_c| − τ`` exceeds the rounding allowance, weak below minus it; on
    the circle (within it) its status is that of the region, found along the bisector ``u = σ_a ĝ_a + σ_b
    ĝ_b`` (``ĝ`` the gradients of ``v·t_a``, ``v·t_b`` on the sphere, pointing out of the two bands):
    strong iff ``|v·t_c|`` grows along ``u``.

    Args:
        nt, ga, gb: ``(E, K)`` ``n·t_c``, ``t_a·t_c``, ``t_b·t_c`` of each entry (pair of one curve).
        d: ``(E,)`` ``t_a·t_b``; a, b: ``(E,)`` link indices of the pair; thr: ``(E,)`` concurrency
            allowance of the vertex; tau: ``(E, L)`` tolerances.

    Returns:
        ``(E, L, 4, K)`` int8 signs (±1 strong, 0 weak) and ``(E, L, 4)`` bool: the corner exists.
    """
    x, y, gamma, exists = _corner_coefficients(d, tau)  # (E, L, 4)
    s = gamma[..., None] * nt[:, None, None]
    s.addcmul_(x[..., None], ga[:, None, None]).addcmul_(y[..., None], gb[:, None, None])  # (E, L, 4, K)
    tau_k = tau[..., None, None]  # (E, L, 1, 1)
    allowance = (thr[:, None, None] + CONCURRENT_REL * (x.abs() + y.abs()))[..., None]  # (E, L, 4, 1)
    high = tau_k + allowance
    pos, neg = s > high, s < -high
    sign = pos.to(torch.int8) - neg.to(torch.int8)
    unclear = (s.abs() >= tau_k - allowance) & (sign == 0)
    if bool(unclear.any()):  # links on a circle through the corner: the limit along the bisector
        e, lv, w, k = unclear.nonzero(as_tuple=True)
        s1 = torch.tensor(_SIGMA1, dtype=s.dtype, device=s.device)[w]
        s2 = torch.tensor(_SIGMA2, dtype=s.dtype, device=s.device)[w]
        tk, sv = tau[e, lv], s[e, lv, w, k]
        gu = s1 * (ga[e, k] - s1 * tk * sv) + s2 * (gb[e, k] - s2 * tk * sv)  # u·t_c (up to a factor > 0)
        side = torch.where(sv.abs() > allowance[e, lv, w, 0], sv.sign(), gu.sign())
        sign[e, lv, w, k] = torch.where(side * gu > 0, side, torch.zeros_like(side)).to(torch.int8)
    shape = (*sign.shape[:3], 1)
    s1 = torch.tensor(_SIGMA1, dtype=torch.int8, device=s.device)[:, None].expand(shape)
    s2 = torch.tensor(_SIGMA2, dtype=torch.int8, device=s.device)[:, None].expand(shape)
    sign.scatter_(-1, a[:, None, None, None].expand(shape), s1)
    sign.scatter_(-1, b[:, None, None, None].expand(shape), s2)
    return sign, exists


def _corner_coefficients(d: Tensor, tau: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """``x, y, γ`` ``(…, L, 4)`` and ``exists`` of the corners of pairs with ``d (…)`` at ``tau (…, L)``
    (see :func:`_corners`)."""
    s1 = torch.tensor(_SIGMA1, dtype=tau.dtype, device=tau.device)
    s2 = torch.tensor(_SIGMA2, dtype=tau.dtype, device=tau.device)
    dd = d[..., None, None]
    det = (1.0 - dd * dd).clamp(min=PARALLEL_EPS**2)
    tau4 = tau[..., None]
    x = tau4 * (s1 - dd * s2) / det
    y = tau4 * (s2 - dd * s1) / det
    w2 = 2.0 * tau4 * tau4 / (1.0 + dd * s1 * s2).clamp(min=PARALLEL_EPS**2)
    return x, y, torch.sqrt((1.0 - w2).clamp(min=0.0)), w2 < 1.0


def _corner_counts(
    nt: Tensor, ga: Tensor, gb: Tensor, d: Tensor, a: Tensor, b: Tensor, thr: Tensor, tau: Tensor
) -> Tensor:
    """τ-counts ``(E, L, 4)`` (float, −1 where the corner does not exist) of the regions of
    :func:`_corner_signs` (same arguments)."""
    sign, exists = _corner_signs(nt, ga, gb, d, a, b, thr, tau)
    return torch.where(exists, _changes(sign).to(nt.dtype), -1.0)


def _plane_angles(t: Tensor, normal: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """In-plane angles ``(B, K)`` of unit tangents ``t (B, K, 3)`` orthogonal to ``normal (B, 3)``, in the
    basis ``e1`` (the base tangent's projection), ``e2 = normal × e1`` ``(B, 3)``."""
    e1 = t[:, 0] - (t[:, 0] * normal).sum(-1, keepdim=True) * normal
    e1 = e1 / torch.linalg.vector_norm(e1, dim=-1, keepdim=True)
    e2 = torch.linalg.cross(normal, e1, dim=-1)
    return torch.atan2((t * e2[:, None]).sum(-1), (t * e1[:, None]).sum(-1)), e1, e2


def _planar_maxima(t: Tensor, normal: Tensor, tau: Tensor) -> tuple[Tensor, Tensor]:
    """Largest τ-count over the in-plane directions of planar curves, for several tolerances.

    Along ``u(ψ)`` in the plane, ``u·t_k = cos(ψ − φ_k)`` and link ``k`` changes status at ``ψ = φ_k +
    π/2 ± asin τ (mod π)``; the count is constant between consecutive breakpoints and is evaluated at the
    midpoints. Out of the plane every ``|v·t_k|`` shrinks, so the in-plane maximum is the maximum.

    Args:
        t: ``(B, K, 3)`` unit tangents orthogonal to ``normal (B, 3)``.
        tau: ``(B, J)`` tolerances.

    Returns:
        ``(B, J)`` maxima (long) and ``(B, J, 3)`` maximising directions.
    """
    phi, e1, e2 = _plane_angles(t, normal)
    if fused.compiled(t):
        best = torch.empty(tau.shape, dtype=torch.long)
        dirs = t.new_empty(*tau.shape, 3)
        fused.planar_sweep(
            *(x.contiguous().numpy() for x in (phi, e1, e2, t, tau.to(t.dtype))), best.numpy(), dirs.numpy()
        )
        return best, dirs
    beta = torch.asin(tau.clamp(max=1.0))[..., None]  # (B, J, 1)
    base = phi[:, None] + math.pi / 2
    breaks = torch.remainder(torch.cat([base + beta, base - beta], -1), math.pi).sort(-1).values
    gaps = torch.cat([breaks[..., 1:] - breaks[..., :-1], breaks[..., :1] + math.pi - breaks[..., -1:]], -1)
    psi = breaks + gaps / 2  # (B, J, 2K)
    best = torch.empty(tau.shape, dtype=torch.long, device=t.device)
    dirs = t.new_empty(*tau.shape, 3)
    rows = max(1, _BLOCK_ELEMENTS // max(psi.shape[1] * psi.shape[2] * t.shape[1], 1))
    for r0 in range(0, t.shape[0], rows):
        sl = slice(r0, r0 + rows)
        u = (
            torch.cos(psi[sl])[..., None] * e1[sl, None, None]
            + torch.sin(psi[sl])[..., None] * e2[sl, None, None]
        )
        s = torch.einsum("bjmd,bkd->bjmk", u, t[sl])
        count = _changes(_strong_sign(s, tau[sl, :, None, None]))  # (b, J, 2K)
        best[sl], pick = count.max(-1)
        dirs[sl] = u.gather(2, pick[..., None, None].expand(-1, -1, 1, 3))[:, :, 0]
    return best, dirs


def _fast_wedges(tl: Tensor, n: Tensor, limit: Tensor, valid: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Wedge counts of every vertex whose other links all clear ``limit``, in float32 where it decides.

    Like :func:`_vertex_counts`, but a vertex with another link within ``limit`` is only reported
    (``crowded``), not resolved: the robust maximum evaluates its corners exactly instead.

    Args:
        tl: ``(3, K, B)`` component-first unit tangents; n: ``(3, P, B)`` unit vertices;
        limit: ``(P, B)`` clearance a vertex needs; valid: ``(P, B)`` pairs that are not parallel.

    Returns:
        ``(4, P, B)`` counts (float), ``(P, B)`` clearances (sine) and ``(P, B)`` bool ``crowded``.
    """
    pairs = _pair_tables(tl.shape[1], tl.device)

    def signs(tt: Tensor, nn: Tensor, lim: Tensor, dtype: torch.dtype) -> tuple[Tensor, Tensor]:
        y = _dots0(tt.to(dtype), (nn / lim).to(dtype))  # (K, P, b): (n·t) / lim
        sign = y.sign()
        sign.view(-1, y.shape[-1]).index_fill_(0, pairs.own, 0.0)
        y.abs_().view(-1, y.shape[-1]).index_fill_(0, pairs.own, math.inf)
        clearance = y.amin(0).to(tl.dtype).mul_(lim).clamp_(max=1.0)
        return _wedge_counts_fast(sign, pairs).to(tl.dtype), clearance

    lim32 = limit + _FLOAT32_SLACK
    counts, clearance = signs(tl, n, lim32, torch.float32)
    redo = ((clearance <= lim32) & valid).any(0)
    if bool(redo.any()):
        i = redo.nonzero()[:, 0]
        counts[..., i], clearance[..., i] = signs(tl[..., i], n[..., i], limit[:, i], torch.float64)
    return counts, clearance, (clearance <= limit) & valid


class _Robust(NamedTuple):
    """Result of :func:`_robust_max`."""

    maxima: Tensor  # (B, 3) long: the largest τ-count at the tolerances (τ/2, τ, τ + ρ)
    direction: Tensor  # (B, 3) float64 unit direction realising the label
    unresolved: Tensor  # (B,) bool: no direction realising the maximum was found


def _walk(t: Tensor, cand: tuple[Tensor, ...], tau: Tensor) -> tuple[Tensor, Tensor]:
    """Directions inside the regions beyond corners, along their bisectors.

    From the corner ``v_0`` of each candidate the arc ``cos θ v_0 + sin θ u`` (``u`` the unit bisector)
    is tried at ``θ = ½·4^{−q}``; a point is inside the region where every link strong there (its limit
    signs, :func:`_corner_signs`) is strong with its sign, and the one with the largest strong margin
    ``min σ_c v·t_c`` is kept. Weak links may turn strong there: at a maximising region that cannot
    change the count.

    Args:
        t: ``(B, K, 3)`` tangents; cand: ``(B, C, 3)`` ``t_a``, ``t_b``, ``n``, ``(B, C)`` ``d``, long
            ``wedge``, ``a``, ``b`` and ``thr``; tau: ``(B,)`` tolerance.

    Returns:
        ``(B, C, 3)`` directions and ``(B, C)`` strong margins (−1 where no point was inside).
    """
    ta, tb, n, d, wedge, a, b, thr = cand
    n_curves, width = wedge.shape
    flat = n_curves * width
    nt, ga, gb = (torch.einsum("bcd,bkd->bck", x, t).reshape(flat, -1) for x in (n, ta, tb))
    sign, _ = _corner_signs(
        nt,
        ga,
        gb,
        d.reshape(flat),
        a.reshape(flat),
        b.reshape(flat),
        thr.reshape(flat),
        tau.repeat_interleave(width)[:, None],
    )  # (BC, 1, 4, K)
    sign = sign[:, 0].gather(1, wedge.reshape(flat, 1, 1).expand(-1, 1, t.shape[1]))[:, 0]
    sign = sign.reshape(n_curves, width, -1).to(t.dtype)
    c = _corners(ta, tb, n, d, tau[:, None])
    take = wedge[..., None]
    v0 = c.v.gather(2, take[..., None].expand(-1, -1, 1, 3))[:, :, 0]
    exists = c.exists.gather(2, take)[..., 0]
    s1 = torch.tensor(_SIGMA1, dtype=t.dtype, device=t.device)[wedge][..., None]
    s2 = torch.tensor(_SIGMA2, dtype=t.dtype, device=t.device)[wedge][..., None]
    tk = tau[:, None, None]
    ga, gb = ta - s1 * tk * v0, tb - s2 * tk * v0
    tiny = torch.finfo(t.dtype).tiny
    u = s1 * ga / torch.linalg.vector_norm(ga, dim=-1, keepdim=True).clamp(min=tiny)
    u = u + s2 * gb / torch.linalg.vector_norm(gb, dim=-1, keepdim=True).clamp(min=tiny)
    u = u - (u * v0).sum(-1, keepdim=True) * v0
    u = u / torch.linalg.vector_norm(u, dim=-1, keepdim=True).clamp(min=tiny)
    theta = torch.tensor(_WALK, dtype=t.dtype, device=t.device)
    v = torch.cos(theta)[:, None] * v0[:, :, None] + torch.sin(theta)[:, None] * u[:, :, None]  # (B, C, Q, 3)
    s = torch.einsum("bcqd,bkd->bcqk", v, t) * sign[:, :, None]
    margin = torch.where(sign[:, :, None] != 0, s, 1.0).amin(-1)  # (B, C, Q)
    good = (margin > tau[:, None, None]) & exists[..., None]
    key, q = torch.where(good, margin, -1.0).max(-1)
    return v.gather(2, q[..., None, None].expand(-1, -1, 1, 3))[:, :, 0], key


class _General(NamedTuple):
    """Vertex and corner tables of the general (non-planar) curves ``g`` of a chunk."""

    g: Tensor  # (g,) their rows in the chunk
    tables: tuple[Tensor, ...]  # t_a, t_b, n (3, P, g); d, thr (P, g); Gram matrices (g, K, K)
    wedge_count: Tensor  # (g, 4P) fast wedge counts (valid at every level), −1 where slow or invalid
    proxy: Tensor  # (g, 4P) margin proxy of every (vertex, wedge)
    p_idx: Tensor  # (E,) pair of each slow entry
    b_idx: Tensor  # (E,) its curve (index into g)
    slow_vals: Tensor  # (E, 4, 3) counts of the slow corners per level (−1: none or not evaluated)
    hi_known: Tensor  # (g,) bool: the maximum at τ + ρ is known
    limit: Tensor  # (P, g) clearance a vertex needs for its wedge counts to hold at its corners
    sampled: tuple[Tensor, Tensor]  # (g, 3, 3) best sampled direction per level and (g, 3) its count


def _projected(t: Tensor, normal: Tensor, off_plane: Tensor, levels: Tensor) -> tuple[Tensor, Tensor]:
    """Projections ``(b, K, 3)`` of nearly planar curves ``t`` on their planes (``normal (b, 3)``, largest
    distance ``off_plane (b,)``), normalised, and the tolerances ``(b, 6)`` whose in-plane maxima bracket
    the curves' maxima at ``levels (b, 3)``: the levels widened, then narrowed, by the distance."""
    tp = t - (t * normal[:, None]).sum(-1, keepdim=True) * normal[:, None]
    tp = tp / torch.linalg.vector_norm(tp, dim=-1, keepdim=True)
    delta = (1.0001 * off_plane + 1e-15)[:, None]
    return tp, torch.cat([levels + delta, (levels - delta).clamp(min=0.0)], 1)


def _planar_robust(t: Tensor, levels: Tensor) -> tuple[_Robust, Tensor]:
    """:func:`_robust_chunk` of the (nearly) planar curves whose in-plane maxima bracket their maxima,
    compiled (:func:`morphnet.morphology.fused.planar_robust`); ``t (B, K ≥ 2, 3)`` unit CPU float64.

    Returns:
        the :class:`_Robust` of every curve (meaningful on the curves done) and ``(B,)`` bool: done.
    """
    n_curves = t.shape[0]
    maxima = torch.zeros(n_curves, 3, dtype=torch.long)
    direction = t.new_zeros(n_curves, 3)
    found = torch.zeros(n_curves, dtype=torch.bool)
    done = torch.zeros(n_curves, dtype=torch.bool)
    fused.planar_robust(
        t.contiguous().numpy(),
        levels.contiguous().numpy(),
        PARALLEL_EPS,
        _PLANAR_FRACTION,
        *(x.numpy() for x in (maxima, direction, found, done)),
    )
    return _Robust(maxima, direction, ~found), done


def _robust_chunk(t: Tensor, levels: Tensor) -> _Robust:
    """:func:`_robust_max` on one chunk of unit float64 tangents ``t (b, K, 3)``, ``levels (b, 3)``."""
    b, n_links = t.shape[:2]
    dev = t.device
    s0 = (t * t[:, :1]).sum(-1)
    maxima = _changes(_strong_sign(s0[:, None], levels[..., None]))  # (b, 3): the base tangent
    fixed = [(t[:, :1].expand(b, 3, 3).clone(), maxima.clone())]  # (directions, counts) per level
    pairs = _pair_tables(n_links, dev)
    if pairs.a.numel() == 0:
        return _Robust(maxima, t[:, 0].clone(), torch.zeros(b, dtype=torch.bool, device=dev))
    tl = t.permute(2, 1, 0).contiguous()  # (3, K, b)
    ta, tb = tl.index_select(1, pairs.a), tl.index_select(1, pairs.b)  # (3, P, b)
    cross = _cross0(ta, tb)
    size = torch.sqrt(cross[0] ** 2 + cross[1] ** 2 + cross[2] ** 2)  # (P, b)
    s_max, p_max = size.max(0)
    normal = cross[:, p_max, torch.arange(b, device=dev)].T / s_max.clamp(min=PARALLEL_EPS)[:, None]
    off_plane = (t * normal[:, None]).sum(-1).abs().amax(-1)
    general = s_max > PARALLEL_EPS
    # (nearly) planar curves: the in-plane maxima of the projected curve bracket the maximum
    flat = (general & (off_plane <= _PLANAR_FRACTION * levels[:, 0])).nonzero()[:, 0]
    if flat.numel():
        tp, taus = _projected(t[flat], normal[flat], off_plane[flat], levels[flat])
        top, dirs = _planar_maxima(tp, normal[flat], taus)
        done = (top[:, :3] == top[:, 3:]).all(-1)
        rows = flat[done]
        maxima[rows] = torch.maximum(maxima[rows], top[done, :3])
        general[rows] = False
        pad_dir, pad_count = t[:, :1].expand(b, 3, 3).clone(), torch.full_like(maxima, -1)
        pad_dir[rows], pad_count[rows] = dirs[done, :3], top[done, :3]
        fixed.append((pad_dir, pad_count))
    g = general.nonzero()[:, 0]
    gen = _general_maxima(t, levels, maxima, g, pairs, (tl, ta, tb, cross, size)) if g.numel() else None
    if gen is not None:
        pad_dir, pad_count = t[:, :1].expand(b, 3, 3).clone(), torch.full_like(maxima, -1)
        pad_dir[g], pad_count[g] = gen.sampled
        fixed.append((pad_dir, pad_count))
    # realise: at τ + ρ where the maximum holds there (a cap of radius ρ), else at τ
    hi_known = torch.ones(b, dtype=torch.bool, device=dev)
    if gen is not None:
        hi_known[g] = gen.hi_known
    level = torch.where(hi_known & (maxima[:, 2] == maxima[:, 1]), 2, 1)
    everyone = torch.arange(b, device=dev)
    direction, found = _realise_at(t, everyone, level, maxima, levels, fixed, gen, pairs)
    if gen is not None and not bool(gen.hi_known.all()):
        # the maximum at τ + ρ, deferred: where the label's direction keeps its count there it is the
        # label; elsewhere its slow corners are evaluated and the label realised again if it holds there
        rows = g[~gen.hi_known]
        s = (t[rows] * direction[rows, None]).sum(-1)
        held = _changes(_strong_sign(s, levels[rows, 2:])) == maxima[rows, 1]
        maxima[rows[held], 2] = maxima[rows[held], 1]
        rest = rows[~held]
        if rest.numel():
            position = torch.full((b,), -1, dtype=torch.long, device=dev)
            position[g] = torch.arange(g.numel(), device=dev)
            pick = (position[rest][:, None] == gen.b_idx[None]).any(0)
            if bool(pick.any()):
                lvg = levels[g]
                gen.slow_vals[pick, :, 2:] = _slow_corners(
                    t[g],
                    gen.tables,
                    pairs,
                    gen.p_idx[pick],
                    gen.b_idx[pick],
                    lvg[:, 2:],
                    gen.limit,
                    maxima[g, 2],
                )
                top = torch.full((g.numel(),), -1, dtype=torch.long, device=dev).scatter_reduce(
                    0, gen.b_idx[pick], gen.slow_vals[pick, :, 2].amax(-1).long(), "amax"
                )
                maxima[g, 2] = torch.maximum(maxima[g, 2], top)
            again = rest[maxima[rest, 2] == maxima[rest, 1]]
            if again.numel():
                v, ok = _realise_at(t, again, torch.full_like(again, 2), maxima, levels, fixed, gen, pairs)
                direction[again] = torch.where(ok[:, None], v, direction[again])
                found[again] |= ok
    return _Robust(maxima, direction, ~found)


def _general_maxima(
    t: Tensor, levels: Tensor, maxima: Tensor, g: Tensor, pairs: _Pairs, tables: tuple[Tensor, ...]
) -> _General:
    """Maxima of the general curves ``g`` of a chunk from their vertices and corners (updates ``maxima``
    in place): the fast wedge counts, and the slow corners at ``τ/2``, then at ``τ`` where one of them
    beats the other candidates (the maximum at ``τ + ρ`` is left to :func:`_robust_chunk`)."""
    dev = t.device
    whole = g.numel() == t.shape[0]
    tg = t if whole else t[g]
    tlg, tag, tbg, crg, szg = (x if whole else x[..., g] for x in tables)
    lvg = levels[g]
    valid = szg > PARALLEL_EPS
    safe = szg.clamp(min=PARALLEL_EPS)
    n = crg / safe
    d = tag[0] * tbg[0] + tag[1] * tbg[1] + tag[2] * tbg[2]  # (P, g)
    thr = CONCURRENT_ABS + CONCURRENT_REL / safe
    tau_hi = lvg[:, 2][None]
    radius = tau_hi * torch.sqrt(2.0 / (1.0 - d.abs()).clamp(min=PARALLEL_EPS**2))
    limit = thr + tau_hi + 1.01 * radius
    counts, clearance, crowded = _fast_wedges(tlg, n, limit, valid)
    slow = (crowded | (radius >= CORNER_CAP)) & valid
    counts = torch.where(valid & ~slow, counts, -1.0)  # (4, P, g): valid at every level
    wedge_count = counts.permute(2, 1, 0).reshape(g.numel(), -1)  # (g, 4P), index 4 p + wedge
    maxima[g] = torch.maximum(maxima[g], wedge_count.amax(-1).long()[:, None])
    p_idx, b_idx = slow.nonzero(as_tuple=True)
    # where most vertices are slow (large τ), a few sampled directions give lower bounds that let most
    # slow corners be skipped
    dirs = fibonacci_sphere(_LOWER_DIRECTIONS, dtype=t.dtype, device=dev)
    sampled = (t.new_zeros(g.numel(), 3, 3), torch.full_like(maxima[g], -1))
    many = (slow.sum(0) > max(_LOWER_DIRECTIONS // 4, slow.shape[0] // 8)).nonzero()[:, 0]
    if many.numel():
        s = torch.einsum("gkd,nd->gnk", tg[many], dirs)
        best, pick = _changes(_strong_sign(s[:, None], lvg[many, :, None, None])).max(-1)  # (m, 3)
        sampled[0][many], sampled[1][many] = dirs[pick], best
        maxima[g[many]] = torch.maximum(maxima[g[many]], best)
    slow_vals = t.new_full((p_idx.numel(), 4, 3), -1.0)
    hi_known = torch.ones(g.numel(), dtype=torch.bool, device=dev)
    tables_g = (tag, tbg, n, d, thr, torch.bmm(tg, tg.transpose(1, 2)) if p_idx.numel() else tg)
    if p_idx.numel():
        # τ/2 first: where neither a slow corner nor the base tangent beats the other candidates at
        # τ + ρ there, the maxima are equal at every level (they only fall as the tolerance grows),
        # and the slow corners need no other level
        known = maxima[g]  # lower bounds at each level: base tangent, fast wedges, sampled directions
        slow_vals[..., :1] = _slow_corners(tg, tables_g, pairs, p_idx, b_idx, lvg[:, :1], limit, known[:, 0])
        top = torch.full_like(known[:, 0], -1).scatter_reduce(
            0, b_idx, slow_vals[..., 0].amax(-1).long(), "amax"
        )
        beats = torch.maximum(top, known[:, 0]) > known[:, 2]
        hi_known = ~beats
        redo = beats[b_idx]
        if bool(redo.any()):
            slow_vals[redo, :, 1:2] = _slow_corners(
                tg, tables_g, pairs, p_idx[redo], b_idx[redo], lvg[:, 1:2], limit, known[:, 1]
            )
        per_curve = torch.full_like(maxima[g], -1).scatter_reduce(
            0, b_idx[:, None].expand(-1, 3), slow_vals.amax(1).long(), "amax"
        )
        maxima[g] = torch.maximum(maxima[g], per_curve)
    dot = d.T  # (g, P)
    h_same = torch.sqrt(((1.0 + dot) / 2).clamp(min=0.0))
    h_diff = torch.sqrt(((1.0 - dot) / 2).clamp(min=0.0))
    clr = clearance.T
    q_same, q_diff = clr * h_same / (1.0 + h_same), clr * h_diff / (1.0 + h_diff)
    proxy = torch.stack([q_same, q_diff, q_diff, q_same], -1).reshape(g.numel(), -1)  # (g, 4P)
    return _General(g, tables_g, wedge_count, proxy, p_idx, b_idx, slow_vals, hi_known, limit, sampled)


def _realise_at(
    t: Tensor,
    rows: Tensor,
    level: Tensor,
    maxima: Tensor,
    levels: Tensor,
    fixed: list[tuple[Tensor, Tensor]],
    gen: _General | None,
    pairs: _Pairs,
) -> tuple[Tensor, Tensor]:
    """Directions ``(r, 3)`` of the chunk's curves ``rows`` whose τ-count at ``levels[level]`` is
    ``maxima[level]`` (``level (r,)``), centred among their strong links, and ``(r,)`` bool found.

    Candidates: the directions of known counts (``fixed``: the base tangent, the planar maxima), then
    the best corners in rounds of growing width — each first through its vertex's own cell (where every
    link is strong there the τ-count is the raw count), else by :func:`_walk`.
    """
    dev, dt = t.device, t.dtype
    target = maxima[rows].gather(1, level[:, None])[:, 0]
    tau_r = levels[rows].gather(1, level[:, None])[:, 0]
    tr = t[rows]
    best_key = torch.full((rows.numel(),), -2.0, dtype=dt, device=dev)
    best_dir = tr[:, 0].clone()
    everyone = torch.arange(rows.numel(), device=dev)
    for dirs, cnt in fixed:
        v = dirs[rows].gather(1, level[:, None, None].expand(-1, 1, 3))[:, 0]
        ok = cnt[rows].gather(1, level[:, None])[:, 0] == target
        _keep_best(
            best_key,
            best_dir,
            everyone,
            v[:, None],
            torch.where(ok, _strong_margin(tr, v, tau_r), -1.0)[:, None],
        )
    if gen is not None:
        position = torch.full((t.shape[0],), -1, dtype=torch.long, device=dev)
        position[gen.g] = torch.arange(gen.g.numel(), device=dev)
        sub = (position[rows] >= 0).nonzero()[:, 0]  # rows with corners (index into rows)
        gi = position[rows[sub]]  # their index into g
        cc = gen.wedge_count[gi]
        if gen.p_idx.numel():  # the slow corners' counts at each curve's level
            mine = (gi[:, None] == gen.b_idx[None]).any(0)
            if bool(mine.any()):
                local = torch.full((gen.g.numel(),), -1, dtype=torch.long, device=dev)
                local[gi] = torch.arange(gi.numel(), device=dev)
                e_rows = local[gen.b_idx[mine]]
                col = gen.p_idx[mine][:, None] * 4 + torch.arange(4, device=dev)
                lev = level[sub][e_rows]
                cc = cc.clone()
                cc[e_rows[:, None], col] = gen.slow_vals[mine].gather(2, lev[:, None, None].expand(-1, 4, 1))[
                    ..., 0
                ]
        rank = _distinct(torch.where(cc == target[sub][:, None], gen.proxy[gi].clamp(0.0, 0.5) + 1.0, -1.0))
        width, k, start = rank.shape[1], _TOP_CANDIDATES, 0
        tag, tbg, n, d, thr, _ = gen.tables
        live_rows = torch.arange(sub.numel(), device=dev)
        while live_rows.numel() and start < width:
            stop = min(start + k, width)
            idx = rank[live_rows].topk(stop, dim=-1).indices[:, start:]
            live = rank[live_rows].gather(1, idx) > 0
            pair, wedge = idx // 4, idx % 4
            col = gi[live_rows][:, None]
            cand = (
                tag[:, pair, col].permute(1, 2, 0),
                tbg[:, pair, col].permute(1, 2, 0),
                n[:, pair, col].permute(1, 2, 0),
                d[pair, col],
                wedge,
                pairs.a[pair],
                pairs.b[pair],
                thr[pair, col],
            )
            r_idx = sub[live_rows]  # index into rows
            v, count, margin = _realise(tr[r_idx], cand[2], cand[0], cand[1], cand[7][..., None], wedge)
            sine = torch.sin(margin)
            ok = live & (count == target[r_idx][:, None].to(count.dtype)) & (sine > tau_r[r_idx][:, None])
            _keep_best(best_key, best_dir, r_idx, v, torch.where(ok, sine, -1.0))
            walk = best_key[r_idx] < 0
            if bool(walk.any()):
                v, key = _walk(tr[r_idx[walk]], tuple(x[walk] for x in cand), tau_r[r_idx[walk]])
                _keep_best(best_key, best_dir, r_idx[walk], v, torch.where(live[walk], key, -1.0))
            more = live.all(-1) & (stop < width)
            live_rows = live_rows[(best_key[r_idx] < 0) & more]
            start, k = stop, 4 * k
    strong = (tr * best_dir[:, None]).sum(-1).abs() > tau_r[:, None]
    found = best_key >= 0
    refined = _refine_margin(tr, best_dir, strong)
    return torch.where(found[:, None], refined, best_dir), found


def _keep_best(best_key: Tensor, best_dir: Tensor, rows: Tensor, v: Tensor, key: Tensor) -> None:
    """Replaces ``best_dir[rows]`` (in place) by the candidate of ``v (r, C, 3)`` with the largest ``key``
    ``(r, C)`` where that exceeds ``best_key[rows]``."""
    k_best, j = key.max(-1)
    better = k_best > best_key[rows]
    best_key[rows] = torch.where(better, k_best, best_key[rows])
    pick = v[torch.arange(rows.numel(), device=v.device), j]
    best_dir[rows] = torch.where(better[:, None], pick, best_dir[rows])


def _slow_corners(
    t: Tensor,
    tables: tuple[Tensor, ...],
    pairs: _Pairs,
    p_idx: Tensor,
    b_idx: Tensor,
    tau: Tensor,
    limit: Tensor,
    floor: Tensor,
) -> Tensor:
    """:func:`_corner_counts` of the entries ``(p_idx, b_idx)`` (pair, curve) at tolerances ``tau (b, L)``,
    in blocks of bounded memory; ``tables``: ``(t_a, t_b, n)`` ``(3, P, b)``, ``d`` and ``thr`` ``(P, b)``
    and the Gram matrices ``(b, K, K)``.

    An entry whose corners cannot beat ``floor (b,)`` (a count attained at every level asked for) is
    skipped: near the vertex every link beyond ``limit (P, b)`` keeps the sign of ``n·t_c`` (or is weak,
    which only removes changes), so the count is at most that of the sequence whose other links take
    either sign (:func:`_free_changes`).

    Returns:
        ``(E, 4, L)`` counts (float, −1 where the corner does not exist or the entry was skipped).
    """
    _, _, n, d, thr, gram = tables
    out = t.new_full((p_idx.numel(), 4, tau.shape[1]), -1.0)
    step = max(1, _BLOCK_ELEMENTS // (4 * tau.shape[1] * t.shape[1]))
    links = torch.arange(t.shape[1], device=t.device)
    for e0 in range(0, p_idx.numel(), step):
        pe, be = p_idx[e0 : e0 + step], b_idx[e0 : e0 + step]
        a, b = pairs.a[pe], pairs.b[pe]
        nt = torch.einsum("ed,ekd->ek", n[:, pe, be].T, t[be])
        free = (nt.abs() <= limit[pe, be, None]) | (links == a[:, None]) | (links == b[:, None])
        keep = (_free_changes(free, nt > 0) > floor[be]).nonzero()[:, 0]
        if keep.numel() == 0:
            continue
        pe, be, a, b = pe[keep], be[keep], a[keep], b[keep]
        out[e0 + keep] = _corner_counts(
            nt[keep], gram[be, a], gram[be, b], d[pe, be], a, b, thr[pe, be], tau[be]
        ).transpose(1, 2)
    return out


def _free_changes(free: Tensor, positive: Tensor) -> Tensor:
    """Largest number of sign changes of sequences ``(…, K)`` whose ``free`` entries take either sign and
    the others the sign ``positive`` says: all ``K − 1`` steps, less one for every pair of consecutive fixed
    entries whose distance has the wrong parity for their signs (equal signs need an even number of steps,
    opposite ones an odd number)."""
    k = free.shape[-1]
    idx = torch.arange(k, device=free.device).expand_as(free)
    alternated = positive ^ (idx % 2 == 1)
    last = torch.where(free, -1, idx).cummax(-1).values
    prev = torch.cat([torch.full_like(last[..., :1], -1), last[..., :-1]], -1)
    lost = ~free & (prev >= 0) & (alternated.gather(-1, prev.clamp(min=0)) != alternated)
    return (k - 1) - lost.sum(-1)


def _strong_margin(t: Tensor, v: Tensor, tau: Tensor) -> Tensor:
    """``(B,)`` smallest ``|v·t_k|`` over the strong links (``> tau (B,)``), 1 if none."""
    s = (t * v[:, None]).sum(-1).abs()
    return torch.where(s > tau[:, None], s, 1.0).amin(-1)


def _robust_max(t: Tensor, levels: Tensor, chunk_size: int) -> _Robust:
    """Largest τ-counts over the sphere at the tolerances ``levels (B, 3)`` and a realising direction.

    The τ-count is constant on the cells of the arrangement of the circles ``v·t_k = ±τ`` and lower
    semicontinuous, so its maximum is attained on a cell whose bounding circles all face it with their
    strong side: next to a corner (the crossing of the circles of links ``a``, ``b`` for signs
    ``(σ_a, σ_b)``, in the region where both are strong) or on a cap around ``±t_k`` (only when every link
    is parallel to ``t_0`` within ``2τ``; ``t_0`` is always tried). The corners near ``+n_ab`` suffice
    (``−v`` has the same count). Where no other link comes within ``τ + |corner − n_ab|`` of the vertex,
    the region's count is the wedge count of the exact maximum (:func:`_fast_wedges`, shared by every
    tolerance); the other corners are evaluated exactly as limits (:func:`_corner_counts`). Planar
    curves (and curves within a small fraction of τ of a plane, bracketed by their projection) use the
    in-plane breakpoints (:func:`_planar_maxima`). The label is realised at ``τ + ρ`` where the maximum
    holds there (else at ``τ``) by a walk from the best corners along their bisectors (:func:`_walk`),
    then centred among its strong links (:func:`_refine_margin`). On the CPU with numba the planar curves
    take the compiled form of that path (:func:`_planar_robust`), the others the torch chunks.

    Args:
        t: ``(B, K, 3)`` tangents (normalised here, in float64).
        levels: ``(B, 3)`` tolerances ``(τ/2, τ, τ + ρ)``.
        chunk_size: at most this many curves per chunk (fewer where the vertex tables would be large).

    Returns:
        :class:`_Robust`.
    """
    t = t.to(torch.float64)
    t = t / torch.linalg.vector_norm(t, dim=-1, keepdim=True)
    n_curves, n_links = t.shape[:2]
    if fused.compiled(t) and n_links >= 2 and n_curves:
        out, done = _planar_robust(t, levels)
        rest = (~done).nonzero()[:, 0]
        if rest.numel() == n_curves:
            return _robust_chunks(t, levels, chunk_size)
        if rest.numel():  # the others by the torch path
            sub = _robust_chunks(t[rest], levels[rest], chunk_size)
            out.maxima[rest], out.direction[rest], out.unresolved[rest] = sub
        return out
    return _robust_chunks(t, levels, chunk_size)


def _robust_chunks(t: Tensor, levels: Tensor, chunk_size: int) -> _Robust:
    """:func:`_robust_max` of unit float64 tangents ``t`` by :func:`_robust_chunk`, in chunks."""
    n_curves, n_links = t.shape[:2]
    per_curve = n_links * max(n_links * (n_links - 1) // 2, 1)
    step = max(1, min(chunk_size, _TABLE_ELEMENTS // per_curve))
    parts = [_robust_chunk(t[c0 : c0 + step], levels[c0 : c0 + step]) for c0 in range(0, n_curves, step)]
    if not parts:
        empty = torch.zeros(0, dtype=torch.long, device=t.device)
        return _Robust(empty.reshape(0, 3), t.new_zeros(0, 3), empty.bool())
    return _Robust(*(torch.cat(x) for x in zip(*parts, strict=True)))


# ------------------------------------------------------------------------------------------ public


def describe(
    tangents: Tensor,
    direction: str | Sequence[float] | Tensor = "initial",
    *,
    tol: float = 1e-6,
    n_directions: int = 1000,
    return_max_set: bool = False,
    chunk_size: int = 512,
    tau: float | Tensor | None = None,
    rho: float | Tensor | None = None,
) -> MorseResult:
    """Morse descriptor of every curve along the direction picked by a strategy.

    Strategies:
        ``"initial"``: ``v = t_0`` (counts 0/1/2 read as J/C/S).
        ``"distal"``: ``v ⟂ t_tip`` in the plane of ``t_0`` and ``t_tip`` (fallbacks in
        :func:`distal_direction`). The tip-link factor is set to exactly 0, so the last joint never
        counts and the tip link is left out of the margin (``π/2`` when no link is left, K = 1). The
        count equals ``morse_number(tangents[:, :-1], direction)``.
        ``"max"``: the robust maximum (docs/physics.md §6.3): the largest τ-count (:func:`tau_count`:
        sign changes of ``v·t_k`` between consecutive links with ``|v·t_k| > τ``) over the sphere,
        exact (see :func:`_robust_max`). ``count == tau_count(tangents, direction, tau)``, ``margin``
        is the angular radius around ``direction`` on which the τ-count provably stays at ``count``,
        and ``count_range`` holds the maxima at ``τ + ρ`` and ``τ/2``. A sample is ambiguous where they
        differ (``reason``: ``thin`` — no cap of radius ``ρ`` holds the label; ``tolerance`` — a
        perturbation of the tangents below ``τ/2`` may raise it), where ``margin < tol`` or where no
        realising direction was found (``unresolved``). Otherwise every perturbation of the tangents by
        less than ``min(τ/2, ρ)`` (rad) keeps the label.
        ``"max_exact"``: exact maximum of the raw count over the sphere, the degenerate-cell maximum
        (see :func:`_exact_max`); the direction lies inside a maximising cell, chosen for a large margin.
        Cells narrower than about ``PARALLEL_EPS`` or ``CONCURRENT_ABS`` (radians) are below float64
        resolution and may be missed. Nearly (not exactly) planar or nearly concurrent arrangements have
        genuinely tiny cells, which often hold the maximum: such results come with a tiny margin and are
        flagged ambiguous.
        ``"sampled"``: best of ``n_directions`` Fibonacci-sphere directions (largest count, then
        largest margin), the seed's spherical search.
        a vector ``(3,)`` or ``(B, 3)``: that direction, normalised.

    For every strategy except ``"distal"`` and ``"max"``, ``count == morse_number(tangents, direction)``;
    for ``"max"``, ``count == tau_count(tangents, direction, tau)``, which is the same where no link is
    weak (every ``|direction·t_k| > τ``).

    Args:
        tangents: ``(B, K, 3)`` unit link tangents (link 0 at the base).
        direction: strategy name or fixed direction.
        tol: margin (radians) below which a sample is flagged ambiguous.
        n_directions: number of directions of ``"sampled"``.
        return_max_set: with ``"max_exact"``, also return every maximising candidate in ``max_set``.
        chunk_size: curves per chunk of ``"max"`` and ``"max_exact"``.
        tau: tolerance τ of ``"max"`` (sine of an angle; a float or ``(B,)``), default
            :func:`default_tau` of the tangents' dtype (``TAU`` = 1e-6 for float32 and float64).
        rho: direction radius ρ of ``"max"`` (rad; a float or ``(B,)``), default ``τ``.

    Returns:
        :class:`MorseResult` with per-sample fields.

    Raises:
        ValueError: unknown strategy, bad shapes, a zero direction or non-finite values.
    """
    t = _as_tangents(tangents)
    if not isinstance(direction, str):
        return _evaluate(t, as_direction(direction, t, "direction"), tol)
    if direction == "initial":
        return _evaluate(t, t[:, 0] / torch.linalg.vector_norm(t[:, 0], dim=-1, keepdim=True), tol)
    if direction == "distal":
        _check_finite(t, "tangents")
        return _evaluate(t, distal_direction(t), tol, exclude_tip=True)
    if direction == "sampled":
        if n_directions < 1:
            raise ValueError(f"n_directions must be >= 1, got {n_directions}")
        _check_finite(t, "tangents")
        return _evaluate(t, _sampled_direction(t, n_directions), tol)
    if direction in ("max", "max_exact"):
        if chunk_size < 1:
            raise ValueError(f"chunk_size must be >= 1, got {chunk_size}")
        _check_finite(t, "tangents")
        if direction == "max":
            if return_max_set:
                raise ValueError('return_max_set needs the "max_exact" strategy')
            return _robust_result(t, tau, rho, tol, chunk_size)
        v, max_set = _exact_max(t, chunk_size, return_max_set)
        result = _evaluate(t, v.to(t.dtype), tol)
        result.max_set = max_set
        return result
    raise ValueError(f"unknown direction strategy {direction!r}; expected one of {STRATEGIES} or a 3-vector")


def _robust_result(
    t: Tensor, tau: float | Tensor | None, rho: float | Tensor | None, tol: float, chunk_size: int
) -> MorseResult:
    """The ``"max"`` strategy of :func:`describe` (see there)."""
    tau_t = _per_sample(default_tau(t.dtype) if tau is None else tau, t, "tau")
    rho_t = tau_t.clone() if rho is None else _per_sample(rho, t, "rho")
    levels = torch.stack([tau_t / 2, tau_t, tau_t + rho_t], -1)
    found = _robust_max(t, levels, chunk_size)
    t64 = t.to(torch.float64)
    t64 = t64 / torch.linalg.vector_norm(t64, dim=-1, keepdim=True)
    if fused.compiled(t64):
        here = torch.empty(t.shape[0], 3, dtype=torch.long)
        low = t64.new_empty(t.shape[0], 2)
        critical = torch.empty(t.shape[0], t.shape[1] - 1, dtype=torch.bool)
        fused.label_fields(
            *(x.contiguous().numpy() for x in (t64, found.direction, levels, tau_t, here, low, critical))
        )
    else:
        s = _dots(t64, found.direction)  # (B, K), elementwise: independent of the batch
        here = _changes(_strong_sign(s[:, None], levels[..., None]))  # (B, 3)
        low = _strong_lows(s, levels[:, 1:])
        critical = _strong_critical(s, tau_t[:, None])
    maxima = torch.maximum(found.maxima, here)
    count = maxima[:, 1]
    unresolved = found.unresolved | (here[:, 1] != count)
    margin = _holding_radius(low, here[:, 1:], tau_t, count)
    reason = (
        (margin < tol).to(torch.int8) * AMBIGUOUS_MARGIN
        + (maxima[:, 0] > count).to(torch.int8) * AMBIGUOUS_TOLERANCE
        + (maxima[:, 2] < count).to(torch.int8) * AMBIGUOUS_THIN
        + unresolved.to(torch.int8) * AMBIGUOUS_UNRESOLVED
    )
    return MorseResult(
        count=count,
        direction=found.direction.to(t.dtype),
        critical=critical,
        margin=margin.to(t.dtype),
        ambiguous=reason != 0,
        reason=reason,
        tau=tau_t.to(t.dtype),
        count_range=torch.stack([maxima[:, 2], maxima[:, 0]], -1),
    )


def _strong_lows(s: Tensor, cuts: Tensor) -> Tensor:
    """``(B, J)`` smallest ``|s_k|`` over the links strong at each of ``cuts (B, J)`` (``|s_k| > cut``; 1 if
    none), from ``s = v·t (B, K)``."""
    a = s.abs()[:, None, :]  # (B, 1, K)
    return torch.where(a > cuts[..., None], a, 1.0).amin(-1)


def _holding_radius(low: Tensor, changes: Tensor, tau: Tensor, count: Tensor) -> Tensor:
    """``(B,)`` angular radius around ``v`` on which the τ-count stays at ``count``.

    For a tolerance ``τ' ≥ τ`` whose count at ``v`` (``changes (B, J)``) is ``count``, a rotation by less
    than ``asin m − asin τ`` (``m`` the smallest ``|v·t_k| > τ'``, ``low (B, J)``) keeps those links strong
    at ``τ`` with their signs, so the τ-count cannot fall (nor rise above a maximum); the best ``τ'`` is
    taken. 0 where none has the count.
    """
    radius = torch.asin(low.clamp(max=1.0)) - torch.asin(tau.clamp(max=1.0))[:, None]
    ok = changes == count[:, None]
    return torch.where(ok, radius, 0.0).amax(-1).clamp(min=0.0)


def class_name(count: int | Tensor, strategy: str = "initial", names: Mapping[int, str] | None = None) -> str:
    """Human-readable class of a count.

    The table is ``names`` if given, else ``CLASS_NAMES[strategy]`` (if any). A count in the table
    gets its entry; a count above the table's largest key ``m`` gets ``f"{table[m]}+{count - m}"``
    (``"initial"``: 3 → ``"S+1"``); otherwise ``f"M{count}"``.

    Args:
        count: non-negative count (int or 0-d tensor).
        strategy: strategy name whose default table applies.
        names: optional mapping count → name replacing the default table.

    Returns:
        The class name.

    Raises:
        ValueError: negative count.
    """
    c = int(count)
    if c < 0:
        raise ValueError(f"count must be non-negative, got {c}")
    table = dict(names) if names is not None else CLASS_NAMES.get(strategy, {})
    if c in table:
        return table[c]
    if table and c > max(table):
        top = max(table)
        return f"{table[top]}+{c - top}"
    return f"M{c}"


def label_all(
    tangents: Tensor, strategies: Sequence[str] = ("initial", "distal", "max"), **kwargs: Any
) -> dict[str, MorseResult]:
    """Runs :func:`describe` for several strategies.

    Args:
        tangents: ``(B, K, 3)`` unit link tangents.
        strategies: strategy names.
        **kwargs: keyword arguments of :func:`describe` (``tol``, ``n_directions``, …).

    Returns:
        Mapping strategy → :class:`MorseResult`.
    """
    return {s: describe(tangents, s, **kwargs) for s in strategies}


# measured points (persistence-filtered counts) live in their own module; re-exported here
