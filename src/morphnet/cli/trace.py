"""``morphnet-trace``: equilibria and Morse classes along an actuation path, with snap-throughs, pitchforks
and the scene's hysteresis map.

Examples::

    morphnet-trace scene=tip_magnet_planar path=rotate path.magnitude=0.02
    morphnet-trace path=ramp path.angle=150 path.magnitude=0.06
    morphnet-trace path=line 'path.start=[0, 0.02]' 'path.stop=[0.03, -0.02]'
    morphnet-trace path=file path.file=u.npy format=npz

Writes ``trace.h5`` (or ``trace.npz``) and PNG figures into the Hydra run directory.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml
from omegaconf import DictConfig

from morphnet.cli.common import hydra_entry
from morphnet.morphology import morse
from morphnet.physics.equilibrium import SolverOptions
from morphnet.physics.scene import Scene
from morphnet.tracing.paths import field_columns, line, reverse, rotated
from morphnet.tracing.trace import Event, Trace, TraceOptions, trace
from morphnet.util.hydra import plain_config, torch_dtype
from morphnet.util.options import check_choices, from_mapping

__all__ = ["TraceApp", "build_path", "main", "run", "save"]

TRACE_FORMAT = "morphnet-trace"


# ------------------------------------------------------------------------------------------ schema
@dataclass(frozen=True)
class PathConfig:
    """The ``path`` group: ``rotate`` (field angle at fixed |B|), ``ramp`` (from zero to an actuation),
    ``line`` (between two actuations) or ``file`` (``.npy``, ``.csv`` or ``.h5`` with a ``path`` or
    ``actuation`` dataset, ``(T, n_u)`` or ``(B, T, n_u)``, SI).

    Attributes:
        kind: ``rotate``, ``ramp``, ``line`` or ``file``.
        magnitude: |B| (T) of ``rotate``/``ramp``; None = the scene's field bound.
        start, stop: ``rotate``: field angles (deg from +z toward +x); ``line``: actuations; ``ramp``:
            ``stop`` is the end actuation (replacing ``angle`` and ``magnitude``).
        angle: ``ramp``: the field direction (deg).
        steps: samples after the first.
        back: then back to the start.
        file: the input file of ``kind=file``.
    """

    kind: str = "rotate"
    magnitude: float | None = None
    start: float | tuple[float, ...] | None = None
    stop: float | tuple[float, ...] | None = None
    angle: float = 90.0
    steps: int = 360
    back: bool = True
    file: str | None = None


@dataclass(frozen=True)
class HysteresisConfig:
    """``hysteresis``: the scene's map over ``grid`` (field angle × |B|, or the first two actuations)."""

    enabled: bool = True
    nx: int = 73
    ny: int = 16
    turns: int = 2


@dataclass(frozen=True)
class TraceApp:
    """The resolved ``morphnet-trace`` config (``conf/trace.yaml``)."""

    scene: str | dict[str, Any]
    path: PathConfig
    solver: dict[str, Any] = field(default_factory=dict)
    trace: dict[str, Any] = field(default_factory=dict)
    strategies: tuple[str, ...] = ("initial",)
    hysteresis: HysteresisConfig = field(default_factory=HysteresisConfig)
    format: str = "h5"
    out: str = "trace"
    plot: bool = True
    plot_path: int = 0
    device: str = "cpu"
    dtype: str = "float64"
    threads: int = 1

    def __post_init__(self) -> None:
        if self.format not in ("h5", "npz"):
            raise ValueError(f"format must be h5 or npz, got {self.format!r}")
        check_choices(self.strategies, morse.STRATEGIES, "strategies", "strategy")
        if self.path.kind not in ("rotate", "ramp", "line", "file"):
            raise ValueError(f"path.kind must be rotate, ramp, line or file, got {self.path.kind!r}")
        if self.path.steps < 1:
            raise ValueError(f"path.steps must be >= 1, got {self.path.steps}")
        if self.threads < 1:
            raise ValueError(f"threads must be >= 1, got {self.threads}")
        h = self.hysteresis
        if h.nx < 2 or h.ny < 1 or h.turns < 1:
            raise ValueError("hysteresis: need nx >= 2, ny >= 1 and turns >= 1")


# ------------------------------------------------------------------------------------------ paths
def _vector(scene: Scene, value: Any, name: str) -> np.ndarray:
    if value is None:
        raise ValueError(f"{name}: missing value (a list of {scene.actuation_dim} numbers)")
    v = np.asarray(value, dtype=float).reshape(-1)
    if v.shape != (scene.actuation_dim,):
        raise ValueError(
            f"{name} must have {scene.actuation_dim} entries {scene.actuation_names}, got {value!r}"
        )
    return v


def _read_path_file(name: str) -> np.ndarray:
    p = Path(name)
    if not p.is_file():
        raise ValueError(f"path.file: {p} does not exist")
    if p.suffix == ".npy":
        return np.load(p, allow_pickle=False)
    if p.suffix == ".csv":
        return np.loadtxt(p, delimiter=",", ndmin=2)
    if p.suffix in (".h5", ".hdf5"):
        import h5py

        with h5py.File(p, "r") as f:
            for key in ("path", "actuation"):
                if key in f:
                    return np.asarray(f[key])
        raise ValueError(f"path.file: {p} has no 'path' or 'actuation' dataset")
    raise ValueError(f"path.file: unknown suffix {p.suffix!r} (.npy, .csv, .h5)")


def build_path(scene: Scene, cfg: PathConfig) -> tuple[torch.Tensor, np.ndarray, str]:
    """The path ``(B, T, n_u)``, its abscissa for the figures ``(T,)`` and the abscissa's label."""
    if cfg.kind == "file":
        if not cfg.file:
            raise ValueError("path.file: missing value (path=file path.file=FILE)")
        data = torch.as_tensor(_read_path_file(cfg.file), dtype=torch.float64)
        data = data[None] if data.ndim == 2 else data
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


# ------------------------------------------------------------------------------------------ output
def arrays(tr: Trace, strategies: tuple[str, ...]) -> dict[str, np.ndarray]:
    """Every field of a trace, its labels per strategy and its event log, as numpy arrays."""
    out: dict[str, np.ndarray] = {}
    for name in (
        "path",
        "theta",
        "positions",
        "tangents",
        "energy",
        "min_eigenvalue",
        "stable",
        "status",
        "jumped",
        "fold_parameter",
        "symmetry_breaking",
        "bifurcation_parameter",
        "substeps",
        "iterations",
    ):
        out[name] = getattr(tr, name).cpu().numpy()
    for s in strategies:
        res = tr.labels(s)
        out[f"labels/{s}"] = res.count.numpy().astype(np.int16)
        out[f"margins/{s}"] = res.margin.numpy().astype(np.float32)
        out[f"ambiguous/{s}"] = res.ambiguous.numpy()
    ev = tr.events
    for name in ("path", "step", "parameter", "kind", "actuation", "theta_before", "theta_after"):
        out[f"events/{name}"] = getattr(ev, name).cpu().numpy()
    return out


def save(target: Path, data: dict[str, np.ndarray], attrs: dict[str, Any]) -> Path:
    """Write ``data`` (one dataset per key, ``/`` nests groups) and ``attrs`` to HDF5 or npz (by suffix),
    through a temporary name."""
    tmp = target.with_name(f".{target.name}.tmp")
    if target.suffix == ".npz":
        payload: dict[str, Any] = {
            "__attrs__": np.frombuffer(json.dumps(attrs).encode(), dtype=np.uint8),
            **data,
        }
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, **payload)
    else:
        import h5py

        with h5py.File(tmp, "w") as f:
            for k, v in data.items():
                f.create_dataset(k, data=v, compression="gzip" if v.size > 1024 else None)
            for k, v in attrs.items():
                f.attrs[k] = v if isinstance(v, (str, int, float)) else json.dumps(v)
    tmp.replace(target)
    return target


# ------------------------------------------------------------------------------------------ app
def config_from_hydra(cfg: DictConfig) -> TraceApp:
    """Typed app config from the composed Hydra config (missing or unknown keys are errors)."""
    return from_mapping(TraceApp, plain_config(cfg), "")


def run(cfg: DictConfig) -> dict[str, Any]:
    """Trace the configured path, write the file and the figures; returns the trace's summary."""
    from hydra.core.hydra_config import HydraConfig

    app = config_from_hydra(cfg)
    torch.set_num_threads(app.threads)
    dtype = torch_dtype(app.dtype)
    scene = Scene.from_config(app.scene)
    solver = SolverOptions.from_mapping(app.solver, dtype, app.device)
    options = TraceOptions.from_mapping(app.trace, dtype, app.device)
    p, x, xlabel = build_path(scene, app.path)
    out = Path(HydraConfig.get().runtime.output_dir) if HydraConfig.initialized() else Path.cwd()
    out.mkdir(parents=True, exist_ok=True)
    print(f"{scene}\ntracing {p.shape[0]} path(s) × {p.shape[1] - 1} steps ({app.path.kind}) …", flush=True)
    start = time.perf_counter()
    tr = trace(scene, p, options=options, solver_options=solver)
    wall = time.perf_counter() - start
    summary = {**tr.summary(), "wall_s": wall}
    data = arrays(tr, app.strategies)
    hm = None
    if app.hysteresis.enabled:
        from morphnet.tracing.hysteresis import hysteresis_map
        from morphnet.tracing.paths import actuation_grid

        h = app.hysteresis
        grid, gx, gy, gxl, gyl = actuation_grid(scene, h.nx, h.ny)
        hm = hysteresis_map(
            scene,
            grid.reshape(h.ny, h.nx, -1),
            app.strategies,
            turns=h.turns,
            options=options,
            solver_options=solver,
        )
        hm_axes = (gx, gy, gxl, gyl)
        data["hysteresis/actuation"] = hm.actuation.numpy()
        data["hysteresis/x"], data["hysteresis/y"] = gx, gy
        data["hysteresis/multistable"] = hm.multistable.numpy()
        data["hysteresis/folds"] = hm.folds.numpy()
        for s in app.strategies:
            data[f"hysteresis/counts_up/{s}"] = hm.counts_up[s].numpy().astype(np.int16)
            data[f"hysteresis/counts_down/{s}"] = hm.counts_down[s].numpy().astype(np.int16)
            data[f"hysteresis/coexist/{s}"] = hm.coexist[s].numpy()
        summary["hysteresis_multistable_fraction"] = float(hm.multistable.double().mean())
    from morphnet.util.version import __version__

    attrs = {
        "format": TRACE_FORMAT,
        "config": yaml.safe_dump(plain_config(cfg), sort_keys=False),
        "scene": scene.name,
        "actuation_names": list(scene.actuation_names),
        "strategies": list(app.strategies),
        "package_version": __version__,
        "event_kinds": {"1": "fold", "2": "pitchfork", "3": "jump"},
    }
    target = save(out / f"{app.out}.{app.format}", data, attrs)
    print(
        f"traced in {wall:.2f} s: {int(summary['jumps'])} snap-through(s), "
        f"{int(summary['events_pitchfork'])} pitchfork(s), converged {summary['converged_rate']:.2%}\n"
        f"wrote {target}",
        flush=True,
    )
    if app.plot:
        _figures(scene, tr, None if hm is None else (hm, hm_axes), app, x, xlabel, out)
    return summary


def _figures(
    scene: Scene,
    tr: Trace,
    hyst: tuple[Any, tuple[Any, ...]] | None,
    app: TraceApp,
    x: np.ndarray,
    xlabel: str,
    out: Path,
) -> None:
    from morphnet.viz.trace import plot_hysteresis_map, plot_jump_shapes, plot_trace

    k = app.plot_path
    if not 0 <= k < len(tr):
        raise ValueError(f"plot_path must lie in [0, {len(tr)}), got {k}")
    first = app.strategies[0]
    counts = tr.labels(first).count
    names = {int(c): morse.class_name(int(c), first) for c in torch.unique(counts) if int(c) >= 0}
    written = [
        plot_trace(
            tr,
            counts,
            out / "trace.png",
            index=k,
            parameter=x,
            xlabel=xlabel,
            names=names,
            title=f"{scene.name}: {app.path.kind}, {first} class",
        ),
    ]
    ev = tr.events[tr.events.path == k]
    jumps = ev[ev.kind != int(Event.PITCHFORK)][:8]
    before = scene.pose(jumps.theta_before).points * scene.length
    after = scene.pose(jumps.theta_after).points * scene.length
    steps, params = jumps.step.tolist(), jumps.parameter.tolist()
    at = [f"{xlabel}: {x[t - 1] + s * (x[t] - x[t - 1]):.3f}" for t, s in zip(steps, params, strict=True)]
    written.append(
        plot_jump_shapes(before, after, out / "jumps.png", labels=at, title=f"{scene.name}: jumps")
    )
    if hyst is not None:
        hm, (gx, gy, gxl, gyl) = hyst
        hnames = {int(c): morse.class_name(int(c), first) for c in torch.unique(hm.counts_up[first])}
        written.append(
            plot_hysteresis_map(
                hm,
                first,
                gx,
                gy,
                out / "hysteresis.png",
                xlabel=gxl,
                ylabel=gyl,
                names=hnames,
                title=f"{scene.name}: hysteresis ({first}; hatched: two stable classes)",
            )
        )
    for path in written:
        print(f"figure: {path}")


main = hydra_entry("trace", run)

if __name__ == "__main__":
    main()
