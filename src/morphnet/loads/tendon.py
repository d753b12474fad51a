"""Frictionless tendon routed through holes on the links: ``U = T ℓ(θ)`` with exact chord lengths."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch
from torch import Tensor

from morphnet.loads.base import BoundElements, Load, LoadContext, LoadTerms, congruence

__all__ = ["Tendon"]


class Tendon(Load):
    """A tendon at radial offset ``r`` (m), at angle ``psi`` (rad) from the body x axis.

    It runs through a hole at the centre of every link from the base up to the link holding the
    termination point ``s_end`` (m, default the tip), where it is anchored. Its length is the sum of the
    straight chords between consecutive holes; the chords inside a link are rigid and omitted. The
    actuation is the tension ``T ≥ 0`` (N). In a planar scene ``psi`` must be 0 (+x side) or π.

    Against the continuum arc ``κ = T r/EI`` the tip error is second order in N with a sizeable constant
    (≈ 8 L/N² at κL ≈ 1): the chords between link centres shorten when a joint bends even at zero
    offset, which adds a compressive, curvature-increasing couple ``T l θ/4`` per joint that vanishes
    as the links shrink. The same corner cutting makes coarse chains zig-zag: a joint stays stable only
    while ``Σ_tendons T l²/(4 EI) < 1`` (l the link length); beyond it the PRB has no physical minimum
    and the solver reports MAX_ITER (e.g. ``tendon_spatial`` at N = 7 and 0.1 N), so refine N.

    Args:
        offset: routing offset r (m).
        psi: routing angle about the tangent (rad).
        s_end: termination arc length (m); None for the tip.
        max_tension: upper bound on T (N).
        name: actuation name; repeated names are numbered by the scene (``T, T -> T_1, T_2``).
    """

    coupled = True

    def __init__(
        self,
        offset: float,
        psi: float = 0.0,
        s_end: float | None = None,
        max_tension: float | None = None,
        name: str = "T",
    ) -> None:
        super().__init__()
        if not (math.isfinite(offset) and offset > 0):
            raise ValueError(f"Tendon.offset must be positive, got {offset!r}")
        self.offset = float(offset)
        self.psi = float(psi)
        self.s_end = s_end
        self.max_tension = max_tension
        self.name = name

    def actuation_names(self, planar: bool) -> tuple[str, ...]:
        return (self.name,)

    def bounds(self, planar: bool) -> tuple[np.ndarray, np.ndarray]:
        return np.zeros(1), np.full(1, self.max_tension if self.max_tension is not None else np.inf)

    def _elements(self, ctx: LoadContext) -> BoundElements:
        disc = ctx.chain
        s_end = ctx.length if self.s_end is None else float(self.s_end)
        if not 0 < s_end <= ctx.length:
            raise ValueError(f"Tendon.s_end = {s_end!r} lies outside the robot (0, L={ctx.length}]")
        if ctx.planar and abs(math.sin(self.psi)) > 1e-12:
            raise ValueError("Tendon.psi must be 0 or π in a planar scene")
        last = disc.link_of(s_end)
        if last == 0:
            raise ValueError(
                f"Tendon.s_end = {s_end!r} lies on the clamped base link: it cannot bend the robot"
            )
        links = np.arange(last + 1)
        along = disc.link_lengths[links] / 2
        along[-1] = s_end - disc.link_start[last]
        radial = self.offset * np.array([math.cos(self.psi), math.sin(self.psi)])
        offsets = np.column_stack((np.full((links.size, 2), radial), along)) / ctx.length
        return BoundElements(point_links=links.astype(np.int64), point_offsets=offsets)

    def validate(self, u: Tensor, names: Sequence[str]) -> None:
        if bool((u < 0).any()):
            raise ValueError(f"{names[0]}: tendon tension must be non-negative")

    def intensity(self, u: Tensor) -> Tensor:
        return u[:, 0].abs() * (self.offset / self.ctx.energy_scale)

    def _chords(self, y: Tensor) -> tuple[Tensor, Tensor]:
        d = y[:, 1:] - y[:, :-1]
        return d, torch.linalg.vector_norm(d, dim=-1, keepdim=True)

    def evaluate(self, y: Tensor, m: Tensor, u: Tensor, order: int) -> LoadTerms:
        ctx = self.ctx
        tension = u[:, :1] * (ctx.length / ctx.energy_scale)  # (B, 1)
        d, length = self._chords(y)
        energy = tension[:, 0] * length[..., 0].sum(-1)
        if order == 0:
            return LoadTerms(energy)
        unit = tension[:, :, None] * d / length
        f = torch.zeros_like(y)
        f[:, 1:] += unit
        f[:, :-1] -= unit
        return LoadTerms(energy, f=f)

    def hessian(self, y: Tensor, m: Tensor, u: Tensor, jy: Tensor, jm: Tensor) -> Tensor:
        ctx = self.ctx
        tension = u[:, :1] * (ctx.length / ctx.energy_scale)
        d, length = self._chords(y)
        unit = d / length
        eye = torch.eye(3, dtype=y.dtype, device=y.device)
        q = (tension[:, :, None, None] / length[..., None]) * (eye - unit[..., :, None] * unit[..., None, :])
        jd = jy[:, 1:] - jy[:, :-1]  # (B, n_c, 3, n_dof)
        return congruence(jd, q, jd)
