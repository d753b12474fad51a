"""Dead tip force: ``U = −F · p_tip``."""

from __future__ import annotations

import numpy as np
from torch import Tensor

from morphnet.physics.loads.base import Array, BoundedLoad, BoundElements, LoadContext, LoadTerms, in_plane

__all__ = ["TipForce"]


class TipForce(BoundedLoad):
    """A force of fixed direction and magnitude (N) at the tip.

    Actuation: ``(F_x, F_z)`` planar or ``(F_x, F_y, F_z)``.

    Args:
        max_magnitude: bound on the force components (N); None = unbounded.
    """

    def actuation_names(self, planar: bool) -> tuple[str, ...]:
        return ("F_x", "F_z") if planar else ("F_x", "F_y", "F_z")

    def _elements(self, ctx: LoadContext) -> BoundElements:
        last = ctx.chain.link_lengths.size - 1
        offset = np.array([[0.0, 0.0, ctx.chain.link_lengths[last] / ctx.length]])
        return BoundElements(point_links=np.array([last], dtype=np.int64), point_offsets=offset)

    def intensity(self, u: Array) -> Array:
        return (u * u).sum(-1) ** 0.5 * (self.ctx.length / self.ctx.energy_scale)

    def evaluate(self, y: Tensor, m: Tensor, u: Tensor, order: int) -> LoadTerms:
        ctx = self.ctx
        f = -in_plane(u, ctx.planar)[:, None, :] * (ctx.length / ctx.energy_scale)
        return LoadTerms((f * y).sum((-1, -2)), f=f if order else None)
