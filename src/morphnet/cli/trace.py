"""``morphnet-trace``: equilibria and Morse classes along an actuation path, with snap-throughs, pitchforks
and the scene's hysteresis map.

Examples::

    morphnet-trace scene=tip_magnet_planar path=rotate path.magnitude=0.02
    morphnet-trace path=ramp path.angle=150 path.magnitude=0.06
    morphnet-trace path=line 'path.start=[0, 0.02]' 'path.stop=[0.03, -0.02]'
    morphnet-trace path=file path.file=u.npy format=npz

A path file (:func:`morphnet.tracing.paths.read_path`): ``.npy`` ``(T, n_u)`` or ``(B, T, n_u)``; ``.csv``
with a header naming the actuation columns (and an optional ``path`` column; ``path.columns=[…]`` for a
file without a header); ``.h5`` of the same scene. Writes ``trace.h5`` (or ``trace.npz``) and PNG figures
into the Hydra run directory.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
import yaml
from omegaconf import DictConfig

from morphnet.cli.common import hydra_entry, run_dir
from morphnet.data.arrays import save_arrays as save
from morphnet.morphology import morse
from morphnet.physics.equilibrium import SolverOptions
from morphnet.physics.scene import Scene
from morphnet.tracing.output import HysteresisConfig, scene_hysteresis, trace_arrays, trace_attrs
from morphnet.tracing.paths import PathConfig, build_path
from morphnet.tracing.trace import TraceOptions, trace
from morphnet.util.files import check_output, locked_dir, publish
from morphnet.util.hydra import plain_config, torch_dtype
from morphnet.util.options import check_choices, from_mapping

__all__ = ["HysteresisConfig", "PathConfig", "TraceApp", "build_path", "main", "run", "save"]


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
    overwrite: bool = False
    device: str = "cpu"
    dtype: str = "float64"
    threads: int = 1

    def __post_init__(self) -> None:
        if self.format not in ("h5", "npz"):
            raise ValueError(f"format must be h5 or npz, got {self.format!r}")
        check_choices(self.strategies, morse.STRATEGIES, "strategies", "strategy")
        if self.threads < 1:
            raise ValueError(f"threads must be >= 1, got {self.threads}")


def config_from_hydra(cfg: DictConfig) -> TraceApp:
    """Typed app config from the composed Hydra config (missing or unknown keys are errors)."""
    return from_mapping(TraceApp, plain_config(cfg), "")


def run(cfg: DictConfig) -> dict[str, Any]:
    """Trace the configured path, write the file and the figures; returns the trace's summary."""
    app = config_from_hydra(cfg)
    torch.set_num_threads(app.threads)
    dtype = torch_dtype(app.dtype)
    scene = Scene.from_config(app.scene)
    solver = SolverOptions.from_mapping(app.solver, dtype, app.device)
    options = TraceOptions.from_mapping(app.trace, dtype, app.device)
    notes: list[str] = []
    p, x, xlabel = build_path(scene, app.path, scene_config=app.scene, notes=notes)
    for note in notes:
        print(f"warning: {note}", flush=True)
    out = run_dir()
    target = out / f"{app.out}.{app.format}"
    check_output(target, inputs=[app.path.file], overwrite=app.overwrite, what="out")  # before any work
    with locked_dir(out, what="run directory"):  # a second trace writing into it is refused
        return _trace(app, cfg, scene, solver, options, (p, x, xlabel), out, target)


def _trace(
    app: TraceApp,
    cfg: DictConfig,
    scene: Scene,
    solver: SolverOptions,
    options: TraceOptions,
    built: tuple[Any, Any, str],
    out: Path,
    target: Path,
) -> dict[str, Any]:
    p, x, xlabel = built
    print(f"{scene}\ntracing {p.shape[0]} path(s) × {p.shape[1] - 1} steps ({app.path.kind}) …", flush=True)
    start = time.perf_counter()
    tr = trace(scene, p, options=options, solver_options=solver)
    wall = time.perf_counter() - start
    summary = {**tr.summary(), "wall_s": wall}
    data = trace_arrays(tr, app.strategies)
    hyst = None
    if app.hysteresis.enabled:
        hyst = scene_hysteresis(scene, app.hysteresis, app.strategies, options=options, solver_options=solver)
        data.update(hyst.arrays(app.strategies))
        summary["hysteresis_multistable_fraction"] = hyst.multistable_fraction
    attrs = trace_attrs(scene, app.strategies, yaml.safe_dump(plain_config(cfg), sort_keys=False))
    with publish(target, overwrite=app.overwrite, inputs=[app.path.file], lock=False) as tmp:
        save(tmp, data, attrs)
    print(
        f"traced in {wall:.2f} s: {int(summary['jumps'])} snap-through(s), "
        f"{int(summary['events_pitchfork'])} pitchfork(s), converged {summary['converged_rate']:.2%}\n"
        f"wrote {target}",
        flush=True,
    )
    if app.plot:
        from morphnet.viz.trace import trace_figures

        written = trace_figures(
            scene, tr, out, strategy=app.strategies[0], index=app.plot_path, parameter=x, xlabel=xlabel,
            kind=app.path.kind, hysteresis=hyst,
        )  # fmt: skip
        for path in written:
            print(f"figure: {path}")
    return summary


main = hydra_entry("trace", run)

if __name__ == "__main__":
    main()
