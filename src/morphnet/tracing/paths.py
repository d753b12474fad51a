"""Actuation paths for :func:`morphnet.tracing.trace.trace`: field rotations, ramps and straight lines,
and paths read from files (:func:`read_path`, :func:`build_path` of a :class:`PathConfig`).

A path is a tensor ``(B, T, n_u)`` of actuations (SI) in the scene's actuation layout; the trace
interpolates linearly between consecutive samples. Field angles are measured in the x–z plane from +z
toward +x (``B = |B| (sin φ, ·, cos φ)``), as everywhere in morphnet.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch import Tensor

from morphnet.data.tables import check_values, read_csv, read_h5, read_npy, split_groups

if TYPE_CHECKING:
    from morphnet.physics.scene import Scene

__all__ = [
    "PathConfig",
    "actuation_grid",
    "build_path",
    "field",
    "field_columns",
    "line",
    "read_path",
    "reverse",
    "rotated",
    "sweep_rows",
]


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


# ------------------------------------------------------------------------------------------ configured
@dataclass(frozen=True)
class PathConfig:
    """A path by kind: ``rotate`` (field angle at fixed |B|), ``ramp`` (from zero to an actuation),
    ``line`` (between two actuations) or ``file`` (:func:`read_path`).

    Attributes:
        kind: ``rotate``, ``ramp``, ``line`` or ``file``.
        magnitude: |B| (T) of ``rotate``/``ramp``; None = the scene's field bound.
        start, stop: ``rotate``: field angles (deg from +z toward +x); ``line``: actuations; ``ramp``:
            ``stop`` is the end actuation (replacing ``angle`` and ``magnitude``).
        angle: ``ramp``: the field direction (deg).
        steps: samples after the first.
        back: then back to the start.
        file: the input file of ``kind=file``.
        columns: ``kind=file``: the actuation name of each column of a CSV file without a header line.
        allow_mismatch: ``kind=file``: accept an ``.h5`` recording another scene (other physics) than the
            one traced, for a deliberate transfer study (reported); refused otherwise.
    """

    kind: str = "rotate"
    magnitude: float | None = None
    start: float | tuple[float, ...] | None = None
    stop: float | tuple[float, ...] | None = None
    angle: float = 90.0
    steps: int = 360
    back: bool = True
    file: str | None = None
    columns: tuple[str, ...] | None = None
    allow_mismatch: bool = False

    def __post_init__(self) -> None:
        if self.kind not in ("rotate", "ramp", "line", "file"):
            raise ValueError(f"path.kind must be rotate, ramp, line or file, got {self.kind!r}")
        if self.steps < 1:
            raise ValueError(f"path.steps must be >= 1, got {self.steps}")


def _vector(scene: Scene, value: Any, name: str) -> np.ndarray:
    if value is None:
        raise ValueError(f"{name}: missing value (a list of {scene.actuation_dim} numbers)")
    v = np.asarray(value, dtype=float).reshape(-1)
    if v.shape != (scene.actuation_dim,):
        raise ValueError(
            f"{name} must have {scene.actuation_dim} entries {scene.actuation_names}, got {value!r}"
        )
    return v


def build_path(
    scene: Scene,
    cfg: PathConfig,
    scene_config: Mapping[str, Any] | str | None = None,
    notes: list[str] | None = None,
) -> tuple[Tensor, np.ndarray, str]:
    """The path ``(B, T, n_u)`` of ``cfg``, its abscissa for the figures ``(T,)`` and the abscissa's label.

    ``scene_config``: the scene's config, which the scene a path file records must match (:func:`read_path`);
    ``notes``: the notes of that check are appended (an accepted mismatch, an identity not recorded).
    """
    if cfg.kind == "file":
        if not cfg.file:
            raise ValueError("path.file: missing value (path=file path.file=FILE)")
        data = read_path(
            cfg.file,
            scene,
            columns=cfg.columns,
            scene_config=scene_config,
            allow_mismatch=cfg.allow_mismatch,
            notes=notes,
        )
        return data, np.arange(data.shape[1], dtype=float), "sample"
    n = int(cfg.steps)
    if cfg.kind == "rotate":
        field_columns(scene)
        magnitude = cfg.magnitude if cfg.magnitude is not None else scene.field_max
        if magnitude is None:
            raise ValueError("path.magnitude: the scene's field is unbounded; give |B| (T)")
        start = 0.0 if cfg.start is None else float(cfg.start)  # type: ignore[arg-type]
        stop = 360.0 if cfg.stop is None else float(cfg.stop)  # type: ignore[arg-type]
        base = np.zeros(scene.actuation_dim)
        base[field_columns(scene)[1]] = float(magnitude)
        angles = np.radians(np.linspace(start, stop, n + 1))
        p = rotated(scene, base, angles)
        x, label = np.degrees(angles), "field angle from +z (deg)"
    elif cfg.kind == "ramp":
        if cfg.stop is not None:
            end = _vector(scene, cfg.stop, "path.stop")
        else:
            ix, iz = field_columns(scene)
            magnitude = cfg.magnitude if cfg.magnitude is not None else scene.field_max
            if magnitude is None:
                raise ValueError("path.magnitude: the scene's field is unbounded; give |B| (T) or path.stop")
            end = np.zeros(scene.actuation_dim)
            end[ix], end[iz] = (
                magnitude * math.sin(math.radians(cfg.angle)),
                magnitude * math.cos(math.radians(cfg.angle)),
            )
        p = line(np.zeros(scene.actuation_dim), end, n)
        x, label = np.linspace(0.0, 1.0, n + 1), "ramp λ (u = λ · u_end)"
    else:
        p = line(_vector(scene, cfg.start, "path.start"), _vector(scene, cfg.stop, "path.stop"), n)
        x, label = np.linspace(0.0, 1.0, n + 1), "λ along the line"
    if cfg.back:  # the abscissa keeps increasing on the way back
        p = reverse(p)
        x = np.r_[x, 2 * x[-1] - x[::-1][1:]]
    return p, x, label


# ------------------------------------------------------------------------------------------ files
def read_path(
    file: str | Path,
    scene: Scene,
    *,
    where: str = "path.file",
    columns: Sequence[str] | None = None,
    scene_config: Mapping[str, Any] | str | None = None,
    allow_mismatch: bool = False,
    notes: list[str] | None = None,
) -> Tensor:
    """A path ``(B, T, n_u)`` float64 from a file, read by meaning:

    * ``.npy``: ``(T, n_u)`` or ``(B, T, n_u)`` in the scene's actuation order, or a structured array with a
      field per actuation name;
    * ``.csv``: a header naming the actuation columns (any order, other columns ignored; ``columns`` gives
      the names of a file without one) and an optional ``path`` column numbering the paths of a batch
      (rows of one path consecutive or not, in their order; all paths of equal length);
    * ``.h5``: a ``path`` (a morphnet-trace file) or ``actuation`` (a morphnet dataset, one path through its
      samples) dataset; the scene the file records must be the scene traced (its name, its config where
      both are known: ``scene_config``, and its physics identity: :func:`check_file_scene`), unless
      ``allow_mismatch`` (the note is appended to ``notes``).

    Every path needs at least two samples; a non-finite or out-of-range value is refused naming the file,
    the actuation and the sample.
    """
    p = Path(file)
    names = list(scene.actuation_names)
    n = len(names)
    suffix = p.suffix.lower()
    shape = f"(T, {n}) or (B, T, {n})"
    if suffix == ".npy":
        arr = read_npy(
            p, names, where=where, ndims=(2, 3), shape=shape, what="actuation", rows=("path", "step")
        )
    elif suffix == ".csv":
        table = read_csv(
            p, names, where=where, group="path", order=columns, order_key="path.columns", what="actuation"
        )
        parts = split_groups(table)
        lengths = sorted({len(part) for part in parts})
        if len(lengths) > 1:
            raise ValueError(
                f"{where}: {p}: the paths (column 'path') have unequal lengths {lengths}; a batch of paths "
                "needs one length"
            )
        arr = np.stack(parts)
    elif suffix in (".h5", ".hdf5"):
        data, attrs = read_h5(p, ["path", "actuation"], where=where)
        key = "path" if "path" in data else "actuation" if "actuation" in data else None
        if key is None:
            raise ValueError(f"{where}: {p} has no 'path' or 'actuation' dataset")
        note = check_file_scene(
            attrs, scene, scene_config, where=f"{where}: {p}", allow_mismatch=allow_mismatch
        )
        if note is not None and notes is not None:
            notes.append(note)
        arr = np.asarray(data[key])
        if arr.dtype.kind not in "iuf" or arr.ndim not in (2, 3) or arr.shape[-1] != n:
            raise ValueError(
                f"{where}: {p}: dataset {key!r} must be {shape} numbers, got {arr.dtype} {arr.shape}"
            )
        arr = arr.astype(np.float64)
        check_values(arr, names, where=f"{where}: {p}", what="actuation", rows=("path", "step"))
    else:
        raise ValueError(f"{where}: unknown suffix {p.suffix!r} (.npy, .csv, .h5)")
    arr = arr[None] if arr.ndim == 2 else arr
    if arr.shape[1] < 2:
        raise ValueError(f"{where}: {p}: a path needs at least 2 samples (one step), got {arr.shape[1]}")
    return torch.as_tensor(arr, dtype=torch.float64)


def check_file_scene(
    attrs: Mapping[str, Any],
    scene: Scene,
    scene_config: Mapping[str, Any] | str | None,
    *,
    where: str,
    allow_mismatch: bool = False,
) -> str | None:
    """Refuse a file whose root attributes record another scene than ``scene``: another name (``scene``
    attribute) or, where the file stores its config (``config``: YAML with a ``scene`` mapping) and
    ``scene_config`` is given, another value of a scene setting (naming the first that differs), or another
    physics identity (:mod:`morphnet.morphology.identity`: recorded by datasets and trace files, else
    recomputed from the stored scene config). ``allow_mismatch``: only the physics is compared, and a
    mismatch is accepted; returns the note of an accepted mismatch (or of an identity recomputed from an
    older file's config), else None."""
    import yaml

    from morphnet.morphology.identity import compare, recorded_identity
    from morphnet.physics.config import load_scene_config
    from morphnet.physics.identity import first_difference, scene_identity

    recorded, here = recorded_identity(attrs), {"scene": scene_identity(scene)}
    known = recorded.part("scene")
    physics = functools.partial(
        compare,
        recorded,
        here,
        part="scene",
        what=where,
        recorded_as="in the file",
        allow_mismatch=allow_mismatch,
    )
    if allow_mismatch or (known is not None and first_difference(known, here) is None):
        return None if known is None else physics()  # the same physics under another name is the same

    stored_cfg: Any = None
    text = attrs.get("config")
    if isinstance(text, str):
        try:
            stored_cfg = (yaml.safe_load(text) or {}).get("scene")
        except (yaml.YAMLError, AttributeError):
            stored_cfg = None
    stored_name = attrs.get("scene")
    if stored_name is None and isinstance(stored_cfg, Mapping):
        stored_name = stored_cfg.get("name")
    if isinstance(stored_cfg, str):
        stored_name, stored_cfg = stored_name or stored_cfg, None
    if stored_name is not None and str(stored_name) != scene.name:
        raise ValueError(
            f"{where} records scene {str(stored_name)!r}, not the scene traced ({scene.name!r}): give "
            f"scene={stored_name} to trace it with its own scene"
        )
    if scene_config is None or not isinstance(stored_cfg, Mapping):
        return None if known is None else physics()
    requested = load_scene_config(scene_config) if isinstance(scene_config, str) else scene_config
    diff = _first_difference(_flat(stored_cfg, "scene"), _flat(requested, "scene"))
    if diff is not None:
        key, a, b = diff
        raise ValueError(
            f"{where} records another {scene.name!r} scene: {key} is {a!r} there, {b!r} here (trace it with "
            "the scene it was written for, or write the path to a .npy or .csv file)"
        )
    return None if known is None else physics()


def _flat(data: Any, prefix: str) -> dict[str, Any]:
    if isinstance(data, Mapping):
        out: dict[str, Any] = {}
        for k, v in data.items():
            out.update(_flat(v, f"{prefix}.{k}"))
        return out
    if isinstance(data, list | tuple):
        out = {f"{prefix}.length": len(data)}
        for i, v in enumerate(data):
            out.update(_flat(v, f"{prefix}[{i}]"))
        return out
    return {prefix: data}


def _same(a: Any, b: Any) -> bool:
    numbers = (int, float)
    if (
        isinstance(a, numbers)
        and isinstance(b, numbers)
        and not isinstance(a, bool)
        and not isinstance(b, bool)
    ):
        return float(a) == float(b)
    return bool(a == b)


def _first_difference(a: Mapping[str, Any], b: Mapping[str, Any]) -> tuple[str, Any, Any] | None:
    """The first key whose values differ (a null and an absent key are alike)."""
    for key in [*a, *(k for k in b if k not in a)]:
        x, y = a.get(key), b.get(key)
        if not _same(x, y):
            return key, x, y
    return None
