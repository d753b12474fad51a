"""0-dimensional persistence of the interior extrema of sequences (a height sampled along an open curve).

For a sequence ``f_0 … f_{n-1}`` (the height ``p_k·v`` of measured points along a curve), every interior
local maximum ``m`` is paired as in sublevel-set persistence (the elder rule, union–find): going down from
``f_m`` the sublevel set ``{f < f_m}`` has a component on each side of ``m`` (cut off by the first point
higher than ``m``, or by the end of the curve), ``m`` merges them, and the younger one — the side whose
lowest point is higher — dies there:

    pers(m) = f_m − max(min f over the left component, min f over the right component).

Every interior local minimum ``a`` is paired the same way in the superlevel sets (sublevel sets of ``−f``):
``pers(a) = min(max f left, max f right) − f_a``. The ends are not critical points, but they do bound
the components, so a wiggle next to an end pairs with that end. Pairs are symmetric in ``f ↦ −f`` and in
the direction of the curve.

Why both filtrations: the plain sublevel pairing keeps the global minimum as an essential class, so a small
dip next to the end of a decreasing curve would survive any threshold. With the pairing above, the number
of extrema whose persistence exceeds ``τ`` equals the fewest interior critical points (sign changes of the
non-zero differences) of any sequence ``g`` with ``max_k |g_k − f_k| ≤ τ/2`` (tested against that
definition by brute force), and it is stable: if ``‖f − g‖∞ ≤ δ`` and ``τ ≥ 2δ``, the count of ``g`` at
``τ`` is at most the count of ``f`` at ``τ − 2δ`` (each of the two pairings is an ordinary 0-dimensional
persistence diagram, to which the bottleneck stability theorem applies).

Equivalently (the dual, "zigzag" form used by :func:`zigzag_count`): that count is one less than the
most steps of a chain of points ``j_0 < j_1 < …`` whose height differences alternate in sign and all exceed
``τ`` in magnitude (a ``g`` within ``τ/2`` must turn between any two such steps, and the greedy zigzag
attains it).

Ties are broken by index (simulation of simplicity on the ranks), so flat runs hold no spurious extrema.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

__all__ = ["Extrema", "extrema_persistence", "zigzag_count"]

_BLOCK = 1 << 22  # bound on (sequences × K × K) per block (one row of K per extremum)


@dataclass
class Extrema:
    """Interior extrema of a batch of sequences and their persistence.

    Attributes:
        kind: ``(B, K)`` int8: ``+1`` interior local maximum, ``-1`` interior local minimum, 0 otherwise.
        persistence: ``(B, K)`` height difference to the paired point (0 where ``kind == 0``).
        partner: ``(B, K)`` long index of the paired point (−1 where ``kind == 0``).
    """

    kind: Tensor
    persistence: Tensor
    partner: Tensor


def _ranks(f: Tensor, n: Tensor) -> Tensor:
    """Rank of every entry among the valid ones (ties: lower index first); padding ranks last."""
    k = f.shape[1]
    idx = torch.arange(k, device=f.device)
    keyed = torch.where(idx[None] < n[:, None], f, torch.full_like(f, float("inf")))
    order = torch.sort(keyed, dim=1, stable=True).indices
    rank = torch.empty_like(order)
    rank.scatter_(1, order, idx.expand_as(order).contiguous())
    return rank


def _pair_maxima(f: Tensor, rank: Tensor, n: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Sublevel pairing of every interior local maximum of ``f (b, K)`` (valid prefix of length ``n``)."""
    k = f.shape[1]
    idx = torch.arange(k, device=f.device)
    inner = (idx[None] >= 1) & (idx[None] <= n[:, None] - 2)
    left = torch.cat([rank[:, :1], rank[:, :-1]], 1)
    right = torch.cat([rank[:, 1:], rank[:, -1:]], 1)
    is_max = inner & (rank > left) & (rank > right)
    row, m = is_max.nonzero(as_tuple=True)  # one row per maximum
    m = m[:, None]
    j = idx[None]
    valid = j < n[row, None]
    r = rank[row]
    higher = (r > r.gather(1, m)) & valid  # (E, K): point j ranks above the maximum
    lo = torch.where(higher & (j < m), j, -1).amax(1, keepdim=True)  # nearest higher point on the left
    hi = torch.where(higher & (j > m), j, n[row, None]).amin(1, keepdim=True)
    fr = f[row]
    min_left, arg_left = torch.where((j > lo) & (j < m), fr, math.inf).min(1)
    min_right, arg_right = torch.where((j > m) & (j < hi), fr, math.inf).min(1)
    take_left = min_left > min_right
    pers = torch.zeros_like(f)
    partner = torch.full_like(rank, -1)
    pers[row, m[:, 0]] = fr.gather(1, m)[:, 0] - torch.where(take_left, min_left, min_right)
    partner[row, m[:, 0]] = torch.where(take_left, arg_left, arg_right)
    return is_max, pers, partner


def extrema_persistence(f: Tensor, n_valid: Tensor | None = None) -> Extrema:
    """Pairs every interior extremum of every sequence.

    Args:
        f: ``(B, K)`` heights, valid in the prefix ``[0, n_valid)`` of each row.
        n_valid: ``(B,)`` long lengths of the valid prefixes (default: all ``K``).

    Returns:
        :class:`Extrema`. Cost O(B·K²) in blocks of bounded memory.
    """
    b, k = f.shape
    n = torch.full((b,), k, dtype=torch.long, device=f.device) if n_valid is None else n_valid
    kind = torch.zeros(b, k, dtype=torch.int8, device=f.device)
    pers = torch.zeros_like(f)
    partner = torch.full((b, k), -1, dtype=torch.long, device=f.device)
    rows = max(1, _BLOCK // max(k * k, 1))
    for r0 in range(0, b, rows):
        sl = slice(r0, r0 + rows)
        fs, ns = f[sl], n[sl]
        rank = _ranks(fs, ns)
        is_max, p_max, q_max = _pair_maxima(fs, rank, ns)
        # minima of f are the maxima of −f, whose tie order is the reverse rank
        is_min, p_min, q_min = _pair_maxima(
            -fs, torch.where(rank < ns[:, None], ns[:, None] - 1 - rank, rank), ns
        )
        kind[sl] = is_max.to(torch.int8) - is_min.to(torch.int8)
        pers[sl] = p_max + p_min
        partner[sl] = torch.where(is_max, q_max, q_min)
    return Extrema(kind=kind, persistence=pers, partner=partner)


def zigzag_count(
    f: Tensor, n_valid: Tensor, threshold: Tensor, slope: Tensor | None = None, points: Tensor | None = None
) -> Tensor:
    """One less than the most steps of an alternating chain with every step above its threshold.

    A chain ``j_0 < j_1 < … < j_s`` of valid points whose differences ``f_{j_{r+1}} − f_{j_r}`` alternate
    in sign, each with ``|difference| > threshold − slope·|p_{j_{r+1}} − p_{j_r}|``; the result is
    ``max(s − 1, 0)``. Without ``slope`` (a constant threshold ``τ``) this is the number of extrema of
    persistence ``> τ`` (module docstring); thresholds falling with the distance between the points give
    the bounds of the sphere search in :mod:`morphnet.morphology.points`. Dynamic programme over the points,
    O(K²) per sequence.

    Args:
        f: ``(B, K)`` heights, valid in the prefix ``[0, n_valid)``.
        n_valid: ``(B,)`` long.
        threshold: ``(B,)``.
        slope: optional ``(B,)`` decrease of the threshold per unit distance between two points.
        points: ``(B, K, 3)`` the points (with ``slope``).

    Returns:
        ``(B,)`` long counts.
    """
    b, k = f.shape
    up = torch.zeros(b, k, dtype=torch.long, device=f.device)  # longest chain ending at j with a rise
    down = torch.zeros_like(up)
    for j in range(1, k):
        d = f[:, j : j + 1] - f[:, :j]
        t = threshold[:, None]
        if slope is not None and points is not None:
            t = t - slope[:, None] * torch.linalg.vector_norm(points[:, j : j + 1] - points[:, :j], dim=-1)
        ok = (j < n_valid)[:, None]
        up[:, j] = torch.where(ok & (d > t), down[:, :j] + 1, 0).amax(1)
        down[:, j] = torch.where(ok & (-d > t), up[:, :j] + 1, 0).amax(1)
    steps = torch.maximum(up.amax(1), down.amax(1))
    return (steps - 1).clamp(min=0)
