"""Frictionless tendons of constant tension: ``U = T ℓ(θ)`` for a tendon path of length ``ℓ``.

Two routings (docs/physics.md §4):

* ``routing="parallel"`` (default): the continuum routing of Rucker & Webster (2011) — the tendon runs
  parallel to the backbone at the body-frame offset ``r``, so its path is ``p + R r`` and its length
  ``ℓ = ∫₀^{s_e} |e₃ + u(s) × r| ds`` is local in the body curvature ``u``. Over the span of joint ``k``
  (length ``h_k``, constant curvature ``θ_k/h_k``) it is exactly ``|h_k e₃ − r × θ_k|``: one term per joint
  with a 3×3 Hessian block, no coupling through positions, convex in ``θ``. A single straight tendon bends
  the PRB into the exact arc ``κ = T r/EI`` (planar: ``ℓ_k = h_k − r θ_k``, a constant couple ``T r``).
* ``routing="disks"``: the tendon is straight between holes on disks at given arc lengths (real TDCRs carry
  ~10 disks per segment), from a hole in the base plate to the last disk at ``s_e``:
  ``ℓ = Σ_k |h_{k+1} − h_k|`` with ``h_k`` the hole positions; the disks are point loads, so they split the
  robot's elastic sections. Between disks the tendon cuts the corners of the bent backbone, as real ones do.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch
from torch import Tensor

from morphnet.physics.loads.base import (
    Array,
    BoundElements,
    Load,
    LoadContext,
    LoadTerms,
    LocalTerms,
    congruence,
)
from morphnet.physics.so3 import skew

__all__ = ["Tendon"]

ROUTINGS = ("parallel", "disks")


class Tendon(Load):
    """A tendon at radial offset ``r`` (m), angle ``psi`` (rad) from the body x axis, anchored at ``s_end``.

    The actuation is the tension ``T ≥ 0`` (N). In a planar scene ``psi`` must be 0 (+x side) or π.

    Args:
        offset: routing offset r (m).
        psi: routing angle about the tangent (rad).
        s_end: termination arc length (m); None for the tip. Tendons of a distal segment pass through the
            proximal ones.
        max_tension: upper bound on T (N).
        name: actuation name; repeated names are numbered by the scene (``T, T -> T_1, T_2``).
        routing: ``"parallel"`` (continuum routing, default) or ``"disks"``.
        disks: with ``routing="disks"``, the disks' arc lengths (m; the last one is ``s_end``, added when
            missing), or a number of disks equally spaced over ``(0, s_end]``.
    """

    def __init__(
        self,
        offset: float,
        psi: float = 0.0,
        s_end: float | None = None,
        max_tension: float | None = None,
        name: str = "T",
        routing: str = "parallel",
        disks: int | Sequence[float] | None = None,
    ) -> None:
        super().__init__()
        if not (math.isfinite(offset) and offset > 0):
            raise ValueError(f"Tendon.offset must be positive, got {offset!r}")
        if not math.isfinite(psi):
            raise ValueError(f"Tendon.psi must be finite, got {psi!r}")
        if s_end is not None and not (math.isfinite(s_end) and s_end > 0):
            raise ValueError(f"Tendon.s_end must be positive, got {s_end!r}")
        if max_tension is not None and not (math.isfinite(max_tension) and max_tension > 0):
            raise ValueError(f"Tendon.max_tension must be positive, got {max_tension!r}")
        if routing not in ROUTINGS:
            raise ValueError(f"Tendon.routing must be one of {ROUTINGS}, got {routing!r}")
        if routing == "disks":
            if disks is None:
                raise ValueError("Tendon.disks: routing='disks' needs the disk arc lengths or their number")
            if isinstance(disks, int | np.integer):
                if disks < 1:
                    raise ValueError(f"Tendon.disks must be >= 1, got {disks!r}")
            else:
                arr = np.asarray(disks, dtype=float).reshape(-1)
                if (
                    arr.size == 0
                    or not np.all(np.isfinite(arr))
                    or np.any(arr <= 0)
                    or np.any(np.diff(arr) <= 0)
                ):
                    raise ValueError(f"Tendon.disks must be increasing positive arc lengths, got {disks!r}")
        elif disks is not None:
            raise ValueError("Tendon.disks is only used with routing='disks'")
        self.offset = float(offset)
        self.psi = float(psi)
        self.s_end = s_end
        self.max_tension = max_tension
        self.name = name
        self.routing = routing
        self.disks = disks
        self.local = routing == "parallel"
        self.coupled = routing == "disks"
        self.convex = routing == "parallel"

    def actuation_names(self, planar: bool) -> tuple[str, ...]:
        return (self.name,)

    def bounds(self, planar: bool) -> tuple[np.ndarray, np.ndarray]:
        return np.zeros(1), np.full(1, self.max_tension if self.max_tension is not None else np.inf)

    def end(self, length: float) -> float:
        """Termination arc length (m) on a robot of length ``length``."""
        s_end = length if self.s_end is None else float(self.s_end)
        if not 0 < s_end <= length * (1 + 1e-12):
            raise ValueError(f"Tendon.s_end = {s_end!r} lies outside the robot (0, L={length}]")
        return min(s_end, length)

    def disk_positions(self, length: float) -> np.ndarray:
        """Arc lengths (m) of the disks, the last at the termination (``routing="disks"``)."""
        s_end = self.end(length)
        if isinstance(self.disks, int | np.integer):
            return s_end * (np.arange(1, int(self.disks) + 1) / int(self.disks))
        arr = np.asarray(self.disks, dtype=float).reshape(-1)
        if arr[-1] > s_end * (1 + 1e-12):
            raise ValueError(f"Tendon.disks: a disk at {arr[-1]!r} lies beyond s_end = {s_end!r}")
        return arr if abs(arr[-1] - s_end) <= 1e-12 * length else np.r_[arr, s_end]

    def split_points(self, length: float) -> tuple[float, ...]:
        if self.routing == "disks":
            return tuple(float(x) for x in self.disk_positions(length))
        return (self.end(length),)

    def _radial(self, ctx: LoadContext) -> np.ndarray:
        """Body offset ``r`` in units of L, ``(3,)``."""
        if ctx.planar and abs(math.sin(self.psi)) > 1e-12:
            raise ValueError("Tendon.psi must be 0 or π in a planar scene")
        return self.offset / ctx.length * np.array([math.cos(self.psi), math.sin(self.psi), 0.0])

    def _elements(self, ctx: LoadContext) -> BoundElements:
        disc = ctx.chain
        radial = self._radial(ctx)
        if self.routing == "parallel":
            spans = disc.joint_spans
            covered = np.clip(np.minimum(spans[:, 1], self.end(ctx.length)) - spans[:, 0], 0.0, None)
            self._weight = covered / (spans[:, 1] - spans[:, 0])  # share of each span the tendon runs along
            if not np.any(self._weight > 0):
                raise ValueError(
                    f"Tendon.s_end = {self.s_end!r} lies on the clamped base: it cannot bend the robot"
                )
            self._span = (spans[:, 1] - spans[:, 0]) / ctx.length
            self._r = radial
            return BoundElements()
        s = np.r_[0.0, self.disk_positions(ctx.length)]
        links = np.array([disc.link_of(x) for x in s], dtype=np.int64)
        links[0] = 0  # the base-plate hole
        along = s - disc.link_start[links]
        offsets = np.column_stack((np.tile(radial[:2], (s.size, 1)), along / ctx.length))
        return BoundElements(point_links=links, point_offsets=offsets)

    def validate(self, u: Tensor, names: Sequence[str]) -> None:
        if bool((u < 0).any()):
            raise ValueError(f"{names[0]}: tendon tension must be non-negative")

    def intensity(self, u: Array) -> Array:
        return abs(u[:, 0]) * (self.offset / self.ctx.energy_scale)

    def _tension(self, u: Tensor) -> Tensor:
        return u[:, :1] * (self.ctx.length / self.ctx.energy_scale)  # (B, 1), non-dimensional

    # ------------------------------------------------------------------ parallel routing (local)
    def local_terms(self, theta: Tensor, u: Tensor, order: int) -> LocalTerms:
        dt, dev = theta.dtype, theta.device
        weight = torch.as_tensor(self._weight, dtype=dt, device=dev)  # (N,)
        span = torch.as_tensor(self._span, dtype=dt, device=dev)
        tension = self._tension(u)  # (B, 1)
        wt = tension * weight  # (B, N)
        if theta.shape[-1] == 1:  # planar: ℓ_k = |h_k − r_x θ_k|, linear away from the kink
            rx = float(self._r[0])
            c = span - rx * theta[..., 0]
            energy = (wt * c.abs()).sum(-1)
            if order == 0:
                return LocalTerms(energy)
            return LocalTerms(energy, grad=(-rx * wt * torch.sign(c))[..., None])
        r = torch.as_tensor(self._r, dtype=dt, device=dev).expand_as(theta)
        c = -torch.linalg.cross(r, theta, dim=-1)
        c[..., 2] = c[..., 2] + span  # h e₃ − r × θ, (B, N, 3)
        size = torch.linalg.vector_norm(c, dim=-1).clamp_min(1e-300)
        energy = (wt * size).sum(-1)
        if order == 0:
            return LocalTerms(energy)
        unit = c / size[..., None]
        grad = wt[..., None] * torch.linalg.cross(r, unit, dim=-1)  # ∂|c|/∂θ = r × ĉ
        if order == 1:
            return LocalTerms(energy, grad=grad)
        sk = skew(torch.as_tensor(self._r, dtype=dt, device=dev))  # [r]×, (3, 3)
        proj = torch.eye(3, dtype=dt, device=dev) - unit[..., :, None] * unit[..., None, :]
        # [r]×ᵀ (I − ĉĉᵀ) [r]× / |c|, written elementwise (batch-independent rounding)
        inner = (proj[..., :, :, None] * sk).sum(-2)  # (I − ĉĉᵀ)[r]×, (B, N, 3, 3)
        block = (sk[:, :, None] * inner[..., :, None, :]).sum(-3)
        return LocalTerms(energy, grad=grad, hess=(wt / size)[..., None, None] * block)

    # ------------------------------------------------------------------ disk routing (chords)
    def _chords(self, y: Tensor) -> tuple[Tensor, Tensor]:
        d = y[:, 1:] - y[:, :-1]
        return d, torch.linalg.vector_norm(d, dim=-1, keepdim=True)

    def evaluate(self, y: Tensor, m: Tensor, u: Tensor, order: int) -> LoadTerms:
        tension = self._tension(u)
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
        tension = self._tension(u)
        d, length = self._chords(y)
        unit = d / length
        eye = torch.eye(3, dtype=y.dtype, device=y.device)
        q = (tension[:, :, None, None] / length[..., None]) * (eye - unit[..., :, None] * unit[..., None, :])
        jd = jy[:, 1:] - jy[:, :-1]  # (B, n_c, 3, n_dof)
        return congruence(jd, q, jd)
