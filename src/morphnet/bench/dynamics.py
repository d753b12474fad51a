"""``morphnet-bench`` suite ``dynamics``: error against run time of the PRB dynamics, and its throughput.

* Accuracy: a clamped-free rod (slenderness ``L/d``, ``α = PL²/EI`` small) at rest under a tip-force step,
  undamped, over ``periods`` first periods; the error is the largest deviation of the tip deflection from
  the continuum modal solution (:func:`morphnet.references.beams.cantilever_step_tip`), in units of the
  static deflection. The PRB at ``N`` joints and ``dt = T₁ / steps_per_period``; side by side PyElastica
  (explicit position Verlet on a Cosserat rod of ``n_elem`` elements,
  ``dt = courant · min(dl, d/4) / √(E/ρ)``, its stability limit being set by the axial and the shear
  waves) on the same dimensionless rod and load, when ``pyelastica`` is installed (the ``elastica``
  extra); the rows are skipped otherwise. Wall time is one sample on one thread (the first calls, numba's
  compilation for PyElastica and for the fused kernel, are excluded). Planar PRB rows run the default
  backend (``auto``: the fused kernel).
* Throughput: sample-steps per second at ``N = throughput_joints``, float64, one thread, planar and spatial,
  for a batch of tip-force steps up to ``α = 2`` on the rod and of field steps on ``planar_scene`` and
  ``spatial_scene`` (the shipped three-magnet scenes with masses), Kelvin–Voigt damped, and the Newton
  iterations per step: the torch path and the fused kernel (:mod:`morphnet.dynamics.fused` on the planar
  scenes, :mod:`morphnet.dynamics.fused_spatial` on the spatial ones), by default and in full Newton, side
  by side in the same run, with their ratios against the torch path; every row integrates at least
  ``throughput_sample_steps`` (a batch of one as many steps), and the fused rows report the cost of a
  one-step call.
* Adaptive steps: a damped field step through a fold (a tip-magnet rod of ``adaptive_joints`` joints, β = 1.5
  turned at once from 160° to 200°, past the fold at 195.9°; ζ = 1 on the first mode; ``adaptive_periods``
  first periods: it creeps to the fold, snaps and settles), kept every T₁/10: the tip's largest deviation
  from a fixed step of T₁/1280 (in rod lengths) against the steps taken and the CPU time, fixed steps of
  T₁/(10 k) for ``adaptive_fixed`` k beside error-controlled steps
  (:attr:`~morphnet.dynamics.simulate.SimulationOptions.adaptive`) at ``adaptive_rtol``, both on each of
  ``adaptive_backends`` (``auto``: the fused kernel) for one sample, and on ``auto`` for a batch of
  ``adaptive_batch`` samples (β from 1.2 to 2; the error of the worst sample).
* Dynamic morphology map: a uniform field on ``map_scene`` (rod density, magnet masses) turned from
  ``map_start`` to ``map_stop`` (deg) in ``map_turn_periods`` first periods at each of ``map_fields``
  (fractions of the field bound), then held ``map_settle_periods``; the landing class against the trace of
  the same rotation (:func:`morphnet.dynamics.snap.rotation_map`), drawn by
  :func:`morphnet.viz.dynamics.rotation_map_figure`, and the fraction of the map where they differ.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
import torch
from torch import Tensor

from morphnet.bench import report
from morphnet.bench.report import Echo, SuiteReport, markdown_table, save_figure, style_axes, suite_report
from morphnet.dynamics.actuation import step
from morphnet.dynamics.simulate import Damping, SimulationOptions, simulate
from morphnet.physics.loads import TipForce, UniformField
from morphnet.physics.robot import Magnet, Robot
from morphnet.physics.scene import Scene
from morphnet.references.beams import cantilever_roots, cantilever_step_tip
from morphnet.tracing.paths import field

__all__ = ["DynamicsBenchConfig", "bench_dynamics", "config_from", "run"]

E, RHO, LENGTH = 1.0e6, 1100.0, 0.05
MAGNET_MASS = 7500.0 * math.pi * 1e-3**2 / 4 * 2e-3
"""Mass (kg) of a Ø1×2 mm NdFeB magnet (7.5 g/cm³), the magnets of the ``mag3`` scenes."""


@dataclass(frozen=True)
class DynamicsBenchConfig:
    """Sizes of the ``dynamics`` suite (``conf/bench/dynamics.yaml``)."""

    n_joints: tuple[int, ...] = (10, 20, 40)
    steps_per_period: tuple[int, ...] = (20, 80, 320, 1280)
    periods: float = 1.0
    alpha: float = 1e-3
    slenderness: float = 50.0
    modes: int = 16
    elastica_elements: tuple[int, ...] = (10, 20, 40)
    elastica_courant: float = 0.2
    throughput_joints: int = 20
    batches: tuple[int, ...] = (1, 100, 1000, 4000)
    spatial_batches: tuple[int, ...] = (1, 100, 1000)
    throughput_steps: int = 40
    throughput_sample_steps: int = 4000
    damping_ratio: float = 0.2
    planar_target: float = 1e5
    spatial_target: float = 1e4
    planar_scene: str = "mag3_planar"
    spatial_scene: str = "mag3_spatial"
    adaptive_joints: int = 20
    adaptive_periods: float = 8.0
    adaptive_fixed: tuple[int, ...] = (1, 2, 4, 8, 16, 32)
    adaptive_rtol: tuple[float, ...] = (1e-3, 1e-4, 1e-5, 1e-6)
    adaptive_backends: tuple[str, ...] = ("auto", "torch")
    adaptive_batch: int = 100
    map_scene: str = "mag3_planar"
    map_joints: int = 10
    map_start: float = 0.0
    map_stop: float = 270.0
    map_turn_periods: tuple[float, ...] = (10.0, 5.0, 2.0, 1.0, 0.5, 0.3, 0.2, 0.1, 0.05, 0.03)
    map_fields: tuple[float, ...] = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0)
    map_damping: float = 0.05
    map_settle_periods: float = 6.0
    map_steps_per_period: int = 80


def config_from(cfg: Mapping[str, Any], quick: bool) -> DynamicsBenchConfig:
    """A :class:`DynamicsBenchConfig` from a ``bench.dynamics`` section (``quick_overrides`` when quick)."""
    return report.suite_config(DynamicsBenchConfig, cfg, quick, "dynamics")


def _rod(n: int, slenderness: float, planar: bool = True) -> Scene:
    return Scene(
        Robot(LENGTH, n, youngs_modulus=E, outer_diameter=LENGTH / slenderness, density=RHO, planar=planar),
        loads=[TipForce()],
    )


def _omega1(scene: Scene) -> float:
    r = scene.robot
    return float(cantilever_roots(1)[0]) ** 2 * math.sqrt(r.nominal_EI / (RHO * r.area * LENGTH**4))


def prb_accuracy(conf: DynamicsBenchConfig, echo: Echo) -> list[dict[str, Any]]:
    """Error of the tip history against the modal solution, and wall time, per ``(N, steps per period)``."""
    rows = []
    for n in conf.n_joints:
        scene = _rod(n, conf.slenderness)
        w1 = _omega1(scene)
        period = 2 * math.pi / w1
        p = conf.alpha * scene.robot.nominal_EI / LENGTH**2
        static = p * LENGTH**3 / (3 * scene.robot.nominal_EI)
        rest = torch.zeros(1, n, 1, dtype=torch.float64)
        # numba compiles the fused kernel on its first call (or loads its cache): outside the timing
        simulate(
            scene, step([0.0, 0.0], [0.0, 0.0], 0.0), SimulationOptions(dt=1.0, duration=1.0), theta0=rest
        )
        for k in conf.steps_per_period:
            dt = period / k
            opts = SimulationOptions(dt=dt, duration=round(conf.periods * k) * dt)
            start = time.perf_counter()
            mo = simulate(scene, step([0.0, 0.0], [p, 0.0], 0.0), opts, theta0=rest)
            wall = time.perf_counter() - start
            ref = cantilever_step_tip(mo.times.numpy(), w1, conf.modes)
            err = float(np.abs(mo.positions[0, :, -1, 0].numpy() / static - ref).max())
            rows.append(
                {
                    "model": "PRB",
                    "n": n,
                    "steps_per_period": k,
                    "error": err,
                    "wall_s": wall,
                    "steps": opts.steps,
                    "iterations_per_step": mo.summary()["mean_iterations_per_step"],
                }
            )
            echo(f"  PRB N={n} dt=T1/{k}: error {err:.2e} of the static deflection in {wall:.2f} s")
    return rows


def elastica_accuracy(conf: DynamicsBenchConfig, echo: Echo) -> list[dict[str, Any]] | None:
    """PyElastica on the same dimensionless rod (unit length, ``EI`` and ``ρA`` scaled), or None if absent."""
    try:
        import elastica as ea
    except ImportError:
        echo("  pyelastica not installed: its rows are skipped (pip install -e '.[elastica]')")
        return None

    class _Sim(ea.BaseSystemCollection, ea.Constraints, ea.Forcing, ea.CallBacks):
        pass

    class _Tip(ea.CallBackBaseClass):
        def __init__(self, store: list[tuple[float, float]]) -> None:
            super().__init__()
            self.store = store

        def make_callback(self, system: Any, time: float, current_step: int) -> None:
            self.store.append((time, float(system.position_collection[0, -1])))

    length, d, e, rho = 1.0, 1.0 / conf.slenderness, 1e6, 1e3
    ei = e * math.pi * d**4 / 64
    area = math.pi * d**2 / 4
    w1 = float(cantilever_roots(1)[0]) ** 2 * math.sqrt(ei / (rho * area * length**4))
    p = conf.alpha * ei / length**2
    static = p * length**3 / (3 * ei)
    final = conf.periods * 2 * math.pi / w1

    def once(n_elem: int) -> tuple[float, float, int]:
        sim = _Sim()
        rod = ea.CosseratRod.straight_rod(
            n_elem,
            np.zeros(3),
            np.array([0.0, 0.0, 1.0]),
            np.array([1.0, 0.0, 0.0]),
            length,
            d / 2,
            rho,
            youngs_modulus=e,
            shear_modulus=e / 3,
        )
        sim.append(rod)
        sim.constrain(rod).using(
            ea.OneEndFixedBC, constrained_position_idx=(0,), constrained_director_idx=(0,)
        )
        sim.add_forcing_to(rod).using(
            ea.EndpointForces, start_force=np.zeros(3), end_force=np.array([p, 0.0, 0.0]), ramp_up_time=1e-12
        )
        store: list[tuple[float, float]] = []
        sim.collect_diagnostics(rod).using(_Tip, store=store)
        sim.finalize()
        # explicit: stable below the transit time of the axial wave over an element and of the shear wave
        # over the section's radius of gyration
        dt = conf.elastica_courant * min(length / n_elem, d / 4) / math.sqrt(e / rho)
        steps = math.ceil(final / dt)
        start = time.perf_counter()
        ea.integrate(ea.PositionVerlet(), sim, final, steps, progress_bar=False)
        wall = time.perf_counter() - start
        t, x = np.array(store).T
        err = float(np.abs(x / static - cantilever_step_tip(t, w1, conf.modes)).max())
        return err, wall, steps

    if not conf.elastica_elements:
        return None
    once(conf.elastica_elements[0])  # numba compiles on the first call
    rows = []
    for n_elem in conf.elastica_elements:
        err, wall, steps = once(n_elem)
        rows.append({"model": "PyElastica", "n": n_elem, "steps": steps, "error": err, "wall_s": wall})
        echo(f"  PyElastica n_elem={n_elem} ({steps} steps): error {err:.2e} in {wall:.2f} s")
    return rows


def _mag3(name: str) -> Scene:
    """A shipped three-magnet scene with the rod's density and each magnet's mass (Ø1×2 mm NdFeB)."""
    sc = Scene.from_config(name)
    magnets = [replace(m, mass=MAGNET_MASS) for m in sc.magnets]
    bounds = (sc.bounds[0].tolist(), sc.bounds[1].tolist())
    return Scene(replace(sc.robot, density=RHO), magnets, sc.loads, bounds, name)


def _cases(conf: DynamicsBenchConfig) -> list[tuple[str, Scene, tuple[int, ...]]]:
    planar = ("rod", _rod(conf.throughput_joints, 25.0, True), conf.batches)
    spatial = ("rod", _rod(conf.throughput_joints, 25.0, False), conf.spatial_batches)
    cases = [planar, spatial]
    for name, batches in ((conf.planar_scene, conf.batches), (conf.spatial_scene, conf.spatial_batches)):
        if name:
            cases.append((name, _mag3(name).with_robot(n_joints=conf.throughput_joints), batches))
    return cases


def _steps(scene: Scene, b: int) -> torch.Tensor:
    """``b`` step targets: tip forces up to ``α = 2`` (the rod), or fields of 10–100 % of the bound at golden
    angle increments from 1 rad (a scene with a field bound; none along the magnets' axis)."""
    lam = torch.linspace(0.1, 1.0, b, dtype=torch.float64)[:, None]
    if scene.field_max is None:
        alpha = 2.0 * lam * scene.robot.nominal_EI / LENGTH**2
        return torch.cat([alpha] + [torch.zeros_like(alpha)] * (scene.actuation_dim - 1), 1)
    angle = 1.0 + math.pi * (3 - math.sqrt(5)) * torch.arange(b, dtype=torch.float64)[:, None]
    cols = [torch.sin(angle), torch.zeros_like(angle), torch.cos(angle)]
    if scene.planar:
        cols = [cols[0], cols[2]]
    return scene.field_max * lam * torch.cat(cols, 1)


def throughput(conf: DynamicsBenchConfig, echo: Echo) -> list[dict[str, Any]]:
    """Sample-steps per second of damped actuation steps from rest (tip forces up to ``α = 2`` on the rod,
    field steps on the magnet scenes), per batch: the torch path, the fused kernel and the fused kernel in
    full Newton (``refresh = 1``) in the same run (their ratios against the torch path). Each row integrates
    at least ``throughput_sample_steps`` (a batch of one runs that many steps, as a long simulation does);
    the fused rows give the cost of a one-step call (the per-call work in torch: start, poses, labels,
    energies). Wall time and the process's CPU time (one thread)."""
    rows = []
    for label, scene, batches in _cases(conf):
        w1 = _omega1(scene)
        dt = 2 * math.pi / w1 / 40
        damping = Damping.from_ratio(conf.damping_ratio, w1 / (2 * math.pi))
        for b in batches:
            after = _steps(scene, b)
            rest = torch.zeros(b, scene.n_joints, scene.dof, dtype=torch.float64)
            steps = max(conf.throughput_steps, -(-conf.throughput_sample_steps // b))
            base = None
            for backend, refresh in (("torch", 4), ("fused", 4), ("fused", 1)):
                opts = SimulationOptions(
                    dt=dt, duration=steps * dt, save_every=steps, backend=backend, refresh=refresh
                )
                call_ms = None
                if backend == "fused":  # compile (or load numba's cache) outside the timing
                    one = replace(opts, duration=dt, save_every=1)
                    for _ in range(2):
                        start = time.perf_counter()
                        simulate(scene, step(after[:1] * 0, after[:1], 0.0), one, damping, theta0=rest[:1])
                        call_ms = 1e3 * (time.perf_counter() - start)
                start, cpu = time.perf_counter(), time.process_time()
                mo = simulate(scene, step(torch.zeros_like(after), after, 0.0), opts, damping, theta0=rest)
                wall, cpu = time.perf_counter() - start, time.process_time() - cpu
                rate = b * opts.steps / wall
                base = rate if backend == "torch" else base
                s = mo.summary()
                name = backend if refresh > 1 else f"{backend} (full Newton)"
                rows.append(
                    {
                        "scene": label,
                        "planar": scene.planar,
                        "backend": name,
                        "batch": b,
                        "steps": opts.steps,
                        "sample_steps_per_s": rate,
                        "sample_steps_per_cpu_s": b * opts.steps / cpu,
                        "vs_torch": rate / base if base else None,
                        "call_ms": call_ms,
                        "wall_s": wall,
                        "iterations_per_step": s["mean_iterations_per_step"],
                        "failed_rate": s["failed_rate"],
                        "load": report.load_average(),
                    }
                )
                kind = "planar" if scene.planar else "spatial"
                echo(
                    f"  {label} ({kind}, {name}) B={b}×{opts.steps} steps: {rate:.3g} sample-steps/s "
                    f"({b * opts.steps / cpu:.3g} per CPU-s), "
                    f"{s['mean_iterations_per_step']:.2f} Newton it/step"
                )
    return rows


def _tip_magnet(n: int) -> tuple[Scene, float]:
    """A 50 mm rod (Ø2 mm) with a Ø1×2 mm tip magnet of 1.8 mA·m² and its mass; the scene and β per tesla."""
    moment = 1.8e-3
    robot = Robot(LENGTH, n, youngs_modulus=E, outer_diameter=2e-3, density=RHO, planar=True)
    scene = Scene(robot, [Magnet(LENGTH, (0.0, 0.0, moment), mass=MAGNET_MASS)], [UniformField()])
    return scene, moment * LENGTH / robot.nominal_EI


def adaptive_accuracy(conf: DynamicsBenchConfig, echo: Echo) -> list[dict[str, Any]]:
    """Tip error against steps and CPU time of fixed and adaptive steps on a damped snap through a fold: one
    sample (β = 1.5) on each backend, and a batch (β from 1.2 to 2) on the default one."""
    scene, per_tesla = _tip_magnet(conf.adaptive_joints)
    w1 = _omega1(scene)
    period = 2 * math.pi / w1
    damping = Damping.from_ratio(1.0, w1 / (2 * math.pi))
    out = period / 10
    cases = [(1, backend) for backend in conf.adaptive_backends]
    cases += [(conf.adaptive_batch, "auto")] if conf.adaptive_batch > 1 else []
    rows = []
    for b, backend in cases:
        betas = [1.5] if b == 1 else np.linspace(1.2, 2.0, b)
        before, after = (
            torch.as_tensor(np.stack([field(scene, x / per_tesla, math.radians(a)) for x in betas]))
            for a in (160, 200)
        )
        th0 = scene.solve(before).theta
        profile = step(before, after, 0.0)

        def run(
            k: int, backend: str = backend, profile: Any = profile, th0: Tensor = th0, **kw: Any
        ) -> tuple[Any, float]:
            opts = SimulationOptions(
                backend=backend, dt=out / k, duration=round(conf.adaptive_periods * 10) * out, save_every=k,
                **kw,
            )  # fmt: skip
            cpu = time.process_time()
            mo = simulate(scene, profile, opts, damping, theta0=th0)
            return mo, time.process_time() - cpu

        for kw in ({}, {"adaptive": True}):  # compile (or load numba's cache) outside the timing
            simulate(scene, profile, SimulationOptions(dt=out, duration=out, **kw), damping, theta0=th0)
        ref, _ = run(128, "auto")
        for k in conf.adaptive_fixed:
            mo, cpu = run(k)
            rows.append(_snap_row(backend, b, "fixed", f"T1/{10 * k}", b * mo.steps, 0, mo, ref, cpu))
        for rtol in conf.adaptive_rtol:
            mo, cpu = run(64, adaptive=True, rtol=rtol, atol=1e-2 * rtol)
            steps, rejected = int(mo.accepted.sum()), int(mo.rejected.sum())
            rows.append(_snap_row(backend, b, "adaptive", f"rtol {rtol:g}", steps, rejected, mo, ref, cpu))
    for r in rows:
        echo(f"  snap {r['backend']} B={r['batch']} {r['mode']} {r['setting']}: {r['steps']} sample-steps "
             f"(+{r['rejected']} rejected), error {r['error']:.2e} L, {r['cpu_s']:.3f} CPU-s")  # fmt: skip
    return rows


def _snap_row(
    backend: str, b: int, mode: str, setting: str, steps: int, rejected: int, mo: Any, ref: Any, cpu: float
) -> dict[str, Any]:
    """A row of :func:`adaptive_accuracy`; the error is the worst sample's tip deviation from ``ref``."""
    error = float((mo.positions[:, :, -1] - ref.positions[:, :, -1]).norm(dim=-1).max()) / LENGTH
    return {"backend": backend, "batch": b, "mode": mode, "setting": setting, "steps": steps,
            "rejected": rejected, "error": error, "cpu_s": cpu}  # fmt: skip


def morphology_map(conf: DynamicsBenchConfig, out_dir: Path, echo: Echo) -> dict[str, Any] | None:
    """The landing class over rotation rate × |B| against the trace; its figure and changed fraction."""
    if not conf.map_scene:
        return None
    from morphnet.dynamics.snap import rotation_map
    from morphnet.viz.dynamics import rotation_map_figure

    scene = _mag3(conf.map_scene).with_robot(n_joints=conf.map_joints)
    if scene.field_max is None:
        raise ValueError(f"map_scene: {conf.map_scene!r} has no field bound (a uniform field is turned)")
    w1 = _omega1(scene)
    period = 2 * math.pi / w1
    span = abs(conf.map_stop - conf.map_start)
    rates = [span / (k * period) for k in conf.map_turn_periods]
    fields = [f * scene.field_max for f in conf.map_fields]
    cpu = time.process_time()
    data = rotation_map(
        scene, fields, rates, conf.map_start, conf.map_stop,
        SimulationOptions(dt=period / conf.map_steps_per_period, duration=period, strategies=("initial",)),
        Damping.from_ratio(conf.map_damping, w1 / (2 * math.pi)), settle=conf.map_settle_periods * period,
    )  # fmt: skip
    cpu = time.process_time() - cpu
    changed = data["changed/initial"]
    path = rotation_map_figure(data, out_dir / "dynamics_rotation_map.png")
    by_rate = changed.mean(1)
    echo(f"  map {conf.map_scene}: {changed.mean():.1%} of {changed.size} cells land in another class than "
         f"the trace ({cpu:.1f} CPU-s)")  # fmt: skip
    return {
        "scene": conf.map_scene,
        "changed_fraction": float(changed.mean()),
        "cells": int(changed.size),
        "changed_by_turn_periods": dict(
            zip(map(float, conf.map_turn_periods), map(float, by_rate), strict=True)
        ),
        "failed": int((data["status"] == 2).sum()),
        "cpu_s": cpu,
        "figure": path,
    }


def bench_dynamics(conf: DynamicsBenchConfig, echo: Echo, out_dir: Path) -> dict[str, Any]:
    """Every measurement of the suite (one torch thread is set by the caller); the map's figure in
    ``out_dir``."""
    return {
        "accuracy": prb_accuracy(conf, echo),
        "elastica": elastica_accuracy(conf, echo),
        "throughput": throughput(conf, echo),
        "adaptive": adaptive_accuracy(conf, echo),
        "map": morphology_map(conf, out_dir, echo),
    }


def markdown(result: dict[str, Any], conf: DynamicsBenchConfig) -> str:
    acc = result["accuracy"]
    text = [
        f"Tip-force step (α = PL²/EI = {conf.alpha:g}) on a clamped-free rod at rest (L/d = "
        f"{conf.slenderness:g}), undamped, {conf.periods:g} first period(s); error = max |tip − modal "
        "solution| / static deflection; one sample, one thread.",
        "",
        markdown_table(
            ["model", "N / n_elem", "steps", "error", "wall s", "Newton it/step"],
            [
                [
                    "PRB (implicit midpoint)",
                    r["n"],
                    r["steps"],
                    r["error"],
                    r["wall_s"],
                    r["iterations_per_step"],
                ]
                for r in acc
            ]
            + [
                ["PyElastica (position Verlet)", r["n"], r["steps"], r["error"], r["wall_s"], "—"]
                for r in (result["elastica"] or [])
            ],
        ),
    ]
    if result["elastica"] is None:
        text += ["", "PyElastica rows skipped (not installed, or no `elastica_elements`)."]
    thr = result["throughput"]
    text += [
        "",
        f"Throughput (N = {conf.throughput_joints}, float64, one thread; damped steps from rest: tip forces "
        "α ≤ 2 on the rod, fields up to the bound on the magnet scenes; targets "
        f"{conf.planar_target:.0e} planar, "
        f"{conf.spatial_target:.0e} spatial sample-steps/s; at least {conf.throughput_sample_steps} "
        "sample-steps per row; the fused kernel's ratio against the torch path of the same run; full "
        "Newton: a new matrix every iteration, `refresh = 1`):",
        "",
        markdown_table(
            [
                "scene",
                "chain",
                "backend",
                "batch × steps",
                "sample-steps/s",
                "per CPU-s",
                "vs torch",
                "one-step call ms",
                "Newton it/step",
                "failed",
                "load",
            ],
            [
                [
                    r["scene"],
                    "planar" if r["planar"] else "spatial",
                    r["backend"],
                    f"{r['batch']} × {r['steps']}",
                    r["sample_steps_per_s"],
                    r["sample_steps_per_cpu_s"],
                    "—" if r["backend"] == "torch" else r["vs_torch"],
                    "—" if r["call_ms"] is None else r["call_ms"],
                    r["iterations_per_step"],
                    r["failed_rate"],
                    r["load"],
                ]
                for r in thr
            ],
        ),
    ]
    ad = result["adaptive"]
    text += [
        "",
        "Adaptive steps on a damped snap through a fold (tip-magnet rod, "
        f"N = {conf.adaptive_joints}, β = 1.5 turned at once from 160° to 200°, ζ = 1, "
        f"{conf.adaptive_periods:g} first periods, kept every T₁/10; error = max |tip − fixed step "
        "T₁/1280| / L, the worst sample of a batch; CPU time; backend auto = the fused kernel):",
        "",
        markdown_table(
            ["backend", "batch", "steps", "setting", "sample-steps", "rejected", "error (L)", "CPU s"],
            [
                [
                    r["backend"],
                    r["batch"],
                    r["mode"],
                    r["setting"],
                    r["steps"],
                    r["rejected"],
                    r["error"],
                    r["cpu_s"],
                ]
                for r in ad
            ],
        ),
    ]
    mp = result["map"]
    if mp is not None:
        text += [
            "",
            f"Dynamic morphology map on `{mp['scene']}` (N = {conf.map_joints}, a uniform field turned "
            f"{conf.map_start:g}° → {conf.map_stop:g}° in "
            f"{', '.join(f'{k:g}' for k in conf.map_turn_periods)} first periods, |B| = "
            f"{', '.join(f'{f:g}' for f in conf.map_fields)} of the bound, ζ = "
            f"{conf.map_damping:g}): {mp['changed_fraction']:.1%} of {mp['cells']} cells land in another "
            f"class than the trace; per turn time (periods): "
            + ", ".join(f"{k:g}: {v:.0%}" for k, v in mp["changed_by_turn_periods"].items())
            + f"; {mp['failed']} failed, {mp['cpu_s']:.1f} CPU-s.",
        ]
    return "\n".join(text)


def plot(result: dict[str, Any], path: Path) -> Path:
    fig, (ax, bx, cx) = plt.subplots(1, 3, figsize=(15, 4))
    acc = result["accuracy"]
    for n in sorted({r["n"] for r in acc}):
        rows = [r for r in acc if r["n"] == n]
        ax.loglog([r["wall_s"] for r in rows], [r["error"] for r in rows], "o-", label=f"PRB N={n}")
    if result["elastica"]:
        el = result["elastica"]
        ax.loglog([r["wall_s"] for r in el], [r["error"] for r in el], "s--k", label="PyElastica")
    style_axes(ax, "wall time (s, one sample, one thread)", "tip error / static deflection")
    for key in sorted({(r["scene"], r["planar"], r["backend"]) for r in result["throughput"]}):
        rows = [r for r in result["throughput"] if (r["scene"], r["planar"], r["backend"]) == key]
        bx.loglog(
            [r["batch"] for r in rows],
            [r["sample_steps_per_s"] for r in rows],
            "o-" if key[2].startswith("fused") else "s--",
            label=f"{key[0]} {'planar' if key[1] else 'spatial'} {key[2]}",
        )
    style_axes(bx, "batch", "sample-steps / s (one thread)")
    for key in sorted({(r["backend"], r["batch"], r["mode"]) for r in result["adaptive"]}):
        rows = [r for r in result["adaptive"] if (r["backend"], r["batch"], r["mode"]) == key]
        marker = "o-" if key[2] == "adaptive" else "s--"
        cx.loglog([r["cpu_s"] for r in rows], [r["error"] for r in rows], marker,
                  label=f"{key[0]} B={key[1]} {key[2]}")  # fmt: skip
    style_axes(cx, "CPU s (snap through a fold)", "tip error / L (worst sample)")
    return save_figure(fig, path)


def run(cfg: Mapping[str, Any], out_dir: Path, quick: bool, echo: Echo) -> SuiteReport:
    """The ``dynamics`` suite of ``morphnet-bench``."""
    conf = config_from(cfg, quick)
    result = bench_dynamics(conf, echo, out_dir)
    figures = [plot(result, out_dir / "dynamics_error_time.png")]
    if result["map"] is not None:
        figures.append(result["map"].pop("figure"))
    return suite_report("dynamics", conf, result, markdown(result, conf), figures)
