"""Sensed centrelines: points along a robot's centreline, synthetic measurements of known shapes, and the
fixed-size point features a surrogate reads.

A measurement is ``(B, K, 3)`` points ordered from proximal to distal (fluoroscopy, stereo cameras, an EM
tracker, fibre Bragg gratings), with noise, uneven spacing and possibly only the distal part. The
synthetic measurements of the tests and benchmarks sample a known centreline (the PRB polyline through
:attr:`morphnet.physics.equilibrium.Equilibrium.positions`) at uneven arc lengths and add isotropic Gaussian
noise ``N(0, σ² I₃)`` to every point.

Measured points are read from files by meaning (:func:`read_points`: CSV columns by header name) and checked
for plausibility against the robot (:func:`reach_warnings`: points beyond its reach from the base point to
other units, another frame or another column order).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from morphnet.data.tables import check_values, read_csv, read_h5, read_npy, split_groups
from morphnet.util.options import from_mapping

__all__ = [
    "AXES",
    "Measurement",
    "PointInputs",
    "chord_lengths",
    "point_features",
    "reach_warnings",
    "read_points",
    "resample",
    "sample_centreline",
    "synthetic",
    "validate_points",
]

AXES = ("x", "y", "z")
"""Coordinate columns of measured points (CSV header names, the last axis of an array)."""


@dataclass
class Measurement:
    """Synthetic measured points of known centrelines.

    Attributes:
        points: ``(B, K, 3)`` noisy points, proximal to distal.
        arclength: ``(B, K)`` true arc length of each point along the centreline.
        clean: ``(B, K, 3)`` the points before the noise.
    """

    points: Tensor
    arclength: Tensor
    clean: Tensor


def validate_points(points: Any, mask: Any = None) -> tuple[Tensor, Tensor]:
    """Measured points as ``(B, K, 3)`` float64 and the mask of the valid ones ``(B, K)`` bool.

    Raises:
        ValueError: a bad shape, a bad mask, a non-finite valid point or a curve with fewer than two valid
            points (naming the field, the sample and the point).
    """
    p = torch.as_tensor(points)
    if p.ndim != 3 or p.shape[-1] != 3 or p.shape[1] < 1:
        raise ValueError(f"points must have shape (B, K, 3), got {tuple(p.shape)}")
    p = p.to(torch.float64)
    b, k = p.shape[:2]
    m = torch.ones(b, k, dtype=torch.bool) if mask is None else torch.as_tensor(mask)
    if m.shape != (b, k) or m.dtype != torch.bool:
        raise ValueError(f"mask must be a bool tensor of shape {(b, k)}, got {m.dtype} {tuple(m.shape)}")
    bad = m & ~torch.isfinite(p).all(-1)
    if bool(bad.any()):
        i, j = (int(x) for x in bad.nonzero()[0])
        raise ValueError(f"points: non-finite value at sample {i}, point {j} (mask it out with mask=)")
    n = m.sum(1)
    if bool((n < 2).any()):
        i = int((n < 2).nonzero()[0, 0])
        raise ValueError(f"mask: sample {i} has {int(n[i])} valid point(s), need at least 2")
    return p, m


def chord_lengths(points: Tensor) -> Tensor:
    """Cumulative chord length ``(B, K)`` of polylines ``(B, K, 3)`` (0 at the first point)."""
    step = torch.linalg.vector_norm(points[:, 1:] - points[:, :-1], dim=-1)
    return torch.cat([step.new_zeros(step.shape[0], 1), step.cumsum(-1)], 1)


def sample_centreline(positions: Tensor, s: Tensor) -> Tensor:
    """Points at arc lengths ``s`` along polylines.

    Args:
        positions: ``(B, P, 3)`` polyline vertices (e.g. link end points, base to tip).
        s: ``(B, K)`` arc lengths, clamped to ``[0, length]``.

    Returns:
        ``(B, K, 3)`` points.
    """
    cum = chord_lengths(positions)
    s = torch.minimum(s.clamp(min=0.0), cum[:, -1:])
    seg = (torch.searchsorted(cum.contiguous(), s.contiguous(), right=True) - 1).clamp(
        0, positions.shape[1] - 2
    )
    s0 = cum.gather(1, seg)
    span = (cum.gather(1, seg + 1) - s0).clamp_min(torch.finfo(positions.dtype).tiny)
    a = ((s - s0) / span).clamp(0.0, 1.0)[..., None]
    take = seg[..., None].expand(-1, -1, 3)
    return (1 - a) * positions.gather(1, take) + a * positions.gather(1, take + 1)


def synthetic(
    positions: Tensor,
    n_points: int,
    noise: float | Tensor,
    generator: torch.Generator,
    *,
    coverage: float = 1.0,
) -> Measurement:
    """Synthetic measurements: uneven arc lengths over the distal ``coverage`` of each centreline, noise.

    The first and last points sit at the ends of the covered part (``(1 − coverage) L`` and the tip ``L``);
    the others at sorted uniform random arc lengths in between.

    Args:
        positions: ``(B, P, 3)`` centreline vertices, base to tip.
        n_points: points per curve, ≥ 2.
        noise: isotropic standard deviation (same unit as ``positions``), a float or ``(B,)``.
        generator: torch generator (reproducible draws).
        coverage: covered fraction of the length, from the tip, in ``(0, 1]``.

    Returns:
        :class:`Measurement`.
    """
    if n_points < 2:
        raise ValueError(f"n_points must be >= 2, got {n_points}")
    if not 0.0 < coverage <= 1.0:
        raise ValueError(f"coverage must lie in (0, 1], got {coverage}")
    b = positions.shape[0]
    kw: dict[str, Any] = {"dtype": positions.dtype, "device": positions.device}
    length = chord_lengths(positions)[:, -1:]
    inner = torch.rand(b, n_points - 2, generator=generator, **kw).sort(-1).values
    u = torch.cat([torch.zeros(b, 1, **kw), inner, torch.ones(b, 1, **kw)], 1)
    s = length * (1.0 - coverage + coverage * u)
    clean = sample_centreline(positions, s)
    sigma = torch.as_tensor(noise, **kw).reshape(-1, 1, 1)
    points = clean + sigma * torch.randn(clean.shape, generator=generator, **kw)
    return Measurement(points=points, arclength=s, clean=clean)


def resample(points: Tensor, n: int) -> Tensor:
    """Polylines ``(B, K, 3)`` resampled at ``n`` points evenly spaced in chord length, ends included."""
    if n < 2:
        raise ValueError(f"n must be >= 2, got {n}")
    cum = chord_lengths(points)
    frac = torch.linspace(0.0, 1.0, n, dtype=points.dtype, device=points.device)
    return sample_centreline(points, cum[:, -1:] * frac[None])


def point_features(points: Tensor, n: int, length: float, planar: bool) -> Tensor:
    """Fixed-size surrogate inputs of measured points: ``n`` resampled points in units of the robot length,
    flattened as ``(x_0, z_0, x_1, …)`` (planar) or ``(x_0, y_0, z_0, …)``.

    Args:
        points: ``(B, K, 3)`` measured points (metres), proximal to distal.
        n: resampled points.
        length: robot length (m).
        planar: keep only x and z.

    Returns:
        ``(B, n·2)`` or ``(B, n·3)``.
    """
    p = resample(points, n) / length
    if planar:
        p = p[..., [0, 2]]
    return p.reshape(p.shape[0], -1)


@dataclass(frozen=True)
class PointInputs:
    """Noisy-measurement inputs of a surrogate: each equilibrium is measured (:func:`synthetic`: ``n_points``
    at uneven arc lengths over the distal ``coverage``, noise ``noise·L``) and the network reads
    :func:`point_features` of the measurement (``features`` resampled points).

    Attributes:
        n_points: measured points per shape, ≥ 2.
        noise: isotropic noise standard deviation, in units of the robot length.
        coverage: measured fraction of the length, from the tip.
        features: resampled points the network reads, ≥ 2.
        seed: seed of the simulated measurements.
    """

    n_points: int = 40
    noise: float = 0.005
    coverage: float = 1.0
    features: int = 16
    seed: int = 0

    def __post_init__(self) -> None:
        if self.n_points < 2 or self.features < 2:
            raise ValueError(f"n_points and features must be >= 2, got {self.n_points}, {self.features}")
        if not (math.isfinite(self.noise) and self.noise >= 0):
            raise ValueError(f"noise must be >= 0 (a fraction of the length), got {self.noise!r}")
        if not 0.0 < self.coverage <= 1.0:
            raise ValueError(f"coverage must lie in (0, 1], got {self.coverage!r}")

    @classmethod
    def from_mapping(cls, data: Mapping[str, object], where: str) -> PointInputs:
        """From a config mapping; an unknown key or bad value is a ``ValueError`` naming ``where.<key>``."""
        return from_mapping(cls, data, where)

    def names(self, planar: bool) -> list[str]:
        """Feature names ``x_0, z_0, x_1, …`` (planar) or ``x_0, y_0, z_0, …``."""
        axes = "xz" if planar else "xyz"
        return [f"{a}_{k}" for k in range(self.features) for a in axes]

    def simulate(self, positions: Tensor, length: float, planar: bool, seed_offset: int = 0) -> Tensor:
        """Features ``(B, F)`` of simulated measurements of centrelines ``positions (B, P, 3)`` (m)."""
        gen = torch.Generator().manual_seed(self.seed + seed_offset)
        m = synthetic(positions, self.n_points, self.noise * length, gen, coverage=self.coverage)
        return point_features(m.points, self.features, length, planar)


# ------------------------------------------------------------------------------------------ files
def read_points(
    name: str | Path, *, where: str = "input", columns: Sequence[str] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Measured points ``(B, K, 3)`` and the mask of the valid ones ``(B, K)`` of a file, read by meaning
    (:mod:`morphnet.data.tables`):

    * ``.csv``: a header naming the columns ``x``, ``y``, ``z`` (any order; others ignored) and optionally
      ``curve`` (several curves, any lengths, rows of a curve in order); ``columns``: the name of each
      column of a file without a header line (``[z, y, x]``, ``[curve, x, y, z]``);
    * ``.npy``: ``(K, 3)`` or ``(B, K, 3)``, the last axis ``x, y, z`` (or a structured array with fields
      ``x``, ``y``, ``z``);
    * ``.h5``: a dataset ``points`` (``(K, 3)`` or ``(B, K, 3)``) and optionally a bool ``mask`` of the
      valid points (the others may hold NaN).

    Raises:
        ValueError: a missing file, an unknown suffix, a bad shape or header, a non-finite or out-of-range
            valid point (naming the file, the column and the line or point).
    """
    path = Path(name)
    if not path.is_file():
        raise ValueError(f"{where}: {path} does not exist")
    mask: np.ndarray | None = None
    suffix = path.suffix.lower()
    if suffix == ".npy":
        shape = "(K, 3) or (B, K, 3)"
        points = read_npy(
            path, AXES, where=where, ndims=(2, 3), shape=shape, what="coordinate", rows=("curve", "point")
        )
    elif suffix == ".csv":
        table = read_csv(path, AXES, where=where, group="curve", order=columns, what="coordinate")
        curves = split_groups(table)
        k = max(len(c) for c in curves)
        points = np.full((len(curves), k, 3), np.nan)
        mask = np.zeros((len(curves), k), dtype=bool)
        for b, c in enumerate(curves):
            points[b, : len(c)] = c
            mask[b, : len(c)] = True
    elif suffix in (".h5", ".hdf5"):
        data, _ = read_h5(path, ["points", "mask"], where=where)
        if "points" not in data:
            raise ValueError(f"{where}: {path.name} has no 'points' dataset")
        points = data["points"]
        if points.dtype.kind not in "iuf":
            raise ValueError(f"{where}: {path}: dataset 'points' holds {points.dtype} values, not numbers")
        points = points.astype(np.float64)
        mask = np.asarray(data["mask"]).astype(bool) if "mask" in data else None
    else:
        raise ValueError(f"{where}: unknown suffix {path.suffix!r} (.csv, .npy, .h5)")
    if points.ndim == 2:
        points = points[None]
        mask = None if mask is None else mask.reshape(1, -1)
    if points.ndim != 3 or points.shape[-1] != 3:
        raise ValueError(f"{where}: points must have shape (K, 3) or (B, K, 3), got {points.shape}")
    if mask is None:
        mask = np.ones(points.shape[:2], dtype=bool)
    if mask.shape != points.shape[:2]:
        raise ValueError(f"{where}: mask shape {mask.shape} does not match the points {points.shape[:2]}")
    check_values(
        points, AXES, where=f"{where}: {path}", what="coordinate", rows=("curve", "point"), valid=mask
    )
    return points, mask


# ------------------------------------------------------------------------------------------ plausibility
REACH_TOLERANCE = 0.05
"""Points farther than ``(1 + REACH_TOLERANCE) L + 5σ`` from the base are beyond the robot's reach."""


def reach_warnings(points: Any, mask: Any, length: float, noise: float) -> list[str]:
    """Warnings (one line each) about measured points beyond the reach of a robot of ``length`` (m) clamped
    at the origin: no centreline point lies farther than ``L`` from the base, so such points are in other
    units, in another frame or in another column order. The message names the likely cause: another frame
    where the points' extent fits the robot but not their distance from the base, else millimetres or
    centimetres where the points scaled to metres reach out as a robot would (between 0.2 L and its reach).

    Args:
        points: ``(B, K, 3)`` points (m). mask: ``(B, K)`` valid points (None: all).
        length: the robot's length (m). noise: the points' noise standard deviation (m).
    """
    q = np.asarray(points, dtype=float)
    m = np.ones(q.shape[:2], dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
    reach = (1 + REACH_TOLERANCE) * length + 5 * noise
    dist = np.where(m, np.linalg.norm(np.where(m[..., None], q, 0.0), axis=-1), 0.0)
    far = dist > reach
    if not far.any():
        return []
    curves = np.flatnonzero(far.any(1))
    worst = float(dist.max())
    where = f"curve {curves[0]}" if len(curves) == 1 else f"{len(curves)} of {len(q)} curves"
    span = max(_extent(q[b][m[b]]) for b in curves)

    def fits(scale: float) -> bool:  # the points in metres, were they in 1/scale m, reach out as a robot
        return 0.2 * length <= worst / scale <= reach

    if span <= reach:
        cause = (
            f"the frame: the points span {span:.3g} m, as the robot can, but lie up to {worst:.3g} m from "
            "its base (the base must be at the origin, the undeformed robot along +z)"
        )
    elif fits(1000):
        cause = "the units: these look like millimetres (the points ÷ 1000 fit the reach)"
    elif fits(100):
        cause = "the units: these look like centimetres (the points ÷ 100 fit the reach)"
    else:
        cause = "the units (metres), the frame (base at the origin, undeformed robot along +z)"
    return [
        f"{where}: points up to {worst:.3g} m from the base, beyond the robot's reach (L = {length:.3g} m): "
        f"check {cause} and the column order (x, y, z)"
    ]


def _extent(q: np.ndarray) -> float:
    """Largest distance between two of the points ``(K, 3)`` (bounded above by the bounding box diagonal)."""
    if len(q) < 2:
        return 0.0
    return float(np.linalg.norm(q.max(0) - q.min(0)))
