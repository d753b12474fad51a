"""Admissible actuation sets: a box (``scene.bounds`` or a target's own) intersected with the field ball
``|B| ≤ field_max`` of a uniform-field scene; tensions ≥ 0 come from the tendon's box.

The optimisers work in scaled coordinates ``x = u / scale`` (``scale`` = the largest finite bound of each
component, else ``field_max``, else 1), so that one step length means the same for every actuation.
A dipole-field EPM position closer than ``min_distance`` to the base is pushed out radially after the
convex projection (that set is not convex; the push is a heuristic, re-checked by the scene).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from scipy.stats import qmc
from torch import Tensor

from morphnet.physics.linalg import mv
from morphnet.physics.scene import Scene

__all__ = ["FeasibleSet", "random_actuations"]


@dataclass
class FeasibleSet:
    """Per-pair admissible sets in scaled coordinates (all tensors have the pair axis first).

    Attributes:
        lower, upper: ``(P, n_u)`` scaled box (±inf allowed).
        radius: ``(P,)`` scaled ball radius of the field components (inf: no ball).
        ball: columns of the uniform field, or None.
        scale: ``(n_u,)`` actuation scale (SI per unit of x).
        epm: ``(position columns, min_distance in m)`` of a dipole field, or None.
    """

    lower: Tensor
    upper: Tensor
    radius: Tensor
    ball: slice | None
    scale: Tensor
    epm: tuple[slice, float] | None = None

    @staticmethod
    def scene_scale(scene: Scene) -> np.ndarray:
        lo, hi = scene.bounds
        big = np.maximum(np.abs(lo), np.abs(hi))
        fmax = scene.field_max
        fallback = fmax if fmax is not None else 1.0
        scale = np.where(np.isfinite(big) & (big > 0), big, fallback)
        ball = scene.actuation_slices().get("UniformField")
        if ball is not None and fmax is not None:
            scale[ball] = fmax
        return scale

    @classmethod
    def build(
        cls,
        scene: Scene,
        lower: np.ndarray,
        upper: np.ndarray,
        field_max: np.ndarray,
        dtype: torch.dtype = torch.float64,
    ) -> FeasibleSet:
        """Sets from SI boxes ``(P, n_u)`` and field bounds ``(P,)`` (inf = none)."""
        scale = cls.scene_scale(scene)
        ball = scene.actuation_slices().get("UniformField")
        epm = None
        slices = scene.actuation_slices()
        if "DipoleField" in slices:
            from morphnet.physics.loads.field import DipoleField

            load = next(ld for ld in scene.loads if isinstance(ld, DipoleField))
            sl = slices["DipoleField"]
            n = (sl.stop - sl.start) // 2
            pos = slice(sl.start, sl.start + n)
            if load.min_distance > 0:
                epm = (pos, float(load.min_distance))
        return cls(
            lower=torch.as_tensor(lower / scale, dtype=dtype),
            upper=torch.as_tensor(upper / scale, dtype=dtype),
            radius=torch.as_tensor(
                field_max / (scale[ball].max() if ball is not None else 1.0), dtype=dtype
            ).reshape(-1),
            ball=ball,
            scale=torch.as_tensor(scale, dtype=dtype),
            epm=epm,
        )

    def select(self, index: Tensor) -> FeasibleSet:
        return FeasibleSet(
            self.lower[index], self.upper[index], self.radius[index], self.ball, self.scale, self.epm
        )

    @property
    def has_ball(self) -> Tensor:
        return torch.isfinite(self.radius) & (self.ball is not None)

    def to_u(self, x: Tensor) -> Tensor:
        return x * self.scale

    def to_x(self, u: Tensor) -> Tensor:
        return u / self.scale

    # ------------------------------------------------------------------ projection
    def _ball_project(self, x: Tensor) -> Tensor:
        if self.ball is None:
            return x
        xb = x[:, self.ball]
        r = torch.linalg.vector_norm(xb, dim=-1, keepdim=True)
        factor = torch.where(r > self.radius[:, None], self.radius[:, None] / r.clamp_min(1e-300), 1.0)
        out = x.clone()
        out[:, self.ball] = xb * factor
        return out

    def project(self, x: Tensor, iterations: int = 80) -> Tensor:
        """Euclidean projection onto box ∩ ball.

        The ball constraint's multiplier ``μ ≥ 0`` makes the problem separable:
        ``x(μ) = clip(y_B / (1 + μ), lo, hi)`` on the field columns (plain clipping elsewhere), and
        ``|x(μ)|`` decreases in ``μ``; ``μ = 0`` if the clipped point is inside the ball, else the root
        of ``|x(μ)| = R`` by bisection on ``log μ`` (exact up to round-off).
        """
        out = torch.maximum(torch.minimum(x, self.upper), self.lower)
        if self.ball is not None and bool(torch.isfinite(self.radius).any()):
            yb = x[:, self.ball]
            lo, hi = self.lower[:, self.ball], self.upper[:, self.ball]
            r = self.radius[:, None]

            def at(mu: Tensor) -> Tensor:
                return torch.maximum(torch.minimum(yb / (1 + mu), hi), lo)

            outside = torch.linalg.vector_norm(out[:, self.ball], dim=-1) > self.radius * (1 + 1e-15)
            if bool(outside.any()):
                a = torch.full_like(self.radius, -40.0)[:, None]  # log μ bracket
                b = torch.full_like(self.radius, 40.0)[:, None]
                for _ in range(iterations):
                    mid = 0.5 * (a + b)
                    big = torch.linalg.vector_norm(at(torch.exp(mid)), dim=-1, keepdim=True) > r
                    a = torch.where(big, mid, a)
                    b = torch.where(big, b, mid)
                xb = at(torch.exp(b))
                out[:, self.ball] = torch.where(outside[:, None], xb, out[:, self.ball])
        if self.epm is not None:
            pos, dmin = self.epm
            up = out[:, pos] * self.scale[pos]
            r = torch.linalg.vector_norm(up, dim=-1, keepdim=True)
            push = torch.where(r < dmin, dmin * (1 + 1e-9) / r.clamp_min(1e-300), 1.0)
            out[:, pos] = up * push / self.scale[pos]
            out = torch.maximum(torch.minimum(out, self.upper), self.lower)
        return out

    def contains(self, x: Tensor, tol: float = 1e-9) -> Tensor:
        ok = ((x >= self.lower - tol) & (x <= self.upper + tol)).all(-1)
        if self.ball is not None:
            ok &= torch.linalg.vector_norm(x[:, self.ball], dim=-1) <= self.radius * (1 + tol) + tol
        return ok

    # ------------------------------------------------------------------ active set
    def free_projector(self, x: Tensor, g: Tensor, tol: float = 1e-9) -> Tensor:
        """Projector ``(P, n, n)`` onto the directions not blocked by an active constraint.

        A box face is active where ``x`` is on it and ``−g`` points out; the ball is active where
        ``|x_B| ≥ R`` and ``−g`` points out radially. Fixed components (``lower == upper``) are always
        removed.
        """
        n = x.shape[1]
        at_lo = (x <= self.lower + tol) & (g > 0)
        at_hi = (x >= self.upper - tol) & (g < 0)
        fixed = (self.upper - self.lower) <= tol
        free = ~(at_lo | at_hi | fixed)
        proj = torch.diag_embed(free.to(x.dtype))
        if self.ball is not None:
            xb = torch.zeros_like(x)
            xb[:, self.ball] = x[:, self.ball]
            r = torch.linalg.vector_norm(xb, dim=-1)
            active = torch.isfinite(self.radius) & (r >= self.radius * (1 - 1e-7)) & ((g * xb).sum(-1) < 0)
            m = mv(proj, xb)
            mn = torch.linalg.vector_norm(m, dim=-1)
            use = active & (mn > 1e-12 * r.clamp_min(1e-300))
            m = m / mn.clamp_min(1e-300)[:, None]
            proj = proj - use[:, None, None] * (m[:, :, None] * m[:, None, :])
        del n
        return proj

    # ------------------------------------------------------------------ sampling
    def sample(self, n: int, seed: int, index: int = 0, sobol: bool = True) -> Tensor:
        """``n`` scaled samples in the set of pair ``index`` (Sobol or uniform, rejection for the ball)."""
        lo = self.lower[index].cpu().numpy()
        hi = self.upper[index].cpu().numpy()
        lo_s = np.where(np.isfinite(lo), lo, -1.0)
        hi_s = np.where(np.isfinite(hi), hi, 1.0)
        if self.ball is not None and math.isfinite(float(self.radius[index])):
            r = float(self.radius[index])
            lo_s[self.ball] = np.maximum(lo_s[self.ball], -r)
            hi_s[self.ball] = np.minimum(hi_s[self.ball], r)
        d = lo.size
        out: list[np.ndarray] = []
        have = 0
        rounds = 0
        engine = qmc.Sobol(d, scramble=True, seed=seed) if sobol else None
        rng = np.random.default_rng(seed)
        while have < n and rounds < 64:
            m = max(2 * n, 64)
            if engine is not None:
                m = 1 << math.ceil(math.log2(m))
                unit = engine.random(m)
            else:
                unit = rng.uniform(size=(m, d))
            x = lo_s + unit * (hi_s - lo_s)
            xt = torch.as_tensor(x, dtype=self.lower.dtype)
            sub = self.select(torch.full((m,), index, dtype=torch.long))
            ok = sub.contains(xt).numpy()
            out.append(x[ok])
            have += int(ok.sum())
            rounds += 1
        if have < n:
            raise ValueError("could not sample the admissible actuation set (empty or very thin)")
        return torch.as_tensor(np.concatenate(out)[:n], dtype=self.lower.dtype)


def random_actuations(
    lower: np.ndarray, upper: np.ndarray, field_max: float | None, n: int, rng: np.random.Generator
) -> np.ndarray:
    """Uniform samples in the actuation box, or in the ball ``|B| ≤ field_max`` for a field scene."""
    if field_max is not None and lower.size in (2, 3):
        d = rng.normal(size=(n, lower.size))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        return d * field_max * rng.uniform(size=(n, 1)) ** (1 / lower.size)
    if not (np.all(np.isfinite(lower)) and np.all(np.isfinite(upper))):
        raise ValueError("the scene's actuation bounds must be finite to sample it")
    return rng.uniform(lower, upper, size=(n, lower.size))
