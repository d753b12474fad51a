"""Magnetic loads on the scene's embedded magnets: a uniform field and an external point dipole."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch
from torch import Tensor

from morphnet.physics.loads.base import (
    Array,
    BoundedLoad,
    BoundElements,
    ElementHessian,
    Load,
    LoadContext,
    LoadTerms,
    congruence,
    in_plane,
)
from morphnet.physics.robot import MU0
from morphnet.physics.so3 import matvec

__all__ = ["DipoleField", "UniformField", "dipole_field", "dipole_field_gradient", "dipole_force_hessian"]


def _magnet_elements(ctx: LoadContext, points: bool) -> BoundElements:
    if not ctx.magnets:
        raise ValueError("a magnetic load needs at least one magnet in the scene")
    links = ctx.magnet_links.astype(np.int64)
    body = np.array([m.moment for m in ctx.magnets], dtype=float)
    if not points:
        return BoundElements(vector_links=links, vector_body=body)
    offsets = np.zeros((links.size, 3))
    offsets[:, 2] = ctx.magnet_offsets / ctx.length
    return BoundElements(point_links=links, point_offsets=offsets, vector_links=links, vector_body=body)


class UniformField(BoundedLoad):
    """Uniform field ``B`` (T) acting on every magnet: ``U = −Σ m_j · B`` (torques only).

    Actuation: ``(B_x, B_z)`` in a planar scene, ``(B_x, B_y, B_z)`` otherwise.

    Args:
        max_magnitude: bound on ``|B|`` (T) used by samplers and the inverse solver; None = unbounded.
    """

    def actuation_names(self, planar: bool) -> tuple[str, ...]:
        return ("B_x", "B_z") if planar else ("B_x", "B_y", "B_z")

    def _elements(self, ctx: LoadContext) -> BoundElements:
        return _magnet_elements(ctx, points=False)

    def intensity(self, u: Array) -> Array:
        lever = sum(np.linalg.norm(m.moment) * m.s for m in self.ctx.magnets)
        return (u * u).sum(-1) ** 0.5 * (lever / (self.ctx.energy_scale * self.ctx.length))

    def evaluate(self, y: Tensor, m: Tensor, u: Tensor, order: int) -> LoadTerms:
        field = in_plane(u, self.ctx.planar)[:, None, :] / self.ctx.energy_scale
        energy = -(m * field).sum((-1, -2))
        if order == 0:
            return LoadTerms(energy)
        return LoadTerms(energy, h=(-field).expand_as(m))


def dipole_field(r: Tensor, source: Tensor) -> Tensor:
    """Field ``B = μ0/(4π|r|³) (3 r̂(r̂·m_A) − m_A)`` (T) of a dipole ``source (…, 3)`` at ``r = x − p_A``."""
    d = torch.linalg.vector_norm(r, dim=-1, keepdim=True)
    rh = r / d
    return MU0 / (4 * math.pi) / (d * d * d) * (3 * rh * (rh * source).sum(-1, keepdim=True) - source)


def dipole_field_gradient(r: Tensor, source: Tensor) -> Tensor:
    """``G_ab = ∂B_a/∂x_b`` ``(…, 3, 3)``: symmetric and traceless (curl B = 0, div B = 0)."""
    d2 = (r * r).sum(-1)[..., None, None]
    d5 = d2 * d2 * d2.sqrt()
    bm = (r * source).sum(-1)[..., None, None]
    eye = torch.eye(3, dtype=r.dtype, device=r.device)
    rr = r[..., :, None] * r[..., None, :]
    rb = r[..., :, None] * source[..., None, :]
    return 3 * MU0 / (4 * math.pi) / d5 * (rb + rb.transpose(-1, -2) + bm * eye - 5 * bm * rr / d2)


def dipole_force_hessian(r: Tensor, m: Tensor, source: Tensor) -> Tensor:
    """Hessian ``∇∇(m·B)`` ``(…, 3, 3)`` with respect to the magnet position (``m`` held fixed)."""
    d2 = (r * r).sum(-1)[..., None, None]
    inv5 = 1.0 / (d2 * d2 * d2.sqrt())  # integer powers by products: pow() rounds by position in the batch
    inv7 = inv5 / d2
    inv9 = inv7 / d2
    am = (r * m).sum(-1)[..., None, None]
    bm = (r * source).sum(-1)[..., None, None]
    ab = (m * source).sum(-1)[..., None, None]
    eye = torch.eye(3, dtype=r.dtype, device=r.device)

    def outer(a: Tensor, b: Tensor) -> Tensor:
        return a[..., :, None] * b[..., None, :]

    ab_v = ab[..., 0]
    mixed = am[..., 0] * source + bm[..., 0] * m  # (…, 3)
    c = MU0 / (4 * math.pi)
    hess = 3 * c * inv5 * (outer(source, m) + outer(m, source) + ab * eye)
    hess = hess - 15 * c * inv7 * (outer(mixed + ab_v * r, r) + outer(r, mixed))
    hess = hess - 15 * c * inv7 * am * bm * eye
    hess = hess + 105 * c * inv9 * am * bm * outer(r, r)
    return hess


class DipoleField(Load):
    """External permanent magnet modelled as a point dipole: ``U = −Σ m_j · B(x_j)``.

    Field-gradient forces and torques both act. Actuation: the EPM position and moment,
    ``(p_x, p_z, m_x, m_z)`` planar or ``(p_x, p_y, p_z, m_x, m_y, m_z)`` spatial (m, A·m²). The
    quasi-static ramp keeps the position and scales the moment from zero.

    Args:
        max_moment: bound on the EPM moment components (A·m²).
        position_bounds: ``(lower, upper)`` of the position (m): scalars for every component or one
            value per in-scene coordinate (``(x, z)`` planar, ``(x, y, z)`` spatial).
        min_distance: an EPM closer than this (m) to the base is rejected as inside the workspace.
    """

    coupled = True
    element_hessians = True

    def __init__(
        self,
        max_moment: float | None = None,
        position_bounds: tuple[float | Sequence[float], float | Sequence[float]] | None = None,
        min_distance: float = 0.0,
    ) -> None:
        super().__init__()
        self.max_moment = max_moment
        self.position_bounds = position_bounds
        self.min_distance = float(min_distance)

    def actuation_names(self, planar: bool) -> tuple[str, ...]:
        axes = ("x", "z") if planar else ("x", "y", "z")
        return tuple(f"p_{a}" for a in axes) + tuple(f"m_{a}" for a in axes)

    def bounds(self, planar: bool) -> tuple[np.ndarray, np.ndarray]:
        n = 2 if planar else 3
        lo_p, hi_p = self.position_bounds if self.position_bounds is not None else (-np.inf, np.inf)
        lo = np.broadcast_to(np.asarray(lo_p, dtype=float), (n,))
        hi = np.broadcast_to(np.asarray(hi_p, dtype=float), (n,))
        mm = self.max_moment if self.max_moment is not None else np.inf
        return np.r_[lo, np.full(n, -mm)], np.r_[hi, np.full(n, mm)]

    def _elements(self, ctx: LoadContext) -> BoundElements:
        return _magnet_elements(ctx, points=True)

    def intensity(self, u: Array) -> Array:
        n = u.shape[-1] // 2
        s, weight, straight = self._straight_magnets(u)
        src = u[:, None, n:]  # (B, 1, n): the scene's coordinates suffice for norms and dot products
        r = straight - u[:, None, :n]  # (B, n_m, n)
        d = (r * r).sum(-1) ** 0.5
        a = (r * src).sum(-1) / d  # r̂·m_A
        m2 = (src * src).sum(-1)
        # |B| = c/|r|³ √(|m_A|² + 3a²), ‖G‖_F = 3c/|r|⁴ √(2|m_A|² + 4a²) (Frobenius ≥ spectral)
        c = (MU0 / (4 * math.pi)) / (d * d * d)
        return (weight * c * ((m2 + 3 * a * a) ** 0.5 + 3 * s / d * (2 * m2 + 4 * a * a) ** 0.5)).sum(-1)

    def _straight_magnets(self, like: Array) -> tuple[Array, Array, Array]:
        """Arc lengths ``(n_m,)``, weights ``|m_j| s_j / (E L)`` ``(n_m,)`` and positions ``(n_m, 2 or 3)`` in
        the scene's coordinates of the magnets on the straight robot, as arrays of ``like``'s kind, dtype and
        device (cached per kind and bound scene)."""
        cache = self.__dict__.setdefault("_straight_cache", {})
        key = "numpy" if isinstance(like, np.ndarray) else (like.dtype, str(like.device))
        ctx = self.ctx
        if key not in cache or cache[key][0] is not ctx:
            s = np.array([m.s for m in ctx.magnets], dtype=float)
            moment = np.array([np.linalg.norm(m.moment) for m in ctx.magnets], dtype=float)
            straight = np.zeros((s.shape[0], 2 if ctx.planar else 3))
            straight[:, -1] = s
            arrays = (s, moment * s / (ctx.energy_scale * ctx.length), straight)
            if key != "numpy":
                arrays = tuple(torch.as_tensor(x, dtype=like.dtype, device=like.device) for x in arrays)
            cache[key] = (ctx, arrays)
        return cache[key][1]

    def _split(self, u: Tensor) -> tuple[Tensor, Tensor]:
        n = u.shape[-1] // 2
        planar = self.ctx.planar
        return in_plane(u[..., :n], planar), in_plane(u[..., n:], planar)

    def ramp(self, u: Tensor, lam: Tensor) -> Tensor:
        n = u.shape[-1] // 2
        return torch.cat((u[..., :n], u[..., n:] * lam), dim=-1)

    def validate(self, u: Tensor, names: Sequence[str]) -> None:
        n = u.shape[-1] // 2
        dist = torch.linalg.vector_norm(u[..., :n], dim=-1)
        if self.min_distance > 0 and bool((dist < self.min_distance).any()):
            raise ValueError(
                f"{names[0]}..{names[n - 1]}: EPM position closer than min_distance={self.min_distance} m "
                "to the robot base"
            )

    def evaluate(self, y: Tensor, m: Tensor, u: Tensor, order: int) -> LoadTerms:
        ctx = self.ctx
        pos, src = self._split(u)
        r = y * ctx.length - pos[:, None, :]
        src = src[:, None, :].expand_as(r)
        field = dipole_field(r, src)
        energy = -(m * field).sum((-1, -2)) / ctx.energy_scale
        if order == 0:
            return LoadTerms(energy)
        force = matvec(dipole_field_gradient(r, src), m)  # ∇(m·B) = Gᵀ m, G symmetric
        return LoadTerms(energy, f=-force * (ctx.length / ctx.energy_scale), h=-field / ctx.energy_scale)

    def element_hessian(self, y: Tensor, m: Tensor, u: Tensor) -> ElementHessian:
        ctx = self.ctx
        pos, src = self._split(u)
        r = y * ctx.length - pos[:, None, :]
        src = src[:, None, :].expand_as(r)
        qyy = -dipole_force_hessian(r, m, src) * (ctx.length**2 / ctx.energy_scale)
        # ∂²(−m·B)/∂y_a∂m_b = −∂B_b/∂y_a = −G_ba = −G_ab (G symmetric)
        qym = -dipole_field_gradient(r, src) * (ctx.length / ctx.energy_scale)
        return ElementHessian(yy=qyy, ym=qym)

    def hessian(self, y: Tensor, m: Tensor, u: Tensor, jy: Tensor, jm: Tensor) -> Tensor:
        q = self.element_hessian(y, m, u)
        assert q.ym is not None
        # Σ_e Jyᵀ Qyy Jy + Jyᵀ Qym Jm + Jmᵀ Qymᵀ Jy over the magnets
        cross = congruence(jy, q.ym, jm)
        return congruence(jy, q.yy, jy) + cross + cross.transpose(-1, -2)
