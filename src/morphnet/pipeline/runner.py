"""The end-to-end job behind ``morphnet-pipeline``: data → training → evaluation → morphology figures →
inverse targets, one report folder (``report.md``, ``report.json``, ``figures/``)."""

from __future__ import annotations

import dataclasses
import os
import platform
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import torch

from morphnet.bench.report import SuiteReport, markdown_table, write_report
from morphnet.physics.scene import Scene
from morphnet.pipeline import data, inverse, morphology, surrogate
from morphnet.pipeline.cluster import launcher_settings
from morphnet.pipeline.config import TOP_KEYS, PipelineConfig
from morphnet.pipeline.context import Context
from morphnet.pipeline.progress import StageClock
from morphnet.util.progress import format_seconds
from morphnet.util.slurm import require_accounting

__all__ = ["STAGES", "estimates", "run", "run_stages"]

STAGES: list[tuple[str, Callable[[Context], SuiteReport]]] = [
    ("data", data.run),
    ("training", surrogate.train),
    ("evaluation", surrogate.evaluate),
    ("morphology", morphology.run),
    ("inverse", inverse.run),
]

# nominal one-thread rates of a 2-core machine (mag3_planar, N = 20), only for the ETA display
_GEN_PER_S = 3000.0
_TRAIN_SAMPLE_EPOCHS_PER_S = 50_000.0
_PREDICT_PER_S = 4e5
_EXACT_PER_S = 2500.0
_TARGET_S = 0.4


def estimates(cfg: PipelineConfig, solve_factor: float = 1.0) -> list[tuple[str, float]]:
    """Rough seconds per stage from the sizes at nominal mag3_planar rates; ``solve_factor`` scales the
    solve-bound parts (the scene's measured time per equilibrium over the nominal one)."""
    grid = cfg.grid_nx * cfg.grid_ny + cfg.n_shapes
    f = solve_factor
    return [
        ("data", f * (cfg.n_train + cfg.n_test) / (_GEN_PER_S * min(cfg.workers, os.cpu_count() or 1)) + 2.0),
        ("training", 0.95 * cfg.n_train * cfg.epochs / _TRAIN_SAMPLE_EPOCHS_PER_S + 8.0),
        ("evaluation", 4 * cfg.n_predict / _PREDICT_PER_S + f * cfg.n_exact / _EXACT_PER_S + 4.0),
        ("morphology", f * grid / _EXACT_PER_S + 6.0),
        ("inverse", f * 2 * cfg.n_targets * _TARGET_S + 0.5 * cfg.n_inverse_figures + 2.0),
    ]


def solve_cost_factor(scene: Scene, solver_cfg: Mapping[str, Any], n: int = 512) -> float:
    """Measured time per equilibrium of ``scene`` (a probe solve of ``n`` random actuations, after a tiny
    warm-up) over the nominal planar one, at least 1/4 — only for the ETA display."""
    import numpy as np

    from morphnet.physics.equilibrium import SolverOptions
    from morphnet.physics.feasible import random_actuations

    options = SolverOptions.from_mapping(solver_cfg)
    u = random_actuations(*scene.bounds, scene.field_max, n, np.random.default_rng(0))
    scene.solve(u[:4], options=options)
    start = time.perf_counter()
    scene.solve(u, options=options)
    return max((time.perf_counter() - start) / n * _GEN_PER_S, 0.25)


def run_stages(ctx: Context, names: Sequence[str]) -> tuple[list[SuiteReport], Context, dict[str, float]]:
    """The stages ``names`` in this process (a Slurm job of ``launcher=slurm``): their reports, the
    context as they left it (commands) and their durations."""
    clock = StageClock([(n, 0.0) for n in names], ctx.echo)
    stages = dict(STAGES)
    reports = []
    for name in names:
        clock.start(name)
        reports.append(stages[name](ctx))
        clock.stop()
    ctx.state.pop("surrogate", None)  # a model object: the caller reloads what it needs from the files
    return reports, ctx, dict(clock.durations)


def _final_stages_on_slurm(ctx: Context, clock: StageClock) -> list[SuiteReport]:
    """The stages after training as one Slurm job; its context's commands and the stage times come back."""
    from morphnet.util.slurm import Failure, failure_line

    assert ctx.slurm is not None
    names = [n for n, _ in STAGES[2:]]
    clock.start(names[0])
    ctx.say(f"{', '.join(names)}: one Slurm job")

    def describe(f: Failure) -> str:
        return failure_line(", ".join(names), f, rerun=f"the same command with out={ctx.out}")

    folder = ctx.out / "slurm" / "final"
    remote = dataclasses.replace(ctx, echo=print, slurm=None)
    reports, done, durations = ctx.slurm.run(
        run_stages, [[remote, names]], folder, "morphnet-pipeline", describe, echo=ctx.say
    )[0]
    clock.stop()
    clock.durations.update(durations)  # each stage's own time inside the job
    ctx.commands[:] = done.commands
    ctx.state.update(done.state)
    return list(reports)


def _load() -> str:
    try:
        return ", ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:  # pragma: no cover - not on every platform
        return "n/a"


def _overview(
    ctx: Context, clock: StageClock, reports: Sequence[SuiteReport], info: dict[str, Any]
) -> SuiteReport:
    stage_rows = [
        [name, f"{clock.durations.get(name, float('nan')):.1f}", f"{est:.0f}"] for name, est in clock.stages
    ]
    stage_rows.append(
        ["total (incl. set-up)", f"{info['total_s']:.1f}", f"{sum(e for _, e in clock.stages):.0f}"]
    )
    ev = next(r for r in reports if r.name == "surrogate evaluation").data
    inv = next(r for r in reports if r.name == "inverse").data
    key_rows = [
        [f"test accuracy `{s}`", f"{r['accuracy']:.3%}", f"majority class {r['majority_accuracy']:.3%}"]
        for s, r in ev["test"].items()
    ]
    key_rows.append(
        [
            "surrogate vs exact solve + label",
            f"{ev['speedup']:.0f}× faster",
            f"{ev['predict_samples_per_s']:.3g} vs {ev['exact_samples_per_s']:.3g} samples/s",
        ]
    )
    for m in ("cold", "warm"):
        d = inv[m]
        key_rows.append(
            [
                f"inverse, {m} starts",
                f"{d['success_rate']:.0%} verified",
                f"{d['wall_s']:.2f} s for {inv['n_targets']} targets, "
                f"{int(d['total_iterations'])} iterations",
            ]
        )
    commands = "\n".join(f"# {stage}\n{cmd}" for stage, cmd in ctx.commands)
    md = "\n\n".join(
        [
            markdown_table(["result", "value", "detail"], key_rows),
            "Stage times (s) against the a-priori estimate:",
            markdown_table(["stage", "time (s)", "estimate (s)"], stage_rows),
            f"Machine: {info['machine']}; torch {info['torch']}, {info['threads']} thread(s); load average "
            f"(1, 5, 15 min) {info['load_start']} at the start, {info['load_end']} at the end.",
            "Every stage on its own (same files, same settings):\n\n```bash\n" + commands + "\n```",
        ]
    )
    return SuiteReport(
        "overview", md, data={**info, "stage_seconds": dict(clock.durations), "commands": ctx.commands}
    )


def run(
    cfg: Mapping[str, Any], overrides: Sequence[str] = (), echo: Callable[[str], None] = print
) -> dict[str, Any]:
    """Run the whole pipeline.

    Args:
        cfg: the composed ``conf/pipeline.yaml`` as a plain mapping (``scene``, ``solver``, ``pipeline``,
            ``out``, ``threads``, ``progress``); unknown keys are errors.
        overrides: ``scene``/``solver`` overrides that rebuild ``cfg``'s scene in the stage commands
            (default: ``scene=<scene name>``).
        echo: where progress lines go.

    Returns:
        The summary: ``report`` (report.md path), ``out``, ``total_s`` and the key numbers.
    """
    t0 = time.perf_counter()
    unknown = sorted(set(cfg) - TOP_KEYS)
    if unknown:
        raise ValueError(f"{unknown[0]}: unknown key (allowed: {', '.join(sorted(TOP_KEYS - {'hydra'}))})")

    pc = PipelineConfig.from_mapping(dict(cfg["pipeline"]))
    out = Path(str(cfg["out"]))
    threads = None if cfg.get("threads") in (None, 0) else int(cfg["threads"])
    if threads:
        torch.set_num_threads(threads)
    scene_cfg, solver_cfg = dict(cfg["scene"]), dict(cfg.get("solver") or {})
    scene = Scene.from_config(scene_cfg)
    ov = list(overrides) or [f"scene={scene.name}"]
    slurm = launcher_settings(cfg.get("launcher"))
    if slurm:
        require_accounting()  # before anything runs: the launcher sees the jobs end through sacct
    progress = bool(cfg.get("progress", True))
    ctx = Context(pc, scene_cfg, solver_cfg, scene, out, ov, threads, progress, echo, slurm)
    load_start = _load()
    out.mkdir(parents=True, exist_ok=True)
    plan = estimates(pc, solve_cost_factor(scene, solver_cfg))
    echo(
        f"morphnet-pipeline: scene {scene.name}, {pc.n_train} train + {pc.n_test} test samples, "
        f"{pc.hidden}x{pc.depth} MLP × {pc.epochs} epochs, {pc.n_targets} inverse targets → {out}\n"
        f"estimated {format_seconds(sum(e for _, e in plan))} (a probe solve sized the solver stages); "
        f"load average {load_start}"
    )
    clock = StageClock(plan, echo)
    clock.start_time = t0
    reports = []
    for name, stage in STAGES[: 2 if slurm else None]:
        clock.start(name)
        reports.append(stage(ctx))
        clock.stop(reused=bool(reports[-1].data.get("reused")))
    if slurm:
        reports += _final_stages_on_slurm(ctx, clock)
    info: dict[str, Any] = {
        "scene": scene.name,
        "out": str(out),
        "total_s": time.perf_counter() - t0,
        "machine": f"{platform.machine()} {platform.processor() or ''}".strip() + f", {os.cpu_count()} CPUs",
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "load_start": load_start,
        "load_end": _load(),
        "pipeline": {k: v for k, v in vars(pc).items()},
    }
    overview = _overview(ctx, clock, reports, info)
    preamble = (
        f"Scene `{scene.name}`, run folder `{out}` — generated by `morphnet-pipeline` in "
        f"{format_seconds(info['total_s'])}."
    )
    md = write_report([overview, *reports], out, f"morphnet pipeline: {scene.name}", preamble)
    ev = reports[2].data
    inv = reports[4].data
    total = time.perf_counter() - t0
    summary = {
        "report": str(md),
        "out": str(out),
        "total_s": total,
        "accuracy": {s: r["accuracy"] for s, r in ev["test"].items()},
        "majority_accuracy": {s: r["majority_accuracy"] for s, r in ev["test"].items()},
        "speedup": ev["speedup"],
        "inverse_success": {m: inv[m]["success_rate"] for m in ("cold", "warm")},
        "inverse_wall_s": {m: inv[m]["wall_s"] for m in ("cold", "warm")},
        "stage_seconds": dict(clock.durations),
    }
    echo(_summary_text(summary, ev, inv, out, info["load_end"]))
    return summary


def _summary_text(
    summary: Mapping[str, Any], ev: Mapping[str, Any], inv: Mapping[str, Any], out: Path, load: str
) -> str:
    """The closing lines: where the report is, the key numbers and the total time."""
    n_fig = len(list((out / "figures").glob("*.png")))
    lines = [
        "",
        "══ summary ══",
        f"report: {summary['report']} (+ report.json, {n_fig} figures in {out / 'figures'})",
    ]
    for s, acc in summary["accuracy"].items():
        lines.append(
            f"  {s:>8}: test accuracy {acc:.3%} (majority class {summary['majority_accuracy'][s]:.3%})"
        )
    lines.append(
        f"  surrogate {ev['predict_samples_per_s']:.3g} samples/s vs exact solve + label "
        f"{ev['exact_samples_per_s']:.3g} samples/s: {ev['speedup']:.0f}× faster"
    )
    lines.append(
        f"  inverse ({inv['n_targets']} targets): cold starts {inv['cold']['success_rate']:.0%} verified in "
        f"{inv['cold']['wall_s']:.2f} s, warm starts {inv['warm']['success_rate']:.0%} in "
        f"{inv['warm']['wall_s']:.2f} s"
    )
    stages = ", ".join(f"{k} {format_seconds(v)}" for k, v in summary["stage_seconds"].items())
    lines.append(f"total {format_seconds(summary['total_s'])} ({stages}); load average {load}")
    return "\n".join(lines)
