"""Gravity on the links and magnets: ``U = −Σ_k m_k g · c_k``."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch
from torch import Tensor

from morphnet.physics.loads.base import Array, BoundElements, Load, LoadContext, LoadTerms

__all__ = ["Gravity"]


class Gravity(Load):
    """Uniform gravity ``g`` (m/s²) acting on link masses (at link centres) and magnet masses.

    A fixed load (no actuation); the robot's ``density`` and the magnets' ``mass`` give the masses.
    In a planar scene ``g`` must lie in the x–z plane.

    Args:
        g: gravitational acceleration vector (m/s²).
    """

    fixed = True

    def __init__(self, g: Sequence[float] = (0.0, 0.0, -9.81)) -> None:
        super().__init__()
        g_arr = np.asarray(g, dtype=float).reshape(-1)
        if g_arr.shape != (3,) or not np.all(np.isfinite(g_arr)):
            raise ValueError(f"Gravity.g must be 3 finite numbers, got {g!r}")
        self.g = g_arr

    def _elements(self, ctx: LoadContext) -> BoundElements:
        if ctx.planar and abs(self.g[1]) > 0:
            raise ValueError("Gravity.g must lie in the x–z plane of a planar scene (g_y = 0)")
        disc = ctx.chain
        links = [np.arange(disc.link_lengths.size)]
        offsets = [np.stack([np.zeros_like(disc.link_lengths)] * 2 + [disc.link_lengths / 2], 1)]
        masses = [disc.link_mass]
        if ctx.magnets:
            links.append(ctx.magnet_links)
            mag_off = np.zeros((len(ctx.magnets), 3))
            mag_off[:, 2] = ctx.magnet_offsets
            offsets.append(mag_off)
            masses.append(np.array([m.mass for m in ctx.magnets]))
        mass = np.concatenate(masses)
        if not math.isfinite(mass.sum()) or mass.sum() <= 0:
            raise ValueError("Gravity needs mass: set Robot.density (and outer_diameter) or Magnet.mass")
        self._mass = mass
        return BoundElements(
            point_links=np.concatenate(links).astype(np.int64),
            point_offsets=np.concatenate(offsets) / ctx.length,
        )

    def intensity(self, u: Array) -> Array:
        disc = self.ctx.chain
        arm = np.r_[disc.link_start + disc.link_lengths / 2, [m.s for m in self.ctx.magnets]]
        level = float((self._mass * arm).sum() * np.linalg.norm(self.g)) / self.ctx.energy_scale
        return abs(u[:, 0]) * level

    def evaluate(self, y: Tensor, m: Tensor, u: Tensor, order: int) -> LoadTerms:
        ctx = self.ctx
        weight = torch.as_tensor(self._mass, dtype=y.dtype, device=y.device)[:, None] * torch.as_tensor(
            self.g, dtype=y.dtype, device=y.device
        )
        f = -weight * (ctx.length / ctx.energy_scale) * u[:, :1, None]  # u = load factor (B, 1)
        energy = (f * y).sum((-1, -2))
        return LoadTerms(energy, f=f.expand_as(y) if order else None)
