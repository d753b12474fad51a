"""0-dimensional persistence of sequences (morphnet.morphology.persistence) against its definition by brute
force: the
number of extrema with persistence above τ is the fewest critical points of any sequence within τ/2."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from morphnet.morphology.persistence import extrema_persistence, zigzag_count

DT = torch.float64


def fewest_critical_points(f: np.ndarray, eps: float, h: float) -> int:
    """Brute force: the fewest sign changes of the non-zero differences of a sequence ``g`` on the grid
    ``hℤ`` with ``|g_k − f_k| ≤ eps`` (dynamic programme over (point, value, last direction))."""
    grids = [np.arange(math.ceil((x - eps) / h), math.floor((x + eps) / h) + 1) * h for x in f]
    big = 10**9
    cost = {d: np.full(len(grids[0]), big) for d in ("none", "up", "down")}
    cost["none"][:] = 0
    for k in range(1, len(f)):
        y0, y1 = grids[k - 1][:, None], grids[k][None, :]
        up, down = y1 > y0 + 1e-12, y1 < y0 - 1e-12
        flat = ~(up | down)
        c0, cu, cd = cost["none"][:, None], cost["up"][:, None], cost["down"][:, None]
        rise = np.where(up, np.minimum(c0, np.minimum(cu, cd + 1)), big)
        fall = np.where(down, np.minimum(c0, np.minimum(cd, cu + 1)), big)
        cost = {
            "none": np.where(flat, c0, big).min(0),
            "up": np.minimum(rise, np.where(flat, cu, big)).min(0),
            "down": np.minimum(fall, np.where(flat, cd, big)).min(0),
        }
    return int(min(c.min() for c in cost.values()))


def certified(f: np.ndarray, tau: float, h: float) -> int | None:
    """The fewest critical points within ``tau/2`` where the grid brute force certifies it: the grid answer
    at ``ε`` is an upper bound of the exact one and the answer at ``ε + h`` a lower bound (rounding an exact
    solution to the grid moves it by at most ``h/2`` and keeps its monotone runs)."""
    hi = fewest_critical_points(f, tau / 2, h)
    lo = fewest_critical_points(f, tau / 2 + h, h)
    return hi if hi == lo else None


def test_count_is_the_fewest_critical_points_of_nearby_sequences() -> None:
    rng = np.random.default_rng(0)
    checked = 0
    for trial in range(150):
        k = int(rng.integers(3, 9))
        f = np.cumsum(rng.normal(size=k)) if trial % 2 else rng.normal(size=k)
        tau = float(rng.uniform(0.05, 2.0))
        want = certified(f, tau, 0.005)
        if want is None:
            continue
        checked += 1
        ex = extrema_persistence(torch.tensor(f)[None])
        assert int((ex.persistence[0] > tau).sum()) == want, (f, tau)
        assert int(zigzag_count(torch.tensor(f)[None], torch.tensor([k]), torch.tensor([tau]))[0]) == want
    assert checked > 120


def test_ties_and_flat_runs() -> None:
    rng = np.random.default_rng(1)
    for _ in range(100):
        k = int(rng.integers(3, 9))
        f = rng.integers(0, 4, size=k).astype(float)
        tau = float(rng.choice([0.5, 1.5, 2.5]))
        want = certified(f, tau, 0.01)
        assert want is not None  # integer data: far from the grid's resolution
        ex = extrema_persistence(torch.tensor(f)[None])
        assert int((ex.persistence[0] > tau).sum()) == want, (f, tau)
    # a plateau holds one maximum, not two (ties go by index)
    ex = extrema_persistence(torch.tensor([[0.0, 1.0, 1.0, 1.0, 0.0]], dtype=DT))
    assert ex.kind.abs().sum() == 1 and float(ex.persistence.max()) == 1.0


def test_pairs_of_a_known_sequence() -> None:
    f = torch.tensor([[0.0, 10.0, 1.0, 3.0, 2.0, 20.0]], dtype=DT)
    ex = extrema_persistence(f)
    assert ex.kind[0].tolist() == [0, 1, -1, 1, -1, 0]
    assert ex.persistence[0].tolist() == [0.0, 9.0, 9.0, 1.0, 1.0, 0.0]
    assert ex.partner[0].tolist() == [-1, 2, 1, 4, 3, -1]
    # a dip next to the end of a decreasing sequence pairs with that end, whatever the filtration
    for g in (torch.tensor([[5.0, 3.0, 1.0, 0.0, 0.2]], dtype=DT), torch.tensor([[0.2, 0.0, 1.0, 3.0, 5.0]])):
        ex = extrema_persistence(g.to(DT))
        assert float(ex.persistence.max()) == pytest.approx(0.2)


def test_symmetries_batch_and_padding() -> None:
    g = torch.Generator().manual_seed(2)
    f = torch.randn(64, 15, dtype=DT, generator=g).cumsum(1)
    n = torch.randint(2, 16, (64,), generator=g)
    ex = extrema_persistence(f, n)
    neg = extrema_persistence(-f, n)
    assert torch.equal(neg.kind, -ex.kind) and torch.allclose(neg.persistence, ex.persistence)
    shifted = extrema_persistence(3.0 * f + 7.0, n)
    assert torch.allclose(shifted.persistence, 3.0 * ex.persistence)
    for i in range(64):
        k = int(n[i])
        alone = extrema_persistence(f[i : i + 1, :k])
        assert torch.equal(alone.persistence[0], ex.persistence[i, :k])
        flipped = extrema_persistence(f[i : i + 1, :k].flip(1))
        assert torch.equal(flipped.persistence[0].flip(0), ex.persistence[i, :k])
        assert not ex.kind[i, k:].any()


def test_stability_bound() -> None:
    """‖f − g‖∞ ≤ δ, τ ≥ 2δ: the count of g at τ is at most the count of f at τ − 2δ."""
    g = torch.Generator().manual_seed(3)
    f = torch.randn(2000, 12, dtype=DT, generator=g).cumsum(1)
    delta = 0.2 * torch.rand(2000, 1, dtype=DT, generator=g)
    other = f + delta * (2 * torch.rand(f.shape, dtype=DT, generator=g) - 1)
    tau = 2 * delta + torch.rand(2000, 1, dtype=DT, generator=g)
    c_other = (extrema_persistence(other).persistence > tau).sum(1)
    c_f = (extrema_persistence(f).persistence > tau - 2 * delta).sum(1)
    assert bool((c_other <= c_f).all())
