"""Actuation paths for :func:`morphnet.tracing.trace.trace`: field rotations, ramps and straight lines.

A path is a tensor ``(B, T, n_u)`` of actuations (SI) in the scene's actuation layout; the trace
interpolates linearly between consecutive samples. Field angles are measured in the x–z plane from +z
toward +x (``B = |B| (sin φ, ·, cos φ)``), as everywhere in morphnet.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
import torch
from torch import Tensor

if TYPE_CHECKING:
    from morphnet.physics.scene import Scene

__all__ = ["actuation_grid", "field", "field_columns", "line", "reverse", "rotated", "sweep_rows"]


def field_columns(scene: Scene) -> tuple[int, int]:
    """Actuation columns of the uniform field's x and z components.

    Raises:
        ValueError: the scene has no uniform field.
    """
    cols = scene.actuation_slices().get("UniformField")
    if cols is None:
        raise ValueError(f"scene {scene.name!r} has no uniform field to rotate or ramp")
    return cols.start, cols.stop - 1


def rotated(scene: Scene, u: Tensor | np.ndarray, angles: Tensor | np.ndarray) -> Tensor:
    """The field of every actuation ``u (B, n_u)`` rotated about +y by each of ``angles (T,)`` (rad,
    toward +x): ``(B, T, n_u)``; the other columns are kept."""
    base = torch.as_tensor(np.asarray(u, dtype=float) if not isinstance(u, Tensor) else u)
    base = base.reshape(-1, scene.actuation_dim).to(torch.float64)
    a = torch.as_tensor(np.asarray(angles, dtype=float) if not isinstance(angles, Tensor) else angles)
    a = a.to(base.dtype).reshape(1, -1)
    ix, iz = field_columns(scene)
    bx, bz = base[:, ix : ix + 1], base[:, iz : iz + 1]
    out = base[:, None, :].repeat(1, a.shape[1], 1)
    out[..., ix] = bx * torch.cos(a) + bz * torch.sin(a)
    out[..., iz] = bz * torch.cos(a) - bx * torch.sin(a)
    return out


def field(scene: Scene, magnitude: float, angle: float) -> np.ndarray:
    """The actuation ``(n_u,)`` of a uniform field of ``magnitude`` (T) at ``angle`` (rad) from +z toward +x
    (other columns zero)."""
    ix, iz = field_columns(scene)
    u = np.zeros(scene.actuation_dim)
    u[ix], u[iz] = magnitude * math.sin(angle), magnitude * math.cos(angle)
    return u


def line(start: Tensor | np.ndarray, stop: Tensor | np.ndarray, steps: int) -> Tensor:
    """``steps`` equal steps from ``start`` to ``stop`` (each ``(n_u,)`` or ``(B, n_u)``):
    ``(B, steps + 1, n_u)``."""
    if int(steps) < 1:
        raise ValueError(f"steps must be >= 1, got {steps!r}")
    a = torch.as_tensor(np.asarray(start, dtype=float)).reshape(-1, np.shape(start)[-1])
    b = torch.as_tensor(np.asarray(stop, dtype=float)).reshape(-1, np.shape(stop)[-1])
    lam = torch.linspace(0.0, 1.0, int(steps) + 1, dtype=torch.float64)[None, :, None]
    return a[:, None, :] + lam * (b - a)[:, None, :]


def reverse(path: Tensor, times: int = 1) -> Tensor:
    """``path (B, T, n_u)`` followed by ``times`` alternating passes back and forth (shared end samples
    once): ``times = 1`` gives there and back."""
    parts = [path]
    for k in range(int(times)):
        parts.append((path.flip(1) if k % 2 == 0 else path)[:, 1:])
    return torch.cat(parts, dim=1)


def sweep_rows(grid: Tensor | np.ndarray, turns: int) -> tuple[Tensor, int, bool]:
    """One path per row of an actuation grid ``(n_y, n_x, n_u)``: along the row and back.

    A closed row (first and last sample equal, e.g. a field angle from −180° to 180°) is a loop, swept
    ``turns`` times up and then ``turns`` times down; an open row once up and once down.

    Returns:
        ``(paths (n_y, T, n_u), up_end, closed)``: the grid's row is ``path[:, up_end − (n_x − 1) :
        up_end + 1]`` on the last pass up and ``path[:, -n_x:]`` reversed on the last pass down.
    """
    g = torch.as_tensor(np.asarray(grid, dtype=float) if not isinstance(grid, Tensor) else grid)
    if g.ndim != 3 or g.shape[1] < 2:
        raise ValueError(f"grid must have shape (n_y, n_x >= 2, n_u), got {tuple(g.shape)}")
    closed = bool(torch.allclose(g[:, 0], g[:, -1], rtol=1e-9, atol=1e-12))
    n = int(turns) if closed else 1
    if n < 1:
        raise ValueError(f"turns must be >= 1, got {turns!r}")
    up = torch.cat([g] + [g[:, 1:]] * (n - 1), dim=1)
    down = torch.cat([g.flip(1)[:, 1:]] * n, dim=1)
    return torch.cat([up, down], dim=1), up.shape[1] - 1, closed


def actuation_grid(scene: Scene, nx: int, ny: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, str, str]:
    """A 2-D grid of actuations: field angle × magnitude in the x–z plane for a uniform-field scene,
    else the first two actuation components over their bounds (the others at mid-range).

    Returns:
        ``(u (ny·nx, n_u), x (nx,), y (ny,), xlabel, ylabel)``.
    """
    lower, upper = scene.bounds
    if scene.field_max is not None and "UniformField" in scene.actuation_slices():
        angle = np.linspace(-math.pi, math.pi, nx)
        magnitude = np.linspace(scene.field_max / ny, scene.field_max, ny)
        a, m = np.meshgrid(angle, magnitude)
        u = np.zeros((a.size, scene.actuation_dim))
        cols = scene.actuation_slices()["UniformField"]
        start = cols.start
        u[:, start] = (m * np.sin(a)).ravel()
        u[:, cols.stop - 1] = (m * np.cos(a)).ravel()
        return u, np.degrees(angle), magnitude * 1e3, "field angle from +z (deg)", "|B| (mT)"
    if not (np.all(np.isfinite(lower)) and np.all(np.isfinite(upper))):
        raise ValueError("the scene's actuation bounds must be finite for a class map")
    x = np.linspace(lower[0], upper[0], nx)
    y = np.linspace(lower[1], upper[1], ny)
    gx, gy = np.meshgrid(x, y)
    u = np.tile((lower + upper) / 2, (gx.size, 1))
    u[:, 0], u[:, 1] = gx.ravel(), gy.ravel()
    return u, x, y, scene.actuation_names[0], scene.actuation_names[1]
