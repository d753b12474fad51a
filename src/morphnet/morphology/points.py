"""Morse descriptor of measured points: critical points of the height along a noisy, unevenly sampled
centreline that survive a persistence threshold tied to the noise (re-exported as
:func:`morphnet.morphology.describe_points`).

Counting sign changes of ``v·t`` on measured points counts noise: every small wiggle adds a pair of
critical points. Here the heights ``f_k = p_k·v`` of the points are paired by 0-dimensional persistence
(:mod:`morphnet.morphology.persistence`) and an interior extremum is kept only if its persistence — the height
difference to the point it pairs with — exceeds ``factor`` noise scales. The noise scale of a pair of points
``i, j`` is ``s_ij = √((σ_i² + σ_j²)/2)`` (``σ`` for uniform noise): with independent isotropic
``N(0, σ² I₃)`` noise on every point, the height difference of two points along a unit ``v`` has standard
deviation ``√2 σ``, and the default ``factor = 3√2`` keeps a pair when its height difference is more than
three standard deviations of that difference (persistences and margins are reported in units of
``s_ij``, i.e. of ``σ``). The ends of the curve are not critical points.

Kept in its own module (rather than inside :mod:`morphnet.morphology.morse`) because it is a different
algorithm on
different input — points and noise rather than link tangents — that uses the exact labeller only as a
building block (the noise-free ``"max"``), and so that the labeller module stays one job.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import torch
from torch import Tensor

from morphnet.morphology.measurements import chord_lengths, validate_points
from morphnet.morphology.morse import MorseResult, as_direction, describe, distal_direction
from morphnet.morphology.persistence import extrema_persistence, zigzag_count

__all__ = ["FACTOR", "POINT_STRATEGIES", "TOL", "WINDOW", "PointsResult", "describe_points"]

POINT_STRATEGIES = ("initial", "distal", "max")

FACTOR = 3.0 * math.sqrt(2.0)
"""Default threshold on the persistence, in noise scales: three standard deviations of the height difference
of two points with independent ``N(0, σ²)`` noise along ``v``."""
TOL = math.sqrt(2.0)
"""Default ambiguity tolerance (noise scales): one standard deviation of a measured height difference."""
WINDOW = 20.0
"""Default arc length (in noise scales σ) of the end windows over which the base and tip tangents are
fitted; with noise at least ``WINDOW_POINTS`` points and shortened while it is not straight within the noise,
without noise the end segment (so the tangents are then the end segments' directions)."""
WINDOW_POINTS = 5
STRAIGHT = 3.0
"""An end window is straight when no point in it lies more than this many noise scales from its fitted
line (else it is halved, down to the end segment)."""
TILT = 2.0
"""A fitted direction (``"initial"``, ``"distal"``) is uncertain by this many angular standard errors of its
end tangents; a count that changes within it is flagged ambiguous."""
_MAX_HALVINGS = 12  # halvings of an end window (from ``window`` noise scales down to the end segment)
FLOOR = 1e-12
"""Persistences below ``FLOOR`` times the curve's extent are round-off (e.g. the flat tip link of the
``"distal"`` direction) and never kept, whatever the noise."""

_SIN_SLACK = 1e-12  # rounding allowance of the cell test |c·d| > sin ρ of the bound on the raw count
_BLOCK = 1 << 22  # elements of a (cells × K × K) block of the sphere search


@dataclass
class PointsResult:
    """Per-sample persistence-filtered Morse descriptor of measured points.

    Attributes:
        count: ``(B,)`` long, critical points whose persistence exceeds the threshold.
        direction: ``(B, 3)`` unit direction ``v``.
        critical: ``(B, K)`` bool, the points that are kept critical points.
        persistence: ``(B, K)`` height difference (input length unit) of every interior extremum to its
            paired point, 0 elsewhere.
        score: ``(B, K)`` persistence in noise scales (``inf`` without noise), 0 where not an extremum.
        arclength: ``(B, K)`` chord length along the valid points from the first one (NaN where masked).
        smallest_kept: ``(B,)`` smallest score kept (``inf`` if none).
        largest_discarded: ``(B,)`` largest score discarded (0 if none).
        margin: ``(B,)`` in noise scales: the gap between the smallest kept and the largest discarded
            persistence, measured from the threshold, ``min(smallest_kept − factor, factor −
            largest_discarded)``: how far a persistence must move to change the count (``inf`` without noise).
        ambiguous: ``(B,)`` bool, ``margin < tol``.
        upper: ``(B,)`` long, for ``"max"`` a certified upper bound of the maximum over the sphere of the
            filtered count (``count`` is attained at ``direction``, a lower bound); else ``count``.
        exact: ``(B,)`` bool, ``upper == count``.
    """

    count: Tensor
    direction: Tensor
    critical: Tensor
    persistence: Tensor
    score: Tensor
    arclength: Tensor
    smallest_kept: Tensor
    largest_discarded: Tensor
    margin: Tensor
    ambiguous: Tensor
    upper: Tensor
    exact: Tensor

    def critical_arclengths(self) -> Tensor:
        """``(B, M)`` arc lengths of the kept critical points in order, NaN-padded (``M``: largest count)."""
        width = int(self.count.max()) if self.count.numel() else 0
        out = torch.full((self.count.shape[0], width), float("nan"), dtype=self.arclength.dtype)
        rank = self.critical.long().cumsum(1) - 1
        b, k = self.critical.nonzero(as_tuple=True)
        out[b, rank[b, k]] = self.arclength[b, k]
        return out


# ----------------------------------------------------------------------------------------- input


@dataclass
class _Curves:
    """Valid points moved to the front of each row (``order[b, j]``: original index of slot ``j``)."""

    points: Tensor  # (B, K, 3) float64, zero beyond n
    sigma: Tensor  # (B, K) per-point noise std, zero beyond n
    n: Tensor  # (B,) long
    order: Tensor  # (B, K) long
    arclength: Tensor  # (B, K) chord length from the first valid point

    @property
    def valid(self) -> Tensor:
        return torch.arange(self.points.shape[1], device=self.points.device)[None] < self.n[:, None]


def _prepare(points: Any, noise: Any, weights: Any, mask: Any) -> _Curves:
    """Validates the inputs (errors name the field) and compacts the valid points."""
    p, m = validate_points(points, mask)
    b, k = p.shape[:2]
    n = m.sum(1)
    sigma = torch.as_tensor(noise, dtype=torch.float64)
    if sigma.ndim == 0:
        sigma = sigma.expand(b)
    if sigma.shape != (b,) or not bool(torch.isfinite(sigma).all()) or bool((sigma < 0).any()):
        raise ValueError(f"noise must be a finite float >= 0 or a (B,) = ({b},) tensor of them")
    sig = sigma[:, None].expand(b, k)
    if weights is not None:
        w = torch.as_tensor(weights, dtype=torch.float64)
        if w.shape != (b, k):
            raise ValueError(f"weights must have shape {(b, k)}, got {tuple(w.shape)}")
        if bool((m & ~(torch.isfinite(w) & (w > 0))).any()):
            raise ValueError("weights must be finite and positive at every valid point")
        sig = sig / torch.where(m, w, torch.ones_like(w)).sqrt()
    order = torch.argsort((~m).to(torch.int8), dim=1, stable=True)
    valid = torch.arange(k)[None] < n[:, None]
    pc = torch.where(valid[..., None], p.gather(1, order[..., None].expand(-1, -1, 3)), 0.0)
    sc = torch.where(valid, sig.gather(1, order), 0.0)
    s = chord_lengths(pc)
    if bool((s.gather(1, (n - 1)[:, None])[:, 0] == 0).any()):
        i = int((s.gather(1, (n - 1)[:, None])[:, 0] == 0).nonzero()[0, 0])
        raise ValueError(f"points: the valid points of sample {i} all coincide")
    return _Curves(pc, sc, n, order, torch.where(valid, s, float("nan")))


# ------------------------------------------------------------------------------------- directions


def _reversed(c: _Curves, x: Tensor) -> Tensor:
    """``x (B, K, …)`` with each valid prefix reversed."""
    idx = (c.n[:, None] - 1 - torch.arange(x.shape[1])[None]).clamp(min=0)
    return x.gather(1, idx.reshape(*idx.shape, *([1] * (x.ndim - 2))).expand_as(x))


def _end_tangent(p: Tensor, s: Tensor, valid: Tensor, width: Tensor) -> tuple[Tensor, Tensor]:
    """Tangent at the first point of each curve: the principal axis of the points near it.

    The points within arc length ``w = max(width, s_1)`` of the first one are fitted by a
    line (weighted principal axis, total least squares: the arc lengths of noisy points are noisy too),
    weights tapering linearly from 1 at the first point to ½ at ``w``; oriented away from the first point.
    With two points it is the first segment's direction exactly.

    Args:
        p: ``(B, K, 3)`` points; s: ``(B, K)`` arc lengths from the first; valid: ``(B, K)``;
        width: ``(B,)`` window arc lengths.

    Returns:
        ``(B, 3)`` unit tangents, ``(B,)`` the largest distance of a window point from the fitted line and
        ``(B,)`` the angular standard error of the tangent per unit point noise (``√(12/n)/span`` of the
        ``n`` window points: the slope error of a least-squares line).
    """
    lim = torch.maximum(width, s[:, 1])
    inside = valid & (s <= lim[:, None] * (1 + 1e-12))
    w = torch.where(inside, 1.0 - 0.5 * s / lim[:, None], 0.0)
    rel = p - p[:, :1]
    mean = (w[..., None] * rel).sum(1) / w.sum(1, keepdim=True)
    dev = rel - mean[:, None]
    cov = torch.einsum("bk,bki,bkj->bij", w, dev, dev)
    axis = torch.linalg.eigh(cov).eigenvectors[..., -1]
    axis = axis * torch.where((axis * mean).sum(-1, keepdim=True) < 0, -1.0, 1.0)
    axis = torch.where((inside.sum(1) > 2)[:, None], axis, rel[:, 1])
    axis = axis / torch.linalg.vector_norm(axis, dim=-1, keepdim=True)
    off = dev - (dev * axis[:, None]).sum(-1, keepdim=True) * axis[:, None]
    spread = torch.where(inside, torch.linalg.vector_norm(off, dim=-1), 0.0).amax(1)
    n_in = inside.sum(1).clamp(min=2)
    span = torch.where(inside, s, 0.0).amax(1).clamp_min(torch.finfo(s.dtype).tiny)
    return axis, spread, torch.sqrt(12.0 / n_in) / span


def _ends(c: _Curves, window: float) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Base and tip tangents ``(B, 3)`` fitted over end windows (see :func:`_end_window_tangent`; without
    noise the end segments) and their angular standard errors ``(B,)`` (rad, 0 without noise)."""
    s = torch.nan_to_num(c.arclength)
    rs = torch.where(c.valid, s.gather(1, (c.n - 1)[:, None]) - _reversed(c, s), 0.0)  # from the tip
    base, base_err = _end_window_tangent(c, c.points, s, window)
    tip, tip_err = _end_window_tangent(c, _reversed(c, c.points), rs, window)
    return base, -tip, base_err, tip_err


def _end_window_tangent(c: _Curves, p: Tensor, s: Tensor, window: float) -> tuple[Tensor, Tensor]:
    """The end tangent over the widest window that is straight within the noise.

    The window starts at ``window`` mean noise scales of arc length (at least ``WINDOW_POINTS`` points) and
    is halved, down to the end segment, while some point lies more than ``STRAIGHT`` noise scales from the
    fitted line: on sparse points of a bent end (a PRB chain's link points) a long window's chord would
    tilt the tangent by about half its turning, far more than the noise does to a short one. Returns the
    ``(B, 3)`` tangents and their ``(B,)`` angular standard errors.
    """
    sigma = (c.sigma * c.valid).sum(1) / c.n  # (B,) mean noise scale
    noisy = sigma > 0
    m = (torch.minimum(c.n, torch.tensor(WINDOW_POINTS)) - 1)[:, None]
    width = torch.where(noisy, torch.maximum(window * sigma, s.gather(1, m)[:, 0]), 0.0)
    tangent, spread, error = _end_tangent(p, s, c.valid, width)
    settled = ~noisy | (spread <= STRAIGHT * sigma)
    for _ in range(_MAX_HALVINGS):
        if bool(settled.all()):
            break
        width = torch.where(settled, width, 0.5 * width)
        trial, spread, trial_error = _end_tangent(p, s, c.valid, width)
        tangent = torch.where(settled[:, None], tangent, trial)
        error = torch.where(settled, error, trial_error)
        settled = settled | (spread <= STRAIGHT * sigma) | (width <= s[:, 1])
    return tangent, torch.where(noisy, error * sigma, 0.0)


def _segments(c: _Curves) -> Tensor:
    """Unit segment directions ``(B, K - 1, 3)``; a zero-length or padding segment takes the previous one's
    direction (the first non-zero one at the start), which adds no sign change."""
    d = c.points[:, 1:] - c.points[:, :-1]
    size = torch.linalg.vector_norm(d, dim=-1)
    idx = torch.arange(d.shape[1])[None]
    ok = (size > 0) & (idx < (c.n - 1)[:, None])
    first = torch.where(ok, idx, d.shape[1]).amin(1, keepdim=True)
    last_ok = torch.where(ok, idx, -1).cummax(1).values
    src = torch.where(last_ok >= 0, last_ok, first)
    unit = d / size.clamp_min(torch.finfo(d.dtype).tiny)[..., None]
    return unit.gather(1, src[..., None].expand(-1, -1, 3))


# ---------------------------------------------------------------------------------- filtered counts


@dataclass
class _Eval:
    count: Tensor
    kept: Tensor  # (M, K)
    persistence: Tensor  # (M, K)
    score: Tensor  # (M, K)
    smallest_kept: Tensor
    largest_discarded: Tensor
    margin: Tensor
    low: Tensor | None  # (M,) extrema with persistence > the lowered threshold (the max search's bound)


def _evaluate(
    p: Tensor, sigma: Tensor, n: Tensor, v: Tensor, factor: float, lowered: Tensor | None = None
) -> _Eval:
    """Filtered count along ``v`` of curves ``p (M, K, 3)`` (valid prefixes ``n``, point noise ``sigma``).

    ``lowered (M,)``: also count the extrema whose persistence exceeds it (``low``).
    """
    f = p[..., 0] * v[:, None, 0] + p[..., 1] * v[:, None, 1] + p[..., 2] * v[:, None, 2]
    ex = extrema_persistence(f, n)
    extent = (p - p[:, :1]).norm(dim=-1).amax(1, keepdim=True)
    is_ext = ex.kind != 0
    partner = sigma.gather(1, ex.partner.clamp(min=0))
    scale = torch.sqrt(0.5 * (sigma * sigma + partner * partner))
    pers = ex.persistence
    kept = is_ext & (pers > torch.maximum(factor * scale, FLOOR * extent))
    score = torch.where(scale > 0, pers / scale.clamp_min(torch.finfo(p.dtype).tiny), math.inf)
    score = torch.where(is_ext & ((scale > 0) | (pers > FLOOR * extent)), score, 0.0)
    smallest = torch.where(kept, score, math.inf).amin(1)
    largest = torch.where(is_ext & ~kept, score, 0.0).amax(1)
    margin = torch.minimum(smallest - factor, factor - largest)
    margin = torch.where(sigma[:, 0] > 0, margin, math.inf)
    low = None if lowered is None else (is_ext & (pers > lowered[:, None])).sum(1)
    return _Eval(kept.sum(1), kept, pers, score, smallest, largest, margin, low)


def _initial_direction(c: _Curves, base: Tensor, tip: Tensor) -> Tensor:
    """``v`` = the fitted base tangent."""
    return base


def _distal_direction(c: _Curves, base: Tensor, tip: Tensor) -> Tensor:
    """``v ⟂`` the fitted tip tangent (the rule of :func:`morphnet.morphology.morse.distal_direction` on the
    segments with the fitted end tangents in place of the end segments)."""
    k = c.points.shape[1]
    links = _segments(c).clone()
    links[:, 0] = base
    from_tip = torch.arange(k - 1)[None, :, None] >= (c.n - 2)[:, None, None]
    return distal_direction(torch.where(from_tip, tip[:, None], links))


def _tilt_changes(
    c: _Curves,
    fitted: Any,
    ends: tuple[Tensor, Tensor],
    errors: tuple[Tensor, Tensor],
    count: Tensor,
    factor: float,
) -> Tensor:
    """``(B,)`` True where the filtered count along ``fitted(c, base, tip)`` changes when one end tangent
    tilts by ``TILT`` of its angular standard error toward any of four perpendicular directions.

    For ``"distal"`` the last interior point is left out of the tilted counts: its heights are flat by
    construction along the fitted direction, and a tilted tip tangent would only make it an extremum of
    its own making.
    """
    changed = torch.zeros_like(count, dtype=torch.bool)
    last = torch.arange(c.points.shape[1])[None] == (c.n - 2)[:, None]
    skip = last if fitted is _distal_direction else torch.zeros_like(last)
    for end in range(2):
        t, tilt = ends[end], TILT * errors[end]
        if not bool((tilt > 0).any()):
            continue
        helper = torch.where(
            t[:, :1].abs() < 0.9, t.new_tensor([1.0, 0.0, 0.0]), t.new_tensor([0.0, 1.0, 0.0])
        )
        e1 = _unit(torch.linalg.cross(t, helper))
        e2 = torch.linalg.cross(t, e1)
        for e in (e1, -e1, e2, -e2):
            tilted = list(ends)
            tilted[end] = _unit(torch.cos(tilt)[:, None] * t + torch.sin(tilt)[:, None] * e)
            ev = _evaluate(c.points, c.sigma, c.n, fitted(c, *tilted), factor)
            changed |= ((ev.kept & ~skip).sum(1) != count) & (tilt > 0)
    return changed


# ----------------------------------------------------------------------------- maximum over sphere


_PHI = (1.0 + math.sqrt(5.0)) / 2.0
_ICO_VERTICES = (
    (-1, _PHI, 0), (1, _PHI, 0), (-1, -_PHI, 0), (1, -_PHI, 0),
    (0, -1, _PHI), (0, 1, _PHI), (0, -1, -_PHI), (0, 1, -_PHI),
    (_PHI, 0, -1), (_PHI, 0, 1), (-_PHI, 0, -1), (-_PHI, 0, 1),
)  # fmt: skip
_ICO_FACES = (
    (0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11),
    (1, 5, 9), (5, 11, 4), (11, 10, 2), (10, 7, 6), (7, 1, 8),
    (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8), (3, 8, 9),
    (4, 9, 5), (2, 4, 11), (6, 2, 10), (8, 6, 7), (9, 8, 1),
)  # fmt: skip


def _unit(x: Tensor) -> Tensor:
    return x / torch.linalg.vector_norm(x, dim=-1, keepdim=True)


def _subdivide(cells: Tensor) -> Tensor:
    """Spherical triangles ``(M, 3, 3)`` (vertex rows) → their four children ``(4M, 3, 3)``."""
    a, b, c = cells[:, 0], cells[:, 1], cells[:, 2]
    ab, bc, ca = _unit(a + b), _unit(b + c), _unit(c + a)
    kids = torch.stack(
        [torch.stack(t, 1) for t in ((a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca))], 1
    )  # (M, 4, 3, 3)
    return kids.reshape(-1, 3, 3)


@lru_cache(maxsize=4)
def icosphere(level: int) -> Tensor:
    """The ``20·4^level`` spherical triangles ``(F, 3, 3)`` of a subdivided icosahedron (a tiling)."""
    v = _unit(torch.tensor(_ICO_VERTICES, dtype=torch.float64))
    cells = v[torch.tensor(_ICO_FACES)]
    for _ in range(level):
        cells = _subdivide(cells)
    return cells


def _first_per_group(group: Tensor, hit: Tensor, n_groups: int) -> Tensor:
    """Index of the first entry with ``hit`` of every group (−1 if none)."""
    idx = torch.arange(group.shape[0])
    big = group.shape[0]
    first = torch.full((n_groups,), big, dtype=torch.long).scatter_reduce(
        0, group, torch.where(hit, idx, big), "amin"
    )
    return torch.where(first < big, first, -1)


def _cell_bounds(c: _Curves, seg: Tensor, tau_min: Tensor, owner: Tensor, w: Tensor, rho: Tensor) -> Tensor:
    """Upper bounds ``(M,)`` of the filtered count over the caps ``(w, ρ)`` (see :func:`_max_search`)."""
    k = c.points.shape[1]
    out = torch.empty(owner.shape[0], dtype=torch.long)
    rows = max(1, _BLOCK // max(k * k, 1))
    for r0 in range(0, owner.shape[0], rows):  # blocks of bounded memory
        o, wc, rc = owner[r0 : r0 + rows], w[r0 : r0 + rows], rho[r0 : r0 + rows]
        p = c.points[o]
        f = p[..., 0] * wc[:, None, 0] + p[..., 1] * wc[:, None, 1] + p[..., 2] * wc[:, None, 2]
        chord = 2.0 * torch.sin(rc / 2)
        chain = zigzag_count(f, c.n[o], tau_min[o], chord, p)
        sd = (seg[o] * wc[:, None]).sum(-1)
        fixed = sd.abs() > torch.sin(rc)[:, None] + _SIN_SLACK
        same = fixed[:, :-1] & fixed[:, 1:] & ((sd[:, :-1] > 0) == (sd[:, 1:] > 0))
        interior = torch.arange(1, k - 1)[None] <= (c.n[o] - 2)[:, None]
        out[r0 : r0 + rows] = torch.minimum(chain, (~same & interior).sum(1))
    return out


def _max_search(
    c: _Curves, factor: float, start_level: int, max_level: int, max_cells: int
) -> tuple[Tensor, Tensor]:
    """Branch and bound over spherical triangles for the maximum of the filtered count.

    Every cell is covered by the cap of radius ``ρ`` about its centre ``w``; for ``u`` in it
    ``|u − w| ≤ ε = 2 sin(ρ/2)``. Lower bound: the filtered count at ``w``. Upper bounds of the count at
    every ``u`` of the cell: (1) zigzag — a kept extremum at ``u`` needs persistence above
    ``τ_min = factor·min σ``, so the count at ``u`` is at most the longest alternating chain of ``u``-height
    steps above ``τ_min`` (:func:`~morphnet.morphology.persistence.zigzag_count`), and a step ``p_j − p_i``
    above ``τ_min`` along ``u`` is above ``τ_min − ε |p_j − p_i|`` along ``w``: the chain of ``w`` with those
    thresholds bounds it; (2) raw — a point is an extremum only if its two segments can have opposite
    signs of ``u·d`` in the cap (not both ``|w·d| > sin ρ`` with equal signs). Cells whose bound does not
    exceed the best count found are discarded, the rest split into four, down to ``max_level`` (at most
    ``max_cells`` per curve and level, those with the largest bounds; cells left over keep their bound).

    Returns:
        ``(B, 3)`` best directions (largest count, then largest margin, among the cell centres) and
        ``(B,)`` certified upper bounds of the maximum.
    """
    b = c.points.shape[0]
    valid = c.valid
    tau_min = factor * torch.where(valid, c.sigma, math.inf).amin(1)
    seg = _segments(c)
    cells = icosphere(start_level).repeat(b, 1, 1)
    owner = torch.arange(b).repeat_interleave(icosphere(start_level).shape[0])
    best_key = torch.full((b,), -math.inf, dtype=torch.float64)
    best_dir = torch.zeros(b, 3, dtype=torch.float64)
    best_count = torch.full((b,), -1, dtype=torch.long)
    unresolved = torch.full((b,), -1, dtype=torch.long)
    for level in range(start_level, max_level + 1):
        if cells.shape[0] == 0:
            break
        w = _unit(cells.sum(1))
        rho = torch.arccos((cells * w[:, None]).sum(-1).clamp(-1.0, 1.0)).amax(1)
        ev = _evaluate(c.points[owner], c.sigma[owner], c.n[owner], w, factor)
        key = ev.count.double() * 1e4 + ev.margin.clamp(-1e3, 1e3)
        top = torch.full((b,), -math.inf, dtype=torch.float64).scatter_reduce(0, owner, key, "amax")
        pick = _first_per_group(owner, key == top[owner], b)
        better = (pick >= 0) & (top > best_key)
        safe = pick.clamp(min=0)
        best_key = torch.where(better, top, best_key)
        best_dir = torch.where(better[:, None], w[safe], best_dir)
        best_count = torch.where(better, ev.count[safe], best_count)
        bound = _cell_bounds(c, seg, tau_min, owner, w, rho)
        live = bound > best_count[owner]
        if level == max_level:
            unresolved = unresolved.scatter_reduce(0, owner[live], bound[live], "amax")
            break
        idx = live.nonzero()[:, 0]
        order = torch.argsort(owner[idx] * (int(bound.max()) + 1) - bound[idx], stable=True)
        idx = idx[order]
        grp = owner[idx]
        rank = torch.arange(idx.shape[0]) - torch.searchsorted(grp, grp)
        drop = idx[rank >= max_cells]
        unresolved = unresolved.scatter_reduce(0, owner[drop], bound[drop], "amax")
        keep = idx[rank < max_cells]
        cells = _subdivide(cells[keep])
        owner = owner[keep].repeat_interleave(4)
    return best_dir, torch.maximum(best_count, unresolved)


# ------------------------------------------------------------------------------------------ public


def describe_points(
    points: Tensor | Any,
    direction: str | Any = "initial",
    *,
    noise: float | Tensor,
    weights: Tensor | None = None,
    mask: Tensor | None = None,
    factor: float = FACTOR,
    tol: float = TOL,
    window: float = WINDOW,
    start_level: int = 2,
    max_level: int = 7,
    max_cells: int = 1024,
) -> PointsResult:
    """Persistence-filtered Morse descriptor of measured centreline points.

    Strategies (the measured-point counterparts of :func:`morphnet.morphology.morse.describe`):
        ``"initial"``: ``v`` = the base tangent, fitted over the first ``window`` noise scales of arc length
        (the first segment's direction without noise).
        ``"distal"``: ``v ⟂`` the tip tangent (fitted likewise at the last points) in the plane of the base
        and tip tangents (fallbacks as :func:`morphnet.morphology.morse.describe`); the heights are then flat
        at the tip, so no critical point survives in the last segment.
        ``"max"``: the maximum over the sphere of the filtered count. Without noise it is the robust
        maximum of :func:`morphnet.morphology.morse.describe` on the segment directions (its count — the
        τ-count, sign changes between segments with ``|v·d_k| > τ`` — critical points and ambiguity).
        With noise it is **bounded**: a branch and bound over an icosahedral grid of cells (see
        :func:`_max_search`) returns the best count found at a cell centre — attained at ``direction``, a
        lower bound of the maximum — and a certified upper bound ``upper``; ``exact`` tells where they meet.
        a vector ``(3,)`` or ``(B, 3)``: that direction.

    On the link end points of a noise-free PRB chain (``Equilibrium.positions``, ``noise=0``) the count
    equals ``describe(tangents, strategy).count`` (up to the round-off cases that ``describe`` flags
    ambiguous).

    Args:
        points: ``(B, K, 3)`` points ordered from proximal to distal (uneven spacing allowed).
        direction: strategy name or fixed direction.
        noise: standard deviation σ of the isotropic point noise (length unit of ``points``), a float or
            ``(B,)``; 0 for exact points.
        weights: optional ``(B, K)`` positive relative weights: point ``k`` has noise ``σ/√w_k``.
        mask: optional ``(B, K)`` bool, False for points to ignore (they may hold NaN); at least two valid
            points per curve.
        factor: persistence threshold in noise scales (default ``3√2``, see the module docstring).
        tol: ambiguity tolerance on the margin, in noise scales.
        window: arc length of the end windows of the tangent fits, in noise scales.
        start_level, max_level, max_cells: ``"max"`` search: first and last icosahedral subdivision
            level and the cell budget per curve and level.

    Returns:
        :class:`PointsResult`.

    Raises:
        ValueError: bad shapes, non-finite valid points, bad noise, weights or mask (naming the field).
    """
    if (
        not (math.isfinite(factor) and factor > 0)
        or not (tol >= 0)
        or not (math.isfinite(window) and window >= 0)
    ):
        raise ValueError(f"need factor > 0, tol >= 0 and window >= 0, got {factor}, {tol}, {window}")
    c = _prepare(points, noise, weights, mask)
    b = c.points.shape[0]
    base, tip, base_err, tip_err = _ends(c, window)
    upper: Tensor | None = None
    robust: tuple[Tensor, MorseResult] | None = None
    if not isinstance(direction, str):
        v = as_direction(direction, c.points, "direction").expand(b, 3)
    elif direction in ("initial", "distal"):
        fitted = _initial_direction if direction == "initial" else _distal_direction
        v = fitted(c, base, tip)
    elif direction == "max":
        v = torch.empty(b, 3, dtype=torch.float64)
        upper = torch.empty(b, dtype=torch.long)
        exact = c.sigma[:, 0] == 0
        if bool(exact.any()):
            i = exact.nonzero()[:, 0]
            robust = (i, describe(_segments(c)[i], "max"))
            v[i] = robust[1].direction
        noisy = (~exact).nonzero()[:, 0]
        if noisy.numel():
            sub = _Curves(c.points[noisy], c.sigma[noisy], c.n[noisy], c.order[noisy], c.arclength[noisy])
            v[noisy], upper[noisy] = _max_search(sub, factor, start_level, max_level, max_cells)
    else:
        raise ValueError(
            f"unknown direction strategy {direction!r}; expected one of {POINT_STRATEGIES} or a 3-vector"
        )
    ev = _evaluate(c.points, c.sigma, c.n, v, factor)
    ambiguous = ev.margin < tol
    if direction in ("initial", "distal"):  # the count must hold as the fitted end tangents tilt
        ambiguous |= _tilt_changes(c, fitted, (base, tip), (base_err, tip_err), ev.count, factor)
    if robust is not None:  # noise-free "max": the robust label of the segment directions, as describe's
        i, r = robust
        ev.count[i] = r.count
        kept = torch.zeros_like(ev.kept[i])
        kept[:, 1:-1] = r.critical
        ev.kept[i] = kept
        ambiguous[i] |= r.ambiguous
    if upper is None:
        upper = ev.count
    else:
        upper = torch.where(c.sigma[:, 0] == 0, ev.count, torch.maximum(upper, ev.count))
    valid = c.valid

    def back(x: Tensor, fill: float | bool) -> Tensor:
        """Compacted ``(B, K)`` values to the original point order (``fill`` at masked points)."""
        x = torch.where(valid, x, torch.as_tensor(fill, dtype=x.dtype))
        return torch.empty_like(x).scatter_(1, c.order, x)

    return PointsResult(
        count=ev.count,
        direction=v,
        critical=back(ev.kept, False),
        persistence=back(ev.persistence, 0.0),
        score=back(ev.score, 0.0),
        arclength=back(c.arclength, float("nan")),
        smallest_kept=ev.smallest_kept,
        largest_discarded=ev.largest_discarded,
        margin=ev.margin,
        ambiguous=ambiguous,
        upper=upper,
        exact=upper == ev.count,
    )
