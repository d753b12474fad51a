"""``morphnet-simulate``: the motion of a robot under actuation over time (implicit PRB dynamics), with its
Morse classes along the way.

Examples::

    morphnet-simulate                                        # tip magnet, field turning at 1 Hz for 2 s
    morphnet-simulate profile.frequency=4 time.duration=1
    morphnet-simulate profile.kind=step 'profile.after=[0.02, -0.02]' damping.retardation=0.002
    morphnet-simulate profile.kind=path path=ramp path.angle=150 profile.time=0.5
    morphnet-simulate scene=mag3_planar damping.fluid=water
    morphnet-simulate scene=mag3_planar steps.n=10000 steps.random_before=true   # a step dataset
    morphnet-train data.path=outputs/simulate/mag3_planar/<run>/steps.h5          # step → class after it

Writes ``motion.h5`` (per kept time sample: joint angles and rates, positions, tangents, energies, Morse
counts, status; the full config in the attributes) and figures (frame strip, GIF, counts, energy, tip
trajectory) into the Hydra run directory; with ``steps.n > 0`` instead ``steps.h5``, a morphnet dataset of
random actuation steps (:class:`StepsConfig`) that ``morphnet-train`` reads.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml
from omegaconf import DictConfig

from morphnet.cli.common import claim_run_dir, hydra_entry, run_dir
from morphnet.data.arrays import save_arrays
from morphnet.dynamics.actuation import ProfileConfig, build_profile
from morphnet.dynamics.simulate import (
    BLOOD_VISCOSITY,
    WATER_VISCOSITY,
    Damping,
    Motion,
    MotionStatus,
    SimulationOptions,
    simulate,
)
from morphnet.morphology import morse
from morphnet.physics.config import load_scene_config
from morphnet.physics.scene import Scene
from morphnet.tracing.paths import PathConfig
from morphnet.util.files import check_output, publish
from morphnet.util.hydra import plain_config, torch_dtype
from morphnet.util.options import check_choices, from_mapping
from morphnet.util.progress import progress_bar

__all__ = [
    "DampingConfig",
    "InertiaConfig",
    "SimulateApp",
    "StepsConfig",
    "TimeConfig",
    "main",
    "motion_arrays",
    "run",
]

MOTION_FORMAT = "morphnet-simulate"
FLUIDS = {"none": 0.0, "water": WATER_VISCOSITY, "blood": BLOOD_VISCOSITY}


@dataclass(frozen=True)
class TimeConfig:
    """Time step, duration and output thinning (``time``); ``adaptive`` and its tolerances and step bounds
    (:class:`~morphnet.dynamics.simulate.SimulationOptions`)."""

    dt: float = 2e-3
    duration: float = 2.0
    save_every: int = 5
    tol: float = 1e-9
    max_iter: int = 16
    adaptive: bool = False
    rtol: float = 1e-3
    atol: float = 1e-6
    h_min: float = 1e-9
    h_max: float | None = None


@dataclass(frozen=True)
class DampingConfig:
    """Kelvin–Voigt retardation time (s) and the surrounding fluid (``damping``)."""

    retardation: float = 0.01
    fluid: str = "none"

    def __post_init__(self) -> None:
        if self.fluid not in FLUIDS:
            raise ValueError(f"damping.fluid must be one of {', '.join(FLUIDS)}, got {self.fluid!r}")


@dataclass(frozen=True)
class InertiaConfig:
    """Densities filled into the scene where it has none (``inertia``): the rod's (kg/m³; silicone and
    NdFeB–PDMS ≈ 1100) and the magnets' (kg/m³; sintered NdFeB ≈ 7500, for magnets given by diameter and
    height without a mass)."""

    density: float = 1100.0
    magnet_density: float = 7500.0

    def __post_init__(self) -> None:
        for name in ("density", "magnet_density"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"inertia.{name} must be finite and non-negative, got {v!r}")


@dataclass(frozen=True)
class StepsConfig:
    """The step-dataset mode (``steps``): ``n > 0`` actuation steps from ``before`` (None: zeros; the robot at
    its equilibrium there) to ``n`` random actuations of the scene's box (field scenes: the ball
    ``|B| ≤ field_max``), drawn with ``seed``; ``random_before``: each step starts instead from its own
    random actuation (a second draw of the same kind; ``before`` must then be null). Per sample the class
    after the motion, the transient classes, the settling time (``band`` of the length; a motion that has not
    stayed in the band for ``hold`` seconds by the end of the run is flagged unsettled), the quasi-static
    and the static class, written to ``<out>.h5``, a morphnet dataset whose inputs are ``actuation_before``
    and ``actuation`` (``morphnet-train`` learns "actuation step → class after the motion" from it)."""

    n: int = 0
    seed: int = 0
    before: tuple[float, ...] | None = None
    random_before: bool = False
    band: float = 0.02
    hold: float = 0.25
    out: str = "steps"

    def __post_init__(self) -> None:
        if self.n < 0:
            raise ValueError(f"steps.n must be >= 0, got {self.n}")
        if not (math.isfinite(self.band) and self.band > 0):
            raise ValueError(f"steps.band must be positive, got {self.band!r}")
        if not (math.isfinite(self.hold) and self.hold >= 0):
            raise ValueError(f"steps.hold must be finite and non-negative, got {self.hold!r}")
        if self.random_before and self.before is not None:
            raise ValueError("steps.random_before: draws the start actuations, so steps.before must be null")


@dataclass(frozen=True)
class SimulateApp:
    """The resolved ``morphnet-simulate`` config (``conf/simulate.yaml``)."""

    scene: str | dict[str, Any]
    path: PathConfig
    profile: ProfileConfig = field(default_factory=ProfileConfig)
    time: TimeConfig = field(default_factory=TimeConfig)
    damping: DampingConfig = field(default_factory=DampingConfig)
    inertia: InertiaConfig = field(default_factory=InertiaConfig)
    steps: StepsConfig = field(default_factory=StepsConfig)
    strategies: tuple[str, ...] = ("initial",)
    out: str = "motion"
    format: str = "h5"
    plot: bool = True
    gif: bool = True
    overwrite: bool = False
    frames: int = 8
    progress: bool = True
    dtype: str = "float64"
    device: str = "cpu"
    threads: int = 1

    def __post_init__(self) -> None:
        if self.format not in ("h5", "npz"):
            raise ValueError(f"format must be h5 or npz, got {self.format!r}")
        check_choices(self.strategies, morse.STRATEGIES, "strategies", "strategy")
        if self.threads < 1:
            raise ValueError(f"threads must be >= 1, got {self.threads}")
        if self.frames < 1:
            raise ValueError(f"frames must be >= 1, got {self.frames}")


def with_inertia(scene: str | dict[str, Any], inertia: InertiaConfig) -> dict[str, Any]:
    """The scene mapping with ``inertia``'s densities where it gives none: the robot's ``density`` and each
    magnet's ``mass`` from its ``diameter`` and ``height``."""
    data = load_scene_config(scene) if isinstance(scene, str) else dict(scene)
    robot = dict(data.get("robot") or {})
    if not robot.get("density"):
        robot["density"] = inertia.density
    data["robot"] = robot
    magnets = []
    for m in data.get("magnets") or []:
        m = dict(m)
        if m.get("mass") is None and "diameter" in m and "height" in m:
            m["mass"] = inertia.magnet_density * math.pi * float(m["diameter"]) ** 2 / 4 * float(m["height"])
        magnets.append(m)
    data["magnets"] = magnets
    return data


def motion_arrays(motion: Motion) -> dict[str, np.ndarray]:
    """Every per-time field of a motion as numpy arrays (counts and their changes per strategy)."""
    out = {
        name: getattr(motion, name).cpu().numpy()
        for name in (
            "times", "theta", "rate", "positions", "tangents", "kinetic", "elastic", "potential", "actuation",
            "iterations", "status",
        )
    }  # fmt: skip
    for name in ("accepted", "rejected"):  # adaptive steps only
        if getattr(motion, name) is not None:
            out[name] = getattr(motion, name).cpu().numpy()
    for s, c in motion.counts.items():
        out[f"counts/{s}"] = c.numpy().astype(np.int16)
        out[f"changed/{s}"] = motion.changed(s).numpy()
    return out


def config_from_hydra(cfg: DictConfig) -> SimulateApp:
    return from_mapping(SimulateApp, plain_config(cfg), "")


def run(cfg: DictConfig) -> dict[str, Any]:
    """Simulate the configured motion, write the file and the figures; returns the motion's summary."""
    app = config_from_hydra(cfg)
    torch.set_num_threads(app.threads)
    dtype = torch_dtype(app.dtype)
    scene_cfg = with_inertia(app.scene, app.inertia)
    scene = Scene.from_config(scene_cfg)
    profile = build_profile(scene, app.profile, app.path)
    t = app.time
    opts = SimulationOptions(
        dt=t.dt, duration=t.duration, save_every=t.save_every, tol=t.tol, max_iter=t.max_iter,
        strategies=app.strategies, dtype=dtype, device=app.device,
        adaptive=t.adaptive, rtol=t.rtol, atol=t.atol, h_min=t.h_min, h_max=t.h_max,
    )  # fmt: skip
    damping = Damping(retardation=app.damping.retardation, viscosity=FLUIDS[app.damping.fluid])
    out = run_dir()
    if app.steps.n > 0:
        return _step_dataset(app, cfg, scene, opts, damping, out)
    target = out / f"{app.out}.{app.format}"
    check_output(target, inputs=[app.path.file], overwrite=True, what="out")  # not the input
    figures = [f"{app.out}*.png", f"{app.out}.gif"] if app.plot else []
    with claim_run_dir(out, [target.name, *figures], app.overwrite):  # before any work
        stepping = (
            f"adaptive steps (rtol {opts.rtol:g}, atol {opts.atol:g} rad) to {opts.duration:g} s"
            if opts.adaptive
            else f"{opts.steps} steps of {opts.dt:g} s"
        )
        print(f"{scene}\nsimulating {stepping} ({app.profile.kind}) …", flush=True)
        bar = progress_bar(opts.steps, desc=scene.name, unit="step", enabled=app.progress)
        done = [0]

        def advance(k: int, total: int) -> None:
            bar.update(k - done[0])
            done[0] = k

        start = time.perf_counter()
        motion = simulate(scene, profile, opts, damping, progress=advance)
        bar.close()
        wall = time.perf_counter() - start
        summary = {**motion.summary(), "wall_s": wall, "steps": opts.steps}
        attrs = {
            "format": MOTION_FORMAT,
            "config": yaml.safe_dump(plain_config(cfg), sort_keys=False),
            "scene": scene.name,
            "actuation_names": list(scene.actuation_names),
            "strategies": list(app.strategies),
            "status_codes": {"0": "ok", "1": "halved", "2": "failed"},
        }
        from morphnet.util.version import __version__

        attrs["package_version"] = __version__
        with publish(target, overwrite=True, inputs=[app.path.file], lock=False) as tmp:
            save_arrays(tmp, motion_arrays(motion), attrs)
        changes = motion.change_times(app.strategies[0])[0]
        print(
            f"simulated in {wall:.2f} s ({summary['mean_steps']:.0f} steps, "
            f"{summary['mean_iterations_per_step']:.2f} Newton it/step, failed "
            f"{summary['failed_rate']:.0%}); {app.strategies[0]} count changes at "
            f"{', '.join(f'{x:.3g}' for x in changes[:8]) or 'no time'}{' …' if changes.size > 8 else ''} s\n"
            f"wrote {target}",
            flush=True,
        )
        if app.plot:
            from morphnet.viz.dynamics import motion_figures

            for p in motion_figures(motion, out, strategy=app.strategies[0], frames=app.frames, gif=app.gif):
                print(f"figure: {p}")
    return summary


STEP_INPUTS = ("actuation_before", "actuation")
"""The input fields of a step dataset (``inputs`` attribute, :func:`morphnet.data.format.input_fields`)."""

RUN_ONLY = ("out", "format", "plot", "gif", "overwrite", "frames", "progress", "threads")
"""Config keys that change no sample of a step dataset (left out of its ``config_hash``)."""


def _step_dataset(
    app: SimulateApp, cfg: DictConfig, scene: Scene, opts: SimulationOptions, damping: Damping, out: Path
) -> dict[str, Any]:
    """The step-dataset mode: ``steps.n`` random steps, one morphnet dataset of per-sample outcomes."""
    from morphnet.dynamics.snap import step_dataset
    from morphnet.physics.feasible import random_actuations

    n_u = scene.actuation_dim
    if app.format != "h5":
        raise ValueError("format: the step dataset is a morphnet HDF5 dataset, format must be h5")
    before = np.zeros(n_u) if app.steps.before is None else np.asarray(app.steps.before, dtype=float)
    if before.shape != (n_u,) or not np.all(np.isfinite(before)):
        raise ValueError(f"steps.before must be {n_u} finite numbers {scene.actuation_names}")
    rng = np.random.default_rng(np.random.SeedSequence(app.steps.seed))
    after = random_actuations(*scene.bounds, scene.field_max, app.steps.n, rng)
    if app.steps.random_before:
        before = random_actuations(*scene.bounds, scene.field_max, app.steps.n, rng)
    target = out / f"{app.steps.out}.h5"
    with claim_run_dir(out, [target.name], app.overwrite):  # before any work
        print(f"{scene}\n{app.steps.n} actuation steps × {opts.steps} time steps …", flush=True)
        start = time.perf_counter()
        data = {"sample_index": np.arange(app.steps.n, dtype=np.int64)}
        data |= step_dataset(scene, before, after, opts, damping, band=app.steps.band, hold=app.steps.hold)
        wall = time.perf_counter() - start
        attrs = _step_attrs(app, cfg, scene, opts, damping, data)
        with publish(target, overwrite=True, lock=False) as tmp:
            save_arrays(tmp, data, attrs)
        s0 = app.strategies[0]
        changed = float(np.mean(data[f"labels/{s0}"] != data[f"quasi_static/{s0}"]))
        static = float(np.mean(data[f"labels/{s0}"] != data[f"static/{s0}"]))
        transient = float(np.mean(data[f"transient/{s0}"] != 0))
        print(
            f"{app.steps.n} steps in {wall:.1f} s: {changed:.1%} land in another {s0} class than the "
            f"quasi-static ramp, {static:.1%} than the static equilibrium, {transient:.0%} pass through a "
            f"transient class, {float(np.mean(data['failed'])):.0%} failed, "
            f"{float(np.mean(~data['converged'])):.0%} not settled\nwrote {target}",
            flush=True,
        )
    return {
        "samples": app.steps.n,
        "wall_s": wall,
        "changed_rate": changed,
        "failed_rate": float(data["failed"].mean()),
        "settled_rate": float(data["converged"].mean()),
    }


def _step_attrs(
    app: SimulateApp,
    cfg: DictConfig,
    scene: Scene,
    opts: SimulationOptions,
    damping: Damping,
    data: dict[str, np.ndarray],
) -> dict[str, Any]:
    """Root attributes of a step dataset: those of every morphnet dataset (one shard of one job), its
    ``inputs``, and a physics identity whose ``dynamics`` part (time step, damping, settling band) sets its
    labels apart from static ones."""
    from morphnet.data.format import DATASET_FORMAT, FORMAT_VERSION
    from morphnet.datagen.config import config_hash
    from morphnet.morphology.identity import identity_attrs, physics_identity
    from morphnet.physics.equilibrium import SolverOptions
    from morphnet.physics.scene import PHYSICS_VERSION
    from morphnet.util.version import __version__

    config = plain_config(cfg)
    config["scene"] = with_inertia(app.scene, app.inertia)  # the scene the motions ran in
    content = {k: v for k, v in config.items() if k not in RUN_ONLY}
    digest = config_hash(content)
    n = int(app.steps.n)
    t = app.time
    identity = physics_identity(scene, SolverOptions(dtype=opts.dtype))
    identity["dynamics"] = {
        "dt": t.dt, "duration": t.duration, "tol": t.tol, "max_iter": t.max_iter, "save_every": t.save_every,
        "retardation": damping.retardation, "viscosity": damping.viscosity, "drag": damping.drag,
        "band": app.steps.band, "hold": app.steps.hold,
    }  # fmt: skip
    if t.adaptive:  # fixed-step identities unchanged
        identity["dynamics"].update(adaptive=True, rtol=t.rtol, atol=t.atol, h_min=t.h_min, h_max=t.h_max)
    record = identity_attrs(identity)
    return {
        "format": DATASET_FORMAT,
        "format_version": FORMAT_VERSION,
        "kind": "steps",
        "inputs": list(STEP_INPUTS),
        "config": yaml.safe_dump(config, sort_keys=False),
        "config_hash": digest,
        "job_hash": digest,
        "actuation_names": list(scene.actuation_names),
        "class_names": {
            s: {str(c): morse.class_name(c, s) for c in range(scene.n_joints + 1)} for s in app.strategies
        },
        "strategies": list(app.strategies),
        "fields": list(data),
        "scene": scene.name,
        "seed": app.steps.seed,
        "n_samples": n,
        "n_requested": n,
        "job_n_samples": n,
        "sample_offset": 0,
        "shard": 0,
        "num_shards": 1,
        "package_version": __version__,
        "physics_version": PHYSICS_VERSION,
        "n_joints": scene.n_joints,
        "dof": scene.dof,
        "excluded_unconverged": 0,
        "motion_status_codes": {str(int(m)): m.name.lower() for m in MotionStatus},
        **record,
    }


main = hydra_entry("simulate", run)

if __name__ == "__main__":
    main()
