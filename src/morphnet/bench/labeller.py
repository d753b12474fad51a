"""Morse labeller: throughput, and the sampled spherical search against the exact maximum.

Curves are random walks of unit tangents (``n_links`` links, base along +z, about ``step`` rad of turning
per link) and, optionally, equilibrium shapes of a spatial scene (random fields). The exact ``max``
strategy (arrangement of the great circles ``t_k^⊥``, :func:`morphnet.morphology.morse.describe`) is the
reference;
the ``sampled`` strategy (best of K Fibonacci-sphere directions, the seed's method) can only miss the
maximum: its error rate (share of curves whose count is below the exact maximum) and mean deficit are
measured against the time per curve for several K. Every timing is the median of ``repeats`` runs after
one warm-up run; the CPU column (process time over all threads, per curve) is the steadier figure on a
shared machine (run with one torch thread there: spinning OpenMP workers that wait for a busy core
multiply the time of every small op).

The ``robustness`` measurement (:func:`robustness`) labels a spatial scene's equilibria with the robust
``max`` (docs/physics.md §6.3) and compares the label with float32 copies of the tangents, tangents
perturbed at rounding level and the same fields solved on a finer chain — at the default τ and at the τ
of the discretisation error estimate — and times it against ``max_exact``.
"""

from __future__ import annotations

import functools
import platform
import statistics
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from morphnet.bench import report
from morphnet.bench.report import Echo, SuiteReport, markdown_table, save_figure, style_axes, suite_report
from morphnet.morphology import morse
from morphnet.physics.scene import Scene

__all__ = [
    "LabellerBenchConfig",
    "bench_labeller",
    "equilibrium_tangents",
    "markdown",
    "measure",
    "plot_sampled",
    "random_walk",
    "run",
    "sampled_rows",
    "throughput",
]


@dataclass
class LabellerBenchConfig:
    """Sizes of the labeller benchmark (``conf/bench/labeller.yaml``)."""

    n_links: int = 21
    step: float = 0.45
    n_fixed: int = 200_000
    n_max: int = 20_000
    n_sampled: int = 2_000
    n_directions: list[int] = field(default_factory=lambda: [20, 50, 200, 1000, 5000])
    repeats: int = 5
    equilibria: dict[str, Any] = field(
        default_factory=lambda: {"scene": "mag3_spatial", "n": 1000, "seed": 0}
    )
    robustness: dict[str, Any] = field(
        default_factory=lambda: {
            "scene": "mag3_spatial",
            "n": 10_000,
            "n_joints": 80,
            "perturbation": 1e-12,
            "seed": 0,
        }
    )

    def __post_init__(self) -> None:
        for name in ("n_links", "n_fixed", "n_max", "n_sampled", "repeats"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"labeller.{name} must be >= 1, got {getattr(self, name)}")
        self.n_directions = [int(k) for k in self.n_directions]
        if any(k < 1 for k in self.n_directions):
            raise ValueError(f"labeller.n_directions must be >= 1, got {self.n_directions}")
        self.equilibria = dict(self.equilibria or {})
        unknown = sorted(set(self.equilibria) - {"scene", "n", "seed"})
        if unknown:
            raise ValueError(f"labeller.equilibria: unknown key {unknown[0]!r} (allowed: n, scene, seed)")
        self.robustness = dict(self.robustness or {})
        allowed = {"scene", "n", "n_joints", "perturbation", "seed"}
        unknown = sorted(set(self.robustness) - allowed)
        if unknown:
            raise ValueError(
                f"labeller.robustness: unknown key {unknown[0]!r} (allowed: {', '.join(sorted(allowed))})"
            )


def random_walk(batch: int, n_links: int, step: float, seed: int) -> torch.Tensor:
    """``(batch, n_links, 3)`` float64 unit tangents of a random walk starting along +z."""
    g = torch.Generator().manual_seed(seed)
    t = torch.empty(batch, n_links, 3, dtype=torch.float64)
    t[:, 0] = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    for k in range(1, n_links):
        u = t[:, k - 1] + step * torch.randn(batch, 3, dtype=torch.float64, generator=g)
        t[:, k] = u / torch.linalg.vector_norm(u, dim=-1, keepdim=True)
    return t


def equilibrium_tangents(scene_name: str, n: int, seed: int) -> tuple[torch.Tensor, float]:
    """Link tangents of ``n`` stable equilibria of a scene under random fields, and the solve seconds."""
    from morphnet.bench.solver import random_fields

    scene = Scene.from_config(scene_name)
    u = random_fields(scene, n, np.random.default_rng(seed))
    t0 = time.perf_counter()
    eq = scene.solve(u)
    seconds = time.perf_counter() - t0
    ok = eq.converged & eq.stable
    return eq.tangents[ok].double().contiguous(), seconds


def measure(fn: Callable[[], object], repeats: int) -> tuple[float, float]:
    """Median wall and CPU (process) seconds of ``fn`` over ``repeats`` runs, after one warm-up run.

    CPU time counts every thread; on a shared machine it is the steadier of the two.
    """
    fn()
    wall, cpu = [], []
    for _ in range(repeats):
        w0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - w0)
        cpu.append(time.process_time() - c0)
    return statistics.median(wall), statistics.median(cpu)


def throughput(task: str, fn: Callable[[], object], n_curves: int, repeats: int) -> dict[str, Any]:
    """One row of the throughput table."""
    wall, cpu = measure(fn, repeats)
    return {
        "task": task,
        "curves": n_curves,
        "seconds": wall,
        "curves_per_s": n_curves / wall,
        "us_per_curve": 1e6 * wall / n_curves,
        "cpu_us_per_curve": 1e6 * cpu / n_curves,
    }


def sampled_rows(
    curves: torch.Tensor, exact: torch.Tensor, budgets: Sequence[int], repeats: int, source: str
) -> list[dict[str, Any]]:
    """Error rate, deficits and time per curve of the sampled search for every number of directions."""
    rows = []
    for n_dir in budgets:
        wall, cpu = measure(functools.partial(morse.describe, curves, "sampled", n_directions=n_dir), repeats)
        deficit = (exact - morse.describe(curves, "sampled", n_directions=n_dir).count).to(torch.float64)
        rows.append(
            {
                "source": source,
                "n_directions": int(n_dir),
                "curves": len(curves),
                "error_rate": float((deficit > 0).to(torch.float64).mean()),
                "mean_deficit": float(deficit.mean()),
                "max_deficit": int(deficit.max()),
                "min_deficit": int(deficit.min()),
                "us_per_curve": 1e6 * wall / len(curves),
                "cpu_us_per_curve": 1e6 * cpu / len(curves),
            }
        )
    return rows


def _cheap_rows(cfg: LabellerBenchConfig) -> list[dict[str, Any]]:
    fixed = random_walk(cfg.n_fixed, cfg.n_links, cfg.step, seed=0)
    v = torch.tensor([0.3, -0.2, 0.9], dtype=torch.float64)
    n, repeats = cfg.n_fixed, cfg.repeats
    return [
        throughput("morse_number, fixed v", lambda: morse.morse_number(fixed, v), n, repeats),
        throughput('describe, "initial"', lambda: morse.describe(fixed, "initial"), n, repeats),
        throughput("describe, fixed v", lambda: morse.describe(fixed, v), n, repeats),
    ]


def bench_labeller(cfg: LabellerBenchConfig, echo: Echo = print) -> dict[str, Any]:
    """Every measurement (see the module docstring); a JSON-serialisable mapping."""
    repeats = cfg.repeats
    rows = _cheap_rows(cfg)
    echo(
        f"cheap strategies on {cfg.n_fixed} curves: " + ", ".join(f"{r['curves_per_s']:.3g}/s" for r in rows)
    )
    spatial = random_walk(cfg.n_max, cfg.n_links, cfg.step, seed=1)
    rows.append(
        throughput('describe, "max_exact"', lambda: morse.describe(spatial, "max_exact"), cfg.n_max, repeats)
    )
    res = morse.describe(spatial, "max_exact")
    assert torch.equal(morse.morse_number(spatial, res.direction), res.count)
    echo(f"exact max on {cfg.n_max} curves: {rows[-1]['curves_per_s']:.3g}/s")
    exact_row = rows[-1]
    rows.append(
        throughput('describe, "max" (robust)', lambda: morse.describe(spatial, "max"), cfg.n_max, repeats)
    )
    echo(f"robust max on {cfg.n_max} curves: {rows[-1]['curves_per_s']:.3g}/s")
    sample = spatial[: cfg.n_sampled]
    exact = res.count[: cfg.n_sampled]
    exact_rows = [
        {
            "source": "random walk",
            "curves": len(sample),
            "us_per_curve": exact_row["us_per_curve"],
            "cpu_us_per_curve": exact_row["cpu_us_per_curve"],
            "mean_count": float(exact.double().mean()),
            "ambiguous": float(res.ambiguous[: cfg.n_sampled].double().mean()),
        }
    ]
    sampled = sampled_rows(sample, exact, cfg.n_directions, repeats, "random walk")
    echo(
        "sampled search (random walks): "
        + ", ".join(f"K={r['n_directions']} {r['error_rate']:.1%}" for r in sampled)
    )
    eq_info: dict[str, Any] = {}
    n_eq = int(cfg.equilibria.get("n", 0) or 0)
    if n_eq > 0:
        name = str(cfg.equilibria.get("scene", "mag3_spatial"))
        tangents, solve_s = equilibrium_tangents(name, n_eq, int(cfg.equilibria.get("seed", 0)))
        wall, cpu = measure(lambda: morse.describe(tangents, "max_exact"), repeats)
        res_eq = morse.describe(tangents, "max_exact")
        source = f"{name} equilibria"
        exact_rows.append(
            {
                "source": source,
                "curves": len(tangents),
                "us_per_curve": 1e6 * wall / max(len(tangents), 1),
                "cpu_us_per_curve": 1e6 * cpu / max(len(tangents), 1),
                "mean_count": float(res_eq.count.double().mean()),
                "ambiguous": float(res_eq.ambiguous.double().mean()),
            }
        )
        sampled += sampled_rows(tangents, res_eq.count, cfg.n_directions, repeats, source)
        eq_info = {
            "scene": name,
            "solved": n_eq,
            "stable": len(tangents),
            "solve_seconds": solve_s,
            "n_links": int(tangents.shape[1]),
        }
        echo(f"{source}: {len(tangents)} stable shapes ({solve_s:.1f} s to solve)")
    env = {
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "cpu": platform.processor() or platform.machine(),
        "n_links": cfg.n_links,
        "step": cfg.step,
        "repeats": repeats,
        "mean_exact_count": float(res.count.to(torch.float64).mean()),
        "ambiguous_exact": float(res.ambiguous.to(torch.float64).mean()),
    }
    robust: dict[str, Any] = {}
    if int(cfg.robustness.get("n", 0) or 0) > 0:
        robust = robustness(cfg.robustness, min(repeats, 3), echo)
    return {
        "env": env,
        "throughput": rows,
        "exact": exact_rows,
        "sampled": sampled,
        "equilibria": eq_info,
        "robustness": robust,
    }


def robustness(spec: Mapping[str, Any], repeats: int = 1, echo: Echo = print) -> dict[str, Any]:
    """The robust ``max`` label of a scene's equilibria (random fields) against copies of the same shapes:
    float32 tangents, tangents perturbed by ``perturbation`` (independent Gaussian components,
    renormalised) and the chain with ``n_joints`` joints; at the default τ and at the τ of the error
    estimate (:func:`morphnet.morphology.certify.certifiable_tau`, shared by every copy). Also the time of
    ``"max"`` against ``"max_exact"`` and the certified fractions of the ``max`` label.
    """
    from morphnet.bench.solver import random_fields
    from morphnet.morphology.certify import certifiable_tau, certify, estimate_error

    name = str(spec.get("scene", "mag3_spatial"))
    n, seed = int(spec["n"]), int(spec.get("seed", 0))
    n_fine, eps = int(spec.get("n_joints", 80)), float(spec.get("perturbation", 1e-12))
    scene = Scene.from_config(name)
    fine = scene.with_robot(n_joints=n_fine)
    u = random_fields(scene, n, np.random.default_rng(seed))
    t0 = time.perf_counter()
    eq, eq_fine = scene.solve(u), fine.solve(u)
    solve_s = time.perf_counter() - t0
    ok = eq.converged & eq.stable & eq_fine.converged & eq_fine.stable
    t = eq.tangents.double()
    gen = torch.Generator().manual_seed(seed)
    noisy = t + eps * torch.randn(t.shape, dtype=t.dtype, generator=gen)
    copies = {
        "float32": t.float(),
        f"perturbed {eps:g}": noisy / torch.linalg.vector_norm(noisy, dim=-1, keepdim=True),
        f"N = {n_fine}": eq_fine.tangents.double(),
    }
    echo(f"robustness: {int(ok.sum())}/{n} {name} fields stable at N = {scene.n_joints} and {n_fine}")
    wall_e, cpu_e = measure(lambda: morse.describe(t[ok], "max_exact"), repeats)
    wall_r, cpu_r = measure(lambda: morse.describe(t[ok], "max"), repeats)
    error = estimate_error(scene, eq)
    tolerances = {"default τ": None, "τ of the error estimate": certifiable_tau(t, error)}
    rows, certified = [], {}
    for label, tau in tolerances.items():
        ref = morse.describe(t, "max", tau=tau)
        flags, _ = certify(scene, eq, {"max": ref})
        certified[label] = float(flags["max"][ok].double().mean())
        for copy, tc in copies.items():
            got = morse.describe(tc, "max", tau=tau)
            same, flagged = (got.count == ref.count)[ok], (got.ambiguous | ref.ambiguous)[ok]
            rows.append(
                {
                    "tau": label,
                    "copy": copy,
                    "curves": int(ok.sum()),
                    "agree": float(same.double().mean()),
                    "agree_or_flagged": float((same | flagged).double().mean()),
                    "unflagged_disagreements": int((~same & ~flagged).sum()),
                    "flagged": float(flagged.double().mean()),
                }
            )
            r = rows[-1]
            echo(
                f"robustness, {label}, {copy}: agree {r['agree']:.4%}, or flagged {r['agree_or_flagged']:.4%}"
            )
    tau_e = tolerances["τ of the error estimate"]
    assert tau_e is not None
    return {
        "scene": name,
        "n": n,
        "stable": int(ok.sum()),
        "n_joints": [scene.n_joints, n_fine],
        "solve_seconds": solve_s,
        "us_per_curve": {"max_exact": 1e6 * wall_e / int(ok.sum()), "max": 1e6 * wall_r / int(ok.sum())},
        "cpu_us_per_curve": {"max_exact": 1e6 * cpu_e / int(ok.sum()), "max": 1e6 * cpu_r / int(ok.sum())},
        "tau_error_median": float(tau_e[ok].median()),
        "certified": certified,
        "rows": rows,
    }


def markdown(result: Mapping[str, Any]) -> str:
    """The throughput table and the sampled-vs-exact table."""
    env = result["env"]
    head = (
        f"torch {env['torch']}, {env['threads']} thread(s), random walks of K = {env['n_links']} links, "
        f"step {env['step']} rad/link, medians of {env['repeats']} runs after a warm-up."
    )
    tp = markdown_table(
        ["task", "curves", "median s", "curves/s", "µs/curve", "CPU µs/curve"],
        [
            [
                r["task"],
                f"{r['curves']:,}",
                f"{r['seconds']:.4f}",
                f"{r['curves_per_s']:,.0f}",
                f"{r['us_per_curve']:.2f}",
                f"{r['cpu_us_per_curve']:.2f}",
            ]
            for r in result["throughput"]
        ],
    )
    rows: list[list[Any]] = []
    for ex in result["exact"]:
        for r in result["sampled"]:
            if r["source"] == ex["source"]:
                rows.append(
                    [
                        r["source"],
                        f"sampled, {r['n_directions']} directions",
                        f"{r['error_rate']:.1%}",
                        f"{r['mean_deficit']:.3f}",
                        r["max_deficit"],
                        f"{r['us_per_curve']:.1f}",
                    ]
                )
        rows.append([ex["source"], "exact max", "0 %", "0", 0, f"{ex['us_per_curve']:.1f}"])
    sampled = markdown_table(
        ["curves", "method", "wrong maximum", "mean deficit", "max deficit", "µs/curve"], rows
    )
    notes = "; ".join(
        f"{ex['source']}: {ex['curves']} curves, mean exact count {ex['mean_count']:.2f}, "
        f"ambiguous (tiny margin) {ex['ambiguous']:.1%}"
        for ex in result["exact"]
    )
    lines = [
        head,
        "",
        tp,
        "",
        f"Sampled spherical search (the seed's method) against the exact maximum ({notes}):",
    ]
    lines += ["", sampled, *_robustness_markdown(result.get("robustness") or {})]
    return "\n".join(lines)


def _robustness_markdown(rob: Mapping[str, Any]) -> list[str]:
    """The robust label's agreement table (empty without the measurement)."""
    if not rob:
        return []
    table = markdown_table(
        ["tolerance", "copy", "curves", "agree", "agree or flagged", "unflagged disagreements", "flagged"],
        [
            [
                r["tau"],
                r["copy"],
                r["curves"],
                f"{r['agree']:.2%}",
                f"{r['agree_or_flagged']:.2%}",
                r["unflagged_disagreements"],
                f"{r['flagged']:.2%}",
            ]
            for r in rob["rows"]
        ],
    )
    cpu = rob["cpu_us_per_curve"]
    cert = "; ".join(f"{k} {v:.2%}" for k, v in rob["certified"].items())
    return [
        "",
        f"Robust `max` label of {rob['stable']} {rob['scene']} equilibria (N = {rob['n_joints'][0]}) against "
        f"copies of the same shapes (median τ of the error estimate {rob['tau_error_median']:.2g}):",
        "",
        table,
        "",
        f"CPU time per curve: `max` {cpu['max']:.0f} µs, `max_exact` {cpu['max_exact']:.0f} µs "
        f"(ratio {cpu['max'] / cpu['max_exact']:.2f}); certified `max` labels: {cert}.",
    ]


def plot_sampled(result: Mapping[str, Any], path: Path) -> Path:
    """Error rate of the sampled search against the time per curve (points: K), exact max as stars."""

    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for i, ex in enumerate(result["exact"]):
        sel = [r for r in result["sampled"] if r["source"] == ex["source"]]
        t = [r["us_per_curve"] for r in sel]
        e = [100 * r["error_rate"] for r in sel]
        ax.semilogx(t, e, "o-", color=f"C{i}", label=f"sampled, {ex['source']}")
        for r, ti, ei in zip(sel, t, e, strict=True):
            ax.annotate(
                f"K={r['n_directions']}", (ti, ei), textcoords="offset points", xytext=(4, 4), fontsize=7
            )
        ax.semilogx(
            [ex["us_per_curve"]],
            [0.0],
            "*",
            ms=14,
            color=f"C{i}",
            mec="k",
            label=f"exact max, {ex['source']}",
        )
    style_axes(
        ax,
        "time per curve (µs)",
        "curves whose maximal count is missed (%)",
        "Morse labeller: sampled search vs exact maximum",
    )
    return save_figure(fig, path)


def config_from(cfg: Mapping[str, Any], quick: bool) -> LabellerBenchConfig:
    """A :class:`LabellerBenchConfig` from a ``bench.labeller`` section (``quick_overrides`` when quick)."""
    return report.suite_config(LabellerBenchConfig, cfg, quick, "labeller")


def run(cfg: Mapping[str, Any], out_dir: Path, quick: bool, echo: Echo) -> SuiteReport:
    """The ``labeller`` suite of ``morphnet-bench``."""
    conf = config_from(cfg, quick)
    result = bench_labeller(conf, echo)
    figure = plot_sampled(result, out_dir / "labeller_sampled_vs_exact.png")
    return suite_report("labeller", conf, result, markdown(result), [figure])
