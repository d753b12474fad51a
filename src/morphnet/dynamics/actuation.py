"""Actuation as a function of time for :func:`morphnet.dynamics.simulate.simulate`.

A profile maps per-sample times ``t (b,)`` (s) and sample indices ``index (b,)`` to actuations ``(b, n_u)``
(SI, the scene's actuation layout). :class:`Schedule` interpolates an actuation path — any path of the
tracing grammar (:mod:`morphnet.tracing.paths`: a field rotation, a ramp, a line between two actuations
such as an EPM pose or tendon tensions, a file) — linearly between sample times; repeated times make
jumps (:func:`step`). :class:`RotatingField` turns the uniform field at a frequency, exactly.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor

from morphnet.physics.scene import Scene
from morphnet.tracing.paths import PathConfig, build_path, field_columns

__all__ = ["Profile", "ProfileConfig", "RotatingField", "Schedule", "along", "build_profile", "ramp", "step"]


def _tensor(x: Tensor | np.ndarray | Sequence[float] | float, name: str) -> Tensor:
    t = torch.as_tensor(np.asarray(x, dtype=float) if not isinstance(x, Tensor) else x).to(torch.float64)
    if not bool(torch.isfinite(t).all()):
        raise ValueError(f"{name} must be finite")
    return t


class Profile:
    """Actuation of ``batch`` samples over time (``batch`` 1 broadcasts to any batch)."""

    batch: int = 1

    def __call__(self, t: Tensor, index: Tensor) -> Tensor:
        """Actuations ``(b, n_u)`` at times ``t (b,)`` of samples ``index (b,)``."""
        raise NotImplementedError

    def _rows(self, x: Tensor, index: Tensor) -> Tensor:
        return x[index] if x.shape[0] > 1 else x.expand(index.shape[0], *x.shape[1:])


class Schedule(Profile):
    """Piecewise-linear actuation through ``path (B, T, n_u)`` at ``times (T,)`` (s, non-decreasing; a time
    given twice is a jump, the later value holding from it on); held outside ``[times[0], times[-1]]``."""

    def __init__(self, path: Tensor | np.ndarray, times: Tensor | np.ndarray | Sequence[float]) -> None:
        p = _tensor(path, "actuation path")
        self.path = p[None] if p.ndim == 2 else p
        self.times = _tensor(times, "actuation times").reshape(-1)
        if self.path.ndim != 3 or self.path.shape[1] != self.times.shape[0] or self.times.shape[0] < 1:
            raise ValueError(
                f"actuation path (B, T, n_u) {tuple(self.path.shape)} and times (T,) "
                f"{tuple(self.times.shape)} must agree"
            )
        if bool((self.times[1:] < self.times[:-1]).any()):
            raise ValueError("actuation times must be non-decreasing")
        self.batch = self.path.shape[0]

    def __call__(self, t: Tensor, index: Tensor) -> Tensor:
        times = self.times.to(t.dtype)
        path = self._rows(self.path.to(t.dtype), index)
        if times.shape[0] == 1:
            return path[:, 0]
        k = (torch.searchsorted(times, t.contiguous(), right=True) - 1).clamp(0, times.shape[0] - 2)
        t0, t1 = times[k], times[k + 1]
        span = t1 - t0
        w = torch.where(span > 0, (t - t0) / torch.where(span > 0, span, 1.0), 1.0).clamp(0.0, 1.0)
        rows = torch.arange(path.shape[0])
        return path[rows, k] + w[:, None] * (path[rows, k + 1] - path[rows, k])


class RotatingField(Profile):
    """The uniform field of ``base (B, n_u)`` rotated about +y (toward +x) by ``phase + 2π f (t − start)`` for
    ``start ≤ t ≤ stop``, held before and after; ``frequency`` (Hz) a scalar or one per sample ``(B,)``."""

    def __init__(
        self,
        scene: Scene,
        base: Tensor | np.ndarray | Sequence[float],
        frequency: float | Tensor | Sequence[float],
        phase: float = 0.0,
        start: float = 0.0,
        stop: float = math.inf,
    ) -> None:
        self.frequency = _tensor(frequency, "frequency").reshape(-1)
        b = _tensor(base, "actuation base")
        self.columns = field_columns(scene)
        self.base = b.reshape(-1, scene.actuation_dim)
        for name, v in (("phase", phase), ("start", start)):
            if not math.isfinite(v):
                raise ValueError(f"{name} must be finite, got {v!r}")
        if not stop > start:
            raise ValueError(f"stop must exceed start, got {stop!r} <= {start!r}")
        self.phase, self.start, self.stop = float(phase), float(start), float(stop)
        self.batch = max(self.base.shape[0], self.frequency.shape[0])

    def angle(self, t: Tensor, index: Tensor) -> Tensor:
        """Rotation angle (rad) ``(b,)``."""
        f = self._rows(self.frequency.to(t.dtype), index)
        return self.phase + 2 * math.pi * f * (t.clamp(self.start, self.stop) - self.start)

    def __call__(self, t: Tensor, index: Tensor) -> Tensor:
        a = self.angle(t, index)
        u = self._rows(self.base.to(t.dtype), index).clone()
        ix, iz = self.columns
        bx, bz = u[:, ix].clone(), u[:, iz].clone()
        u[:, ix] = bx * torch.cos(a) + bz * torch.sin(a)
        u[:, iz] = bz * torch.cos(a) - bx * torch.sin(a)
        return u


def step(
    before: Tensor | np.ndarray | Sequence[float], after: Tensor | np.ndarray | Sequence[float], at: float
) -> Schedule:
    """A jump from ``before`` to ``after`` (each ``(n_u,)`` or ``(B, n_u)``) at time ``at`` (s)."""
    a, b = _tensor(before, "actuation before"), _tensor(after, "actuation after")
    a, b = torch.broadcast_tensors(a.reshape(-1, a.shape[-1]), b.reshape(-1, b.shape[-1]))
    if not (math.isfinite(at) and at >= 0):
        raise ValueError(f"step time must be finite and >= 0, got {at!r}")
    return Schedule(torch.stack((a, a, b), 1), [0.0, float(at), float(at)])


def ramp(
    start: Tensor | np.ndarray | Sequence[float],
    stop: Tensor | np.ndarray | Sequence[float],
    t0: float,
    t1: float,
) -> Schedule:
    """``start`` until ``t0``, linear to ``stop`` at ``t1`` (s), then held."""
    if not t1 > t0:
        raise ValueError(f"ramp end t1 must exceed t0, got {t1!r} <= {t0!r}")
    a, b = _tensor(start, "actuation start"), _tensor(stop, "actuation stop")
    a, b = torch.broadcast_tensors(a.reshape(-1, a.shape[-1]), b.reshape(-1, b.shape[-1]))
    return Schedule(torch.stack((a, b), 1), [float(t0), float(t1)])


def along(path: Tensor | np.ndarray, duration: float, start: float = 0.0) -> Schedule:
    """A tracing path ``(B, T, n_u)`` (:func:`morphnet.tracing.paths.build_path`) run through at constant
    pace in ``duration`` seconds from ``start``."""
    if not (math.isfinite(duration) and duration > 0):
        raise ValueError(f"duration must be positive, got {duration!r}")
    p = _tensor(path, "actuation path")
    p = p[None] if p.ndim == 2 else p
    return Schedule(p, start + torch.linspace(0.0, float(duration), p.shape[1], dtype=torch.float64))


@dataclass(frozen=True)
class ProfileConfig:
    """An actuation profile by kind (``morphnet-simulate``'s ``profile``).

    Attributes:
        kind: ``path`` (the tracing path of ``path`` run through in ``time`` seconds: a field rotation, a
            ramp, a line between two actuations — an EPM pose, tendon tensions —, a file), ``rotate`` (the
            uniform field turning at ``frequency``) or ``step`` (``before`` until ``at``, then ``after``).
        time: ``path``: seconds to run through the path (then held).
        frequency: ``rotate``: Hz (negative turns the other way).
        magnitude: ``rotate``: |B| (T); None = the scene's field bound.
        phase: ``rotate``: field angle at ``t = 0`` (deg from +z toward +x).
        at: ``step``: time of the jump (s).
        before, after: ``step``: actuations (lists in the scene's layout, SI); ``before`` None = zeros.
    """

    kind: str = "rotate"
    time: float = 1.0
    frequency: float = 1.0
    magnitude: float | None = None
    phase: float = 0.0
    at: float = 0.0
    before: tuple[float, ...] | None = None
    after: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        if self.kind not in ("path", "rotate", "step"):
            raise ValueError(f"profile.kind must be path, rotate or step, got {self.kind!r}")
        for name in ("time", "frequency", "phase", "at"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"profile.{name} must be finite, got {getattr(self, name)!r}")
        if self.time <= 0:
            raise ValueError(f"profile.time must be positive, got {self.time!r}")
        if self.at < 0:
            raise ValueError(f"profile.at must be >= 0, got {self.at!r}")


def build_profile(scene: Scene, cfg: ProfileConfig, path: PathConfig | None = None) -> Profile:
    """The :class:`Profile` of ``cfg`` (``path``: the tracing path of ``kind=path``)."""
    n = scene.actuation_dim

    def vector(value: Any, name: str) -> np.ndarray:
        v = np.asarray(value, dtype=float).reshape(-1)
        if v.shape != (n,):
            raise ValueError(f"profile.{name} must have {n} entries {scene.actuation_names}, got {value!r}")
        if not np.all(np.isfinite(v)):
            raise ValueError(f"profile.{name} must be finite")
        return v

    if cfg.kind == "path":
        if path is None:
            raise ValueError("profile.kind=path needs a path (the path group: rotate, ramp, line, file)")
        return along(build_path(scene, path)[0], cfg.time)
    if cfg.kind == "rotate":
        magnitude = cfg.magnitude if cfg.magnitude is not None else scene.field_max
        if magnitude is None:
            raise ValueError("profile.magnitude: the scene's field is unbounded; give |B| (T)")
        base = np.zeros(n)
        base[field_columns(scene)[1]] = float(magnitude)
        return RotatingField(scene, base, cfg.frequency, phase=math.radians(cfg.phase))
    if cfg.after is None:
        raise ValueError(f"profile.after: missing value (a list of {n} numbers {scene.actuation_names})")
    before = np.zeros(n) if cfg.before is None else vector(cfg.before, "before")
    return step(before, vector(cfg.after, "after"), cfg.at)
