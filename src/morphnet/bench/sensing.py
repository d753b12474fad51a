"""Measured shapes: labels of noisy, unevenly sampled centrelines, state estimation, throughput.

References are known equilibria of every shipped scene (random actuations, the default branch), measured
synthetically (:func:`morphnet.morphology.measurements.synthetic`: ``n_points`` at sorted uniform random arc
lengths over the robot, ends included, isotropic Gaussian noise ``σ = noise·L``). For each noise level:

* **labels** (``initial``, ``distal``, ``max``) against ``describe`` of the true equilibrium: the raw
  sign-change count of the noisy points (``describe`` on the segment directions), the persistence count
  (:func:`morphnet.morphology.points.describe_points`, directions estimated from the points; ``initial`` also
  along
  the known base tangent +z), and the labels of the fitted shape (:func:`morphnet.sensing.fit`); the share
  of persistence labels flagged ambiguous and the error among the others;
* **fit**: median tip error, error of the actuation in standard deviations along its identifiable
  directions (eigen-directions of the information matrix) and the coverage of the 1σ/2σ intervals of the
  actuation and of the tip position (calibrated: 68 %/95 %);
* **throughput** of :func:`morphnet.sensing.fit` on ``mag3_planar`` (one batch, the start pool built inside
  the call and separately, one torch thread), the default backend (the compiled kernel) against the torch
  path in the same run.

The persistence ``max`` costs ~0.1 s per noisy curve (a branch and bound), so it runs on the first
``n_max`` curves of each case.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from morphnet import sensing
from morphnet.bench import report
from morphnet.bench.report import Echo, SuiteReport, markdown_table, save_figure, suite_report
from morphnet.morphology import morse
from morphnet.morphology import points as morse_points
from morphnet.morphology.measurements import synthetic
from morphnet.physics.config import list_scenes
from morphnet.physics.feasible import random_actuations
from morphnet.physics.scene import Scene

__all__ = ["SensingBenchConfig", "bench_sensing", "config_from", "plot_fit", "plot_labels", "run"]

STRATEGIES = ("initial", "distal", "max")
METHODS = ("raw", "persistence", "fit")
LEGEND = {"raw": "raw sign changes", "persistence": "persistence count", "fit": "fitted-shape label"}


@dataclass
class SensingBenchConfig:
    """Sizes of the sensing benchmark (``conf/bench/sensing.yaml``)."""

    scenes: tuple[str, ...] = field(default_factory=lambda: tuple(list_scenes()))
    noise: tuple[float, ...] = (0.0, 0.0025, 0.005, 0.01, 0.015, 0.02)
    n: int = 150
    n_max: int = 40
    n_points: int = 40
    seed: int = 0
    throughput_n: int = 512
    throughput_noise: float = 0.005
    throughput_repeats: int = 3


def _whitened(res: sensing.FitResult, truth: torch.Tensor) -> torch.Tensor:
    """Parameter errors along the identifiable eigen-directions of the information matrix, in σ."""
    lam, vec = torch.linalg.eigh(res.information)
    good = lam > 1e-10 * lam.amax(-1, keepdim=True)
    z = (vec.transpose(1, 2) @ (res.params - truth)[..., None])[..., 0] * lam.clamp_min(0).sqrt()
    return z[good]


def _tip_whitened(res: sensing.FitResult, tip: torch.Tensor) -> torch.Tensor:
    lam, vec = torch.linalg.eigh(res.tip_covariance)
    z = (vec.transpose(1, 2) @ (res.tip - tip)[..., None])[..., 0] / lam.clamp_min(1e-300).sqrt()
    return z[lam > 1e-12 * lam.amax(-1, keepdim=True)]


def _case(scene_name: str, noise: float, conf: SensingBenchConfig, k: int) -> dict[str, Any]:
    """Every measurement of one scene at one noise level."""
    scene = Scene.from_config(scene_name)
    rng = np.random.default_rng([conf.seed, k])
    u = torch.as_tensor(random_actuations(*scene.bounds, scene.field_max, conf.n, rng))
    eq = scene.solve(u)
    ok = eq.converged & eq.stable
    u, positions, tangents = u[ok], eq.positions[ok], eq.tangents[ok]
    sigma = noise * scene.length
    m = synthetic(positions, conf.n_points, sigma, torch.Generator().manual_seed(conf.seed + k))
    seg = m.points[:, 1:] - m.points[:, :-1]
    seg = seg / torch.linalg.vector_norm(seg, dim=-1, keepdim=True)
    start = time.perf_counter()
    res = sensing.fit(scene, m.points, max(sigma, 1e-6 * scene.length))
    fit_s = time.perf_counter() - start
    out: dict[str, Any] = {"scene": scene_name, "noise": noise, "n": int(ok.sum()), "fit_seconds": fit_s}
    for s in STRATEGIES:
        truth = morse.describe(tangents, s).count
        pick = slice(0, conf.n_max) if s == "max" else slice(None)
        pers = morse_points.describe_points(m.points[pick], s, noise=sigma)
        wrong = pers.count != truth[pick]
        out[s] = {
            "raw": float((morse.describe(seg, s).count != truth).double().mean()),
            "persistence": float(wrong.double().mean()),
            "fit": float((res.labels[s].count != truth).double().mean()),
            "ambiguous": float(pers.ambiguous.double().mean()),
            "persistence_unflagged": float(wrong[~pers.ambiguous].double().mean())
            if (~pers.ambiguous).any()
            else 0.0,
            "exact_bound": float(pers.exact.double().mean()),
        }
    along = morse_points.describe_points(m.points, [0.0, 0.0, 1.0], noise=sigma)
    out["initial"]["persistence_known_base"] = float(
        (along.count != morse.describe(tangents, "initial").count).double().mean()
    )
    z, zt = _whitened(res, u), _tip_whitened(res, positions[:, -1])
    tip_err = torch.linalg.vector_norm(res.tip - positions[:, -1], dim=-1) / scene.length
    out["fit_stats"] = {
        "tip_error_median": float(tip_err.median()),
        "tip_error_p95": float(tip_err.quantile(0.95)),
        "u_error_sigma_median": float(z.abs().median()) if z.numel() else math.nan,
        "cover1": float((z.abs() < 1).double().mean()) if z.numel() else math.nan,
        "cover2": float((z.abs() < 2).double().mean()) if z.numel() else math.nan,
        "tip_cover1": float((zt.abs() < 1).double().mean()),
        "tip_cover2": float((zt.abs() < 2).double().mean()),
        "identifiable": float(res.identifiable.double().mean()),
        "converged": float(res.converged.double().mean()),
        "chi2_per_dof_median": float((res.chi2 / res.dof.clamp_min(1)).median()),
    }
    return out


def _timed(fn: Any) -> tuple[Any, float, float]:
    """``fn()``, its wall and CPU seconds."""
    cpu0, start = time.process_time(), time.perf_counter()
    out = fn()
    return out, time.perf_counter() - start, time.process_time() - cpu0


def throughput(conf: SensingBenchConfig) -> dict[str, Any]:
    """Fits per second on ``mag3_planar``: one call (pool included) and with a prebuilt pool, for the default
    backend (the compiled kernel where numba imports) and the torch path (the baseline) in the same process,
    interleaved, medians of ``throughput_repeats``; their largest difference in the fitted actuation and
    whether statuses and labels agree."""
    scene = Scene.from_config("mag3_planar")
    rng = np.random.default_rng(conf.seed + 99)
    u = torch.as_tensor(random_actuations(*scene.bounds, scene.field_max, conf.throughput_n, rng))
    eq = scene.solve(u)
    sigma = conf.throughput_noise * scene.length
    m = synthetic(eq.positions, conf.n_points, sigma, torch.Generator().manual_seed(conf.seed + 99))
    n = conf.throughput_n
    backends = {"": sensing.FitOptions(), "torch_": sensing.FitOptions(backend="torch")}
    times: dict[str, list[float]] = {}
    fits = {}
    for opts in backends.values():
        sensing.fit(scene, m.points[:8], sigma, options=opts)  # warm-up (and the kernels' compilation)
    for _ in range(conf.throughput_repeats):
        for key, opts in backends.items():
            fits[key], wall, cpu = _timed(lambda o=opts: sensing.fit(scene, m.points, sigma, options=o))
            pool, pool_s, _ = _timed(lambda o=opts: sensing.initial_pool(scene, o))
            _, pooled, pooled_cpu = _timed(
                lambda o=opts, p=pool: sensing.fit(scene, m.points, sigma, pool=p, options=o)
            )
            for name, value in (("wall", wall), ("cpu", cpu), ("pooled", pooled), ("pooled_cpu", pooled_cpu),
                                ("pool", pool_s)):  # fmt: skip
                times.setdefault(key + name, []).append(value)
    med = {k: float(np.median(v)) for k, v in times.items()}
    out: dict[str, Any] = {"n": n, "repeats": conf.throughput_repeats}
    for key in backends:
        res = fits[key]
        out |= {
            f"{key}fits_per_s": n / med[key + "wall"],
            f"{key}fits_per_cpu_s": n / med[key + "cpu"],
            f"{key}fits_per_s_prebuilt_pool": n / med[key + "pooled"],
            f"{key}fits_per_cpu_s_prebuilt_pool": n / med[key + "pooled_cpu"],
            f"{key}pool_seconds": med[key + "pool"],
            f"{key}converged": float(res.converged.double().mean()),
            f"{key}median_iterations": float(res.iterations.double().median()),
        }
    fused, ref = fits[""], fits["torch_"]
    return out | {
        "backend": "fused" if sensing.uses_kernel(scene) else "torch",
        "speedup_cpu": out["fits_per_cpu_s"] / out["torch_fits_per_cpu_s"],
        "max_u_difference": float((fused.u - ref.u).abs().max() / scene.field_max),
        "same_status": bool(torch.equal(fused.status, ref.status)),
        "same_labels": all(torch.equal(fused.labels[s].count, ref.labels[s].count) for s in fused.labels),
        "threads": torch.get_num_threads(),
        "load": " ".join(f"{x:.2f}" for x in os.getloadavg()),
    }


def bench_sensing(conf: SensingBenchConfig, echo: Echo = print) -> dict[str, Any]:
    """Every case and the throughput (see the module docstring)."""
    cases = []
    k = 0
    for name in conf.scenes:
        for noise in conf.noise:
            start = time.perf_counter()
            cases.append(_case(name, noise, conf, k))
            k += 1
            c = cases[-1]
            echo(
                f"{name} σ={100 * noise:.2f}% L: initial raw/pers/fit "
                f"{c['initial']['raw']:.2f}/{c['initial']['persistence']:.2f}/{c['initial']['fit']:.2f}, "
                f"tip error {c['fit_stats']['tip_error_median']:.1e} L ({time.perf_counter() - start:.1f} s)"
            )
    tp = throughput(conf)
    echo(f"throughput mag3_planar: {tp['fits_per_s']:.0f} fits/s (load {tp['load']})")
    return {"cases": cases, "throughput": tp}


def _mean_over_scenes(result: Mapping[str, Any], noise: float, strategy: str, key: str) -> float:
    vals = [c[strategy][key] for c in result["cases"] if c["noise"] == noise]
    return float(np.mean(vals)) if vals else math.nan


def plot_labels(result: Mapping[str, Any], path: Path) -> Path:
    """Label error rate against noise (mean over the scenes), raw vs persistence vs fitted shape."""

    import matplotlib.pyplot as plt

    noise = sorted({c["noise"] for c in result["cases"]})
    x = [100 * n for n in noise]
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.2), sharey=True)
    styles = {"raw": ("C3", "o-"), "persistence": ("C0", "s-"), "fit": ("C2", "^-")}
    for ax, s in zip(axes, STRATEGIES, strict=True):
        for method in METHODS:
            color, style = styles[method]
            y = [100 * _mean_over_scenes(result, n, s, method) for n in noise]
            ax.plot(x, y, style, color=color, label=LEGEND[method])
        y = [100 * _mean_over_scenes(result, n, s, "persistence_unflagged") for n in noise]
        ax.plot(x, y, "s--", color="C0", alpha=0.5, label="persistence, unflagged only")
        if s == "initial":
            y = [100 * _mean_over_scenes(result, n, s, "persistence_known_base") for n in noise]
            ax.plot(x, y, "s:", color="C9", label="persistence, known base tangent")
        ax.set_title(f"{s}")
        ax.set_xlabel("noise σ (% of L)")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("labels wrong (%), mean over scenes")
    axes[0].legend(fontsize=8)
    fig.suptitle("Morse labels of measured centrelines against the true equilibrium")
    return save_figure(fig, path)


def plot_fit(result: Mapping[str, Any], path: Path) -> Path:
    """Tip error and interval coverage of the fit against noise, per scene (the noise-free cases, fitted with
    a nominal σ of 10⁻⁶ L, have no meaningful coverage and are left out)."""

    import matplotlib.pyplot as plt

    scenes = sorted({c["scene"] for c in result["cases"]})
    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 4.2))
    for i, name in enumerate(scenes):
        cs = sorted(
            (c for c in result["cases"] if c["scene"] == name and c["noise"] > 0), key=lambda c: c["noise"]
        )
        x = [100 * c["noise"] for c in cs]
        a.plot(x, [100 * c["fit_stats"]["tip_error_median"] for c in cs], "o-", color=f"C{i}", label=name)
        b.plot(x, [100 * c["fit_stats"]["tip_cover1"] for c in cs], "o-", color=f"C{i}", label=f"{name} tip")
        b.plot(x, [100 * c["fit_stats"]["cover1"] for c in cs], "x--", color=f"C{i}")
    b.axhline(68.3, color="k", lw=0.8)
    a.set_xlabel("noise σ (% of L)")
    a.set_ylabel("median tip error (% of L)")
    a.grid(alpha=0.3)
    a.legend(fontsize=7)
    b.set_xlabel("noise σ (% of L)")
    b.set_ylabel("1σ coverage (%): tip (o), identifiable actuation (x)")
    b.set_ylim(0, 100)
    b.grid(alpha=0.3)
    fig.suptitle("State estimation from measured centrelines")
    return save_figure(fig, path)


def markdown(result: Mapping[str, Any]) -> str:
    noise = sorted({c["noise"] for c in result["cases"]})
    rows = []
    for n in noise:
        row: list[Any] = [f"{100 * n:.2f}"]
        for s in STRATEGIES:
            row.append(" / ".join(f"{100 * _mean_over_scenes(result, n, s, m):.1f}" for m in METHODS))
        row.append(f"{100 * _mean_over_scenes(result, n, 'initial', 'persistence_known_base'):.1f}")
        row.append(f"{100 * _mean_over_scenes(result, n, 'initial', 'ambiguous'):.0f}")
        rows.append(row)
    labels = markdown_table(
        [
            "σ (% L)",
            "initial raw/pers/fit (%)",
            "distal",
            "max",
            "initial pers, known base",
            "initial ambiguous %",
        ],
        rows,
    )
    fit_rows = [
        [
            c["scene"],
            f"{100 * c['noise']:.2f}",
            f"{c['fit_stats']['tip_error_median'] * 100:.3f}",
            f"{c['fit_stats']['cover1'] * 100:.0f} / {c['fit_stats']['cover2'] * 100:.0f}",
            f"{c['fit_stats']['tip_cover1'] * 100:.0f} / {c['fit_stats']['tip_cover2'] * 100:.0f}",
            f"{c['fit_stats']['identifiable'] * 100:.0f}",
            f"{c['fit_stats']['converged'] * 100:.0f}",
            f"{c['n'] / c['fit_seconds']:.0f}",
        ]
        for c in result["cases"]
    ]
    fit = markdown_table(
        ["scene", "σ (% L)", "tip error median (% L)", "u 1σ/2σ cover (%)", "tip 1σ/2σ cover (%)",
         "identifiable (%)", "converged (%)", "fits/s"],
        fit_rows,
    )  # fmt: skip
    tp = result["throughput"]

    def same(flag: bool) -> str:
        return "equal" if flag else "DIFFERENT"

    return (
        "Label error rates (mean over the scenes; raw sign changes / persistence count / fitted shape):\n\n"
        f"{labels}\n\nFit per scene and noise level:\n\n{fit}\n\n"
        f"Throughput on mag3_planar ({tp['n']} fits, one call, {tp['threads']} thread(s), "
        f"load {tp['load']}, backend {tp['backend']}, medians of {tp['repeats']}): "
        f"{tp['fits_per_s']:.0f} fits/s ({tp['fits_per_cpu_s']:.0f} per CPU second); with a prebuilt pool "
        f"{tp['fits_per_s_prebuilt_pool']:.0f} fits/s ({tp['fits_per_cpu_s_prebuilt_pool']:.0f} per CPU "
        f"second; pool {tp['pool_seconds']:.3f} s); converged {100 * tp['converged']:.1f} %, median "
        f"{tp['median_iterations']:.0f} iterations. Baseline, the torch path in the same run: "
        f"{tp['torch_fits_per_cpu_s']:.0f} fits per CPU second "
        f"({tp['torch_fits_per_cpu_s_prebuilt_pool']:.0f} with the pool prebuilt): "
        f"{tp['speedup_cpu']:.1f}× in CPU time; fitted actuations within "
        f"{tp['max_u_difference']:.1e} of the field range, statuses {same(tp['same_status'])}, "
        f"labels {same(tp['same_labels'])}."
    )


def config_from(cfg: Mapping[str, Any], quick: bool) -> SensingBenchConfig:
    """A :class:`SensingBenchConfig` from a ``bench.sensing`` section (``quick_overrides`` when quick)."""
    return report.suite_config(SensingBenchConfig, cfg, quick, "sensing")


def run(cfg: Mapping[str, Any], out_dir: Path, quick: bool, echo: Echo) -> SuiteReport:
    """The ``sensing`` suite of ``morphnet-bench``."""
    conf = config_from(cfg, quick)
    result = bench_sensing(conf, echo)
    figures = [
        plot_labels(result, out_dir / "sensing_labels_vs_noise.png"),
        plot_fit(result, out_dir / "sensing_fit_vs_noise.png"),
    ]
    return suite_report("sensing", conf, result, markdown(result), figures)
