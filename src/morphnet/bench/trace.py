"""``morphnet-bench`` suite ``trace``: tracing throughput on rotating-field paths and the fold location
error against the tip-magnet formula.

* Throughput: ``n_paths`` rotating-field paths (|B| from ``max_field / n_paths`` to ``max_field``, the
  field angle 0 → 360° in ``steps`` steps) on ``scene``, traced in one call on one thread, also at smaller
  batches: the default backend (on a planar kernel scene the compiled per-path loop) against
  ``backend="torch"`` (the batched torch tracer) on the same paths, interleaved, CPU-time medians of
  ``repeats`` runs, with the largest state difference and whether statuses and events agree; and the
  default-rule solve of the same actuations (measured on a subset).
* Fold location: a tip magnet of strength β in a field rotated 0 → 360° and back in ``fold_steps`` steps
  per turn; where the trace puts the two folds against the exact fold on the chord between the samples
  (``θ = β sin(φ − θ)``, ``1 + β cos(φ − θ) = 0``), in fractions of a step.
"""

from __future__ import annotations

import math
import os
import statistics
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
import torch
from scipy import optimize

from morphnet.bench import report
from morphnet.bench.report import Echo, SuiteReport, markdown_table, save_figure, style_axes, suite_report
from morphnet.physics.scene import Scene
from morphnet.tracing.paths import field, rotated
from morphnet.tracing.trace import Event, trace

__all__ = ["TraceBenchConfig", "bench_trace", "config_from", "fold_on_chord", "run"]


@dataclass(frozen=True)
class TraceBenchConfig:
    """Sizes of the ``trace`` suite (``conf/bench/trace.yaml``)."""

    scene: str = "mag3_planar"
    n_paths: int = 1000
    steps: int = 360
    max_field: float = 0.08
    batches: tuple[int, ...] = (10, 100)
    repeats: int = 3
    solve_subset: int = 2000
    betas: tuple[float, ...] = (1.5, 2.0, 3.0)
    fold_steps: int = 360
    target_s: float = 60.0


def config_from(cfg: Mapping[str, Any], quick: bool) -> TraceBenchConfig:
    """A :class:`TraceBenchConfig` from a ``bench.trace`` section (``quick_overrides`` when quick)."""
    return report.suite_config(TraceBenchConfig, cfg, quick, "trace")


def _load() -> float:
    try:
        return os.getloadavg()[0]
    except OSError:
        return float("nan")


def rotating_paths(scene: Scene, n_paths: int, steps: int, max_field: float) -> torch.Tensor:
    """``(n_paths, steps + 1, n_u)``: |B| evenly up to ``max_field``, the field angle 0 → 360°."""
    base = np.stack([field(scene, m, 0.0) for m in np.linspace(max_field / n_paths, max_field, n_paths)])
    return rotated(scene, base, np.radians(np.linspace(0.0, 360.0, steps + 1)))


def fold_on_chord(ua: np.ndarray, ub: np.ndarray, beta_per_tesla: float, upward: bool) -> float:
    """Exact fold of a tip magnet along the chord ``u(s) = ua + s (ub − ua)``: ``θ = ±√(β² − 1)`` and
    ``φ − θ = atan2(θ, −1)`` (θ > 0 on the way up)."""

    def residual(s: float) -> float:
        u = ua + s * (ub - ua)
        beta = float(np.linalg.norm(u)) * beta_per_tesla
        theta = math.sqrt(beta * beta - 1) * (1 if upward else -1)
        return math.remainder(math.atan2(u[0], u[1]) - theta - math.atan2(theta, -1.0), 2 * math.pi)

    return float(optimize.brentq(residual, 0.0, 1.0, xtol=1e-15))


def _fold_errors(conf: TraceBenchConfig, echo: Echo) -> list[dict[str, Any]]:
    from morphnet.bench.prb import EI, M_TIP, L, tip_magnet_scene

    scene = tip_magnet_scene(20)
    per_tesla = M_TIP * L / EI
    rows = []
    for beta in conf.betas:
        base = np.array([field(scene, beta / per_tesla, 0.0)])
        angles = np.radians(np.linspace(0.0, 360.0, conf.fold_steps + 1))
        path = rotated(scene, base, np.r_[angles, angles[::-1][1:]])
        tr = trace(scene, path)
        ev = tr.events
        u = path[0].numpy()
        errors = []
        for i in range(len(ev)):
            if int(ev.kind[i]) != int(Event.FOLD):
                continue
            k = int(ev.step[i])
            exact = fold_on_chord(u[k - 1], u[k], per_tesla, upward=i == 0)
            errors.append(abs(float(ev.parameter[i]) - exact))
        angle = [math.degrees(math.atan2(float(a[0]), float(a[1]))) % 360 for a in ev.actuation]
        rows.append({"beta": beta, "folds": len(errors), "angles_deg": angle, "max_error_steps": max(errors)})
        where = ", ".join(f"{a:.4f}°" for a in angle)
        echo(f"  tip magnet β={beta}: folds at {where}, error {max(errors):.1e} steps")
    return rows


def bench_trace(conf: TraceBenchConfig, echo: Echo) -> dict[str, Any]:
    """Every measurement of the suite (one torch thread is set by the caller)."""
    scene = Scene.from_config(conf.scene)
    result: dict[str, Any] = {"batches": []}
    trace(scene, rotating_paths(scene, 2, 4, conf.max_field))  # the compiled loop loaded (or compiled)
    for n in (*conf.batches, conf.n_paths):
        paths = rotating_paths(scene, n, conf.steps, conf.max_field)
        load0 = _load()
        walls, cpus, base_cpus = [], [], []
        for _ in range(max(conf.repeats, 1)):
            start, cpu = time.perf_counter(), time.process_time()
            tr = trace(scene, paths)
            walls.append(time.perf_counter() - start)
            cpus.append(time.process_time() - cpu)
            cpu = time.process_time()
            ref = trace(scene, paths, backend="torch")
            base_cpus.append(time.process_time() - cpu)
        wall, cpu, base = statistics.median(walls), statistics.median(cpus), statistics.median(base_cpus)
        s = tr.summary()
        same_events = tr.events.kind.tolist() == ref.events.kind.tolist() and bool(
            torch.equal(tr.events.step, ref.events.step)
        )
        row = {
            "paths": n,
            "steps": conf.steps,
            "wall_s": wall,
            "us_per_path_step": cpu / (n * conf.steps) * 1e6,
            "torch_us_per_path_step": base / (n * conf.steps) * 1e6,
            "speedup": base / cpu,
            "max_theta_difference": float((tr.theta - ref.theta).abs().max()),
            "same_status": bool(torch.equal(tr.status, ref.status)),
            "same_events": same_events,
            "load": max(load0, _load()),
            "converged_rate": s["converged_rate"],
            "folds": s["events_fold"],
            "pitchforks": s["events_pitchfork"],
            "jumps_unresolved": s["events_jump"],
            "mean_substeps": s["mean_substeps"],
            "mean_iterations": s["mean_iterations"],
        }
        result["batches"].append(row)
        echo(
            f"  {n} paths × {conf.steps} steps: {wall:.2f} s, {row['us_per_path_step']:.1f} CPU µs/path-step "
            f"(backend torch {row['torch_us_per_path_step']:.0f}, {row['speedup']:.0f}×), "
            f"{int(s['events_fold'])} folds, load {row['load']:.2f}"
        )
    m = min(conf.solve_subset, conf.n_paths * (conf.steps + 1))
    flat = paths.reshape(-1, paths.shape[-1])[
        torch.linspace(0, paths.shape[0] * paths.shape[1] - 1, m).long()
    ]
    start = time.perf_counter()
    scene.solve(flat)
    result["solve_us_per_state"] = (time.perf_counter() - start) / m * 1e6
    result["folds"] = _fold_errors(conf, echo)
    return result


def markdown(result: dict[str, Any], conf: TraceBenchConfig) -> str:
    rows = [
        [
            r["paths"],
            r["steps"],
            r["wall_s"],
            r["us_per_path_step"],
            r["torch_us_per_path_step"],
            f"{r['speedup']:.0f}×",
            f"{r['max_theta_difference']:.1e}",
            "yes" if r["same_status"] and r["same_events"] else "no",
            r["folds"],
            r["mean_substeps"],
            r["mean_iterations"],
            r["load"],
        ]
        for r in result["batches"]
    ]
    big = result["batches"][-1]
    verdict = "met" if big["wall_s"] <= conf.target_s else f"missed by {big['wall_s'] - conf.target_s:.1f} s"
    text = [
        f"Rotating-field paths on `{conf.scene}` (|B| up to {conf.max_field * 1e3:.0f} mT, 0 → 360°), one "
        f"torch thread: {conf.n_paths} paths × {conf.steps} steps in {big['wall_s']:.1f} s at load "
        f"{big['load']:.2f} (target {conf.target_s:.0f} s: {verdict}). CPU µs per path-step, medians of "
        f"{conf.repeats} interleaved runs, against `backend=torch` on the same paths (the batched torch "
        "tracer); Δθ the largest state difference between the two.",
        "",
        markdown_table(
            [
                "paths",
                "steps",
                "wall s",
                "µs/path-step",
                "backend torch",
                "ratio",
                "max Δθ (rad)",
                "same statuses, events",
                "folds",
                "sub-steps/step",
                "Newton it/step",
                "load",
            ],
            rows,
        ),
        "",
        f"Default-rule solve of the same actuations from rest: {result['solve_us_per_state']:.0f} µs/state.",
        "",
        "Fold location against the tip-magnet formula (exact fold on the chord between samples):",
        "",
        markdown_table(
            ["β", "folds", "angles (deg)", "max error (steps)"],
            [
                [f["beta"], f["folds"], ", ".join(f"{a:.4f}" for a in f["angles_deg"]), f["max_error_steps"]]
                for f in result["folds"]
            ],
        ),
    ]
    return "\n".join(text)


def plot(result: dict[str, Any], path: Path) -> Path:
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(10, 4))
    b = result["batches"]
    ax.loglog(
        [r["paths"] for r in b],
        [r["us_per_path_step"] for r in b],
        "o-",
        label="default backend (compiled loop)",
    )
    ax.loglog([r["paths"] for r in b], [r["torch_us_per_path_step"] for r in b], "s--", label="backend torch")
    ax.axhline(result["solve_us_per_state"], color="C3", ls="--", label="default-rule solve per state")
    style_axes(ax, "paths traced together", "µs per path-step (one thread)")
    f = result["folds"]
    bx.semilogy([x["beta"] for x in f], [max(x["max_error_steps"], 1e-16) for x in f], "s-")
    bx.axhline(1e-6, color="k", ls=":", label="requirement (1e-6 of a step)")
    style_axes(bx, "β = m|B|L/EI", "fold location error (steps)")
    return save_figure(fig, path)


def run(cfg: Mapping[str, Any], out_dir: Path, quick: bool, echo: Echo) -> SuiteReport:
    """The ``trace`` suite of ``morphnet-bench``."""
    conf = config_from(cfg, quick)
    result = bench_trace(conf, echo)
    figure = plot(result, out_dir / "trace_throughput.png")
    return suite_report("trace", conf, result, markdown(result, conf), [figure])
