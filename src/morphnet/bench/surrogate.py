"""Learned surrogate: accuracy against training time (model size, training samples) and prediction
throughput against the exact solve + label, on data made by the dataset generator.

Pipeline (one process):

1. Data through :func:`morphnet.datagen.generate` (the Python API of ``morphnet-generate``): a training
   file (``seed``) and a test file drawn with another seed (``test_seed``), cached in ``work_dir`` (a
   complete file with the same config is reused; the generator refuses a different config in place).
2. :func:`morphnet.learning.train.train` (the ``morphnet-train`` task, composed with Hydra's ``compose``) for
   each model size × training-set fraction: validation = 5 % of the training file, test = the other-seed
   file.
3. Test accuracy per strategy (all converged test samples, no margin filter) and, in the same process,
   throughput: every trained surrogate on ``n_predict`` random actuations (float32, after a warm-up, best
   of 3) against ``Scene.solve`` + ``morse.label_all`` (the generator's solver and labeller settings,
   float64) on ``n_exact`` random actuations, with 1 thread and with the training thread count.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from morphnet.bench import report
from morphnet.bench.report import Echo, SuiteReport, markdown_table, save_figure, style_axes, suite_report
from morphnet.physics.equilibrium import SolverOptions
from morphnet.physics.scene import Scene

__all__ = [
    "SurrogateBenchConfig",
    "exact_rate",
    "generate",
    "hybrid_rows",
    "markdown",
    "plot_surrogate",
    "predict_rate",
    "run",
    "run_all",
    "throughput",
    "train_one",
]


@dataclass
class SurrogateBenchConfig:
    """Sizes of the surrogate benchmark (``conf/bench/surrogate.yaml``)."""

    scene: str = "mag3_planar"
    n_joints: int | None = None
    n_train: int = 200_000
    n_test: int = 50_000
    seed: int = 1
    test_seed: int = 2
    solver: str = "continuation"
    models: list[list[int]] = field(default_factory=lambda: [[64, 3], [128, 3]])
    fractions: list[float] = field(default_factory=lambda: [0.1, 1.0])
    epochs: int = 20
    experiment: str | None = "mag3_planar"
    extra: list[str] = field(default_factory=list)
    n_predict: int = 1 << 20
    n_exact: int = 4000
    work_dir: str | None = None

    def __post_init__(self) -> None:
        if self.solver not in ("continuation", "direct"):
            raise ValueError(f"surrogate.solver must be continuation or direct, got {self.solver!r}")
        self.models = [[int(h), int(d)] for h, d in self.models]
        self.fractions = [float(f) for f in self.fractions]
        self.extra = [str(x) for x in self.extra]
        for name in ("n_train", "n_test", "epochs", "n_predict", "n_exact"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"surrogate.{name} must be >= 1, got {getattr(self, name)}")

    @property
    def tag(self) -> str:
        return f"{self.scene}{'' if self.n_joints is None else f'_N{self.n_joints}'}_{self.solver}"

    def solver_cfg(self) -> dict[str, Any]:
        """The solver group's defaults as ``morphnet-generate`` passes them (same config hash as the CLI)."""
        from morphnet.physics.config import read_yaml
        from morphnet.util.hydra import conf_dir

        return {**read_yaml(conf_dir() / "solver" / "default.yaml"), "method": self.solver}

    def scene_cfg(self) -> Any:
        from morphnet.physics.config import load_scene_config

        if self.n_joints is None:
            return self.scene
        cfg = load_scene_config(self.scene)
        cfg["robot"]["n_joints"] = self.n_joints
        return cfg


def generate(
    scene_cfg: Any, n: int, seed: int, out: Path, solver: dict[str, Any], echo: Echo = print
) -> tuple[Path, float]:
    """A labelled dataset through the generator (reused when complete with the same config); seconds."""
    from morphnet.datagen import GenerateConfig
    from morphnet.datagen import generate as run_generate

    cfg = GenerateConfig.from_dict(
        {
            "scene": scene_cfg,
            "solver": solver,
            "n_samples": n,
            "seed": seed,
            "out": str(out),
            "progress": False,
        }
    )
    start = time.perf_counter()
    run_generate(cfg, echo=lambda line: echo("  " + line))
    seconds = time.perf_counter() - start
    echo(f"data {out.name}: {seconds:.1f} s")
    return out, seconds


def train_one(
    train_path: Path,
    test_path: Path,
    out: Path,
    hidden: int,
    depth: int,
    n_train: int | None,
    epochs: int,
    extra: Sequence[str],
) -> dict[str, Any]:
    """One ``morphnet-train`` run (composed with Hydra); its summary plus ``wall_seconds``."""
    from morphnet.learning.train import train
    from morphnet.util.hydra import compose_app

    overrides = [
        f"data.path={train_path}",
        f"data.test_path={test_path}",
        "data.split=[0.95,0.05]",
        f"model.hidden={hidden}",
        f"model.depth={depth}",
        f"trainer.max_epochs={epochs}",
        f"output_dir={out}",
        "trainer.enable_progress_bar=false",
        "trainer.enable_model_summary=false",
        "logger=csv",
        *([f"data.max_train_samples={n_train}"] if n_train else []),
        *extra,
    ]
    cfg = compose_app("train", overrides)
    n_threads = torch.get_num_threads()
    start = time.perf_counter()
    summary = train(cfg)
    summary["wall_seconds"] = time.perf_counter() - start
    torch.set_num_threads(n_threads)
    return summary


def predict_rate(surrogate: Any, u: torch.Tensor, threads: int | None = None, repeats: int = 3) -> float:
    """Samples/s of ``surrogate.predict(u)`` (``u (n, n_u)`` float32; after a warm-up, best of ``repeats``)
    with ``threads`` torch threads (None: unchanged)."""
    if threads is not None:
        torch.set_num_threads(threads)
    surrogate.predict(u[:65536])
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        surrogate.predict(u)
        times.append(time.perf_counter() - start)
    return len(u) / min(times)


def exact_rate(
    scene: Any, surrogate: Any, solver: dict[str, Any], u: np.ndarray, threads: int | None = None
) -> tuple[float, Any]:
    """Samples/s of ``Scene.solve`` + ``morse.label_all`` (``u (n, n_u)`` float64, the data's solver and
    labeller settings) with ``threads`` torch threads (None: unchanged); returns ``(rate, (eq, labels))``."""
    from morphnet.morphology import morse

    if threads is not None:
        torch.set_num_threads(threads)
    lab = surrogate.metadata.get("labeller") or {}
    options = SolverOptions.from_mapping(solver)
    start = time.perf_counter()
    eq = scene.solve(u, options=options)
    labels = morse.label_all(
        eq.tangents, surrogate.strategies, **{k: lab[k] for k in ("tol", "n_directions") if k in lab}
    )
    return len(u) / (time.perf_counter() - start), (eq, labels)


def hybrid_rows(
    sur: Any,
    u: np.ndarray,
    labels: dict[str, Any],
    rate_exact: float,
    error_rates: Sequence[float],
    measure_zero: bool = False,
    confidence: float | None = None,
) -> list[dict[str, Any]]:
    """The hybrid ``predict(fallback="exact", error_rate=δ)`` on ``u`` against its exact ``labels``: agreement
    (all strategies of a sample right, and per strategy), fallback rate and samples/s. ``δ = 0`` solves every
    sample: unless ``measure_zero`` its row is the exact rate measured by the caller. Uncalibrated surrogates
    report ``δ > 0`` as unavailable. ``confidence``: the high-probability threshold rule."""
    out = []
    for d in error_rates:
        row: dict[str, Any] = {"error_rate": float(d), "confidence": confidence}
        if d == 0 and not measure_zero:
            row.update(fallback_rate=1.0, agreement=1.0, samples_per_s=rate_exact, speedup=1.0)
        elif d > 0 and sur.calibration is None:
            row["unavailable"] = "no calibration in the checkpoint"
        else:
            sur.predict(u[:1], fallback="exact", error_rate=d, confidence=confidence)  # warm-up
            start = time.perf_counter()
            pred = sur.predict(u, fallback="exact", error_rate=d, confidence=confidence)
            rate = len(u) / (time.perf_counter() - start)
            same = {s: labels[s].count.numpy() == pred.classes[s].numpy() for s in sur.strategies}
            row.update(
                fallback_rate=float(pred.fallback.double().mean()),
                agreement=float(np.logical_and.reduce(list(same.values())).mean()),
                agreement_per_strategy={s: float(v.mean()) for s, v in same.items()},
                samples_per_s=rate,
                speedup=rate / rate_exact,
                threshold=sur.threshold(d, confidence),
            )
        out.append(row)
    return out


def throughput(
    rows: list[dict[str, Any]],
    scene_cfg: Any,
    solver: dict[str, Any],
    n_predict: int,
    n_exact: int,
    thread_counts: list[int],
    seed: int,
) -> dict[str, Any]:
    """Prediction rate of every trained surrogate and the exact rate, side by side in this process."""
    from morphnet.learning.surrogate import Surrogate
    from morphnet.physics.feasible import random_actuations

    scene = Scene.from_config(scene_cfg)
    rng = np.random.default_rng(seed)
    u = random_actuations(*scene.bounds, scene.field_max, n_predict, rng).astype(np.float32)
    ut = torch.from_numpy(u)
    for r in rows:
        sur = Surrogate.load(r["surrogate"], scene=scene)
        r["predict_samples_per_s"] = {str(t): predict_rate(sur, ut, t) for t in thread_counts}
    ref = Surrogate.load(rows[-1]["surrogate"], scene=scene)
    ue = u[:n_exact].astype(np.float64)
    exact: dict[str, float] = {}
    for t in thread_counts:
        exact[str(t)], (eq, labels) = exact_rate(scene, ref, solver, ue, t)
    pred = ref.predict(ue)
    agree = {s: float((labels[s].count.numpy() == pred.classes[s].numpy()).mean()) for s in ref.strategies}
    return {
        "exact_samples_per_s": exact,
        "n_predict": n_predict,
        "n_exact": n_exact,
        "agreement_on_exact": agree,
        "converged_exact": float(eq.converged.double().mean()),
        "thread_counts": thread_counts,
    }


def run_all(cfg: SurrogateBenchConfig, work: Path, echo: Echo = print) -> dict[str, Any]:
    """Generate (or reuse) the data, then train every model size × training-set fraction."""
    solver = cfg.solver_cfg()
    scene_cfg = cfg.scene_cfg()
    tag = cfg.tag
    train_path, t_train = generate(
        scene_cfg, cfg.n_train, cfg.seed, work / f"{tag}_n{cfg.n_train}_s{cfg.seed}.h5", solver, echo
    )
    test_path, t_test = generate(
        scene_cfg, cfg.n_test, cfg.test_seed, work / f"{tag}_n{cfg.n_test}_s{cfg.test_seed}.h5", solver, echo
    )
    extra = list(cfg.extra) + ([f"experiment={cfg.experiment}"] if cfg.experiment else [])
    rows = []
    n_avail = round(cfg.n_train * 0.95)
    for hidden, depth in cfg.models:
        for frac in cfg.fractions:
            n = None if frac >= 1 else int(frac * n_avail)
            run_dir = work / "runs" / f"{tag}_{hidden}x{depth}_f{frac}_{time.strftime('%H%M%S')}"
            echo(f"model {hidden}x{depth}, training samples {n or n_avail}, {cfg.epochs} epochs")
            s = train_one(train_path, test_path, run_dir, hidden, depth, n, cfg.epochs, extra)
            rows.append(
                {
                    "hidden": hidden,
                    "depth": depth,
                    "n_train": n or n_avail,
                    "epochs": cfg.epochs,
                    "n_parameters": s["n_parameters"],
                    "fit_seconds": s["fit_seconds"],
                    "wall_seconds": s["wall_seconds"],
                    "test": s["test"],
                    "surrogate": s["surrogate"],
                }
            )
            echo(
                f"  fit {s['fit_seconds']:.1f} s; test accuracy "
                + ", ".join(f"{k} {v['accuracy']:.3%}" for k, v in s["test"].items() if k != "regression")
            )
    return {"rows": rows, "data_seconds": {"train": t_train, "test": t_test}, "tag": tag}


def markdown(result: Mapping[str, Any], cfg: SurrogateBenchConfig) -> str:
    """Accuracy vs training time and throughput vs the exact solve + label, as Markdown."""
    rows, tp = result["rows"], result["throughput"]
    strategies = [k for k in rows[0]["test"] if k != "regression"]
    threads = tp["thread_counts"]
    best_exact = max(tp["exact_samples_per_s"].values())
    n_test = rows[0]["test"][strategies[0]]["n"]
    table: list[list[Any]] = []
    for r in rows:
        table.append(
            [
                f"{r['hidden']}x{r['depth']}",
                r["n_parameters"],
                r["n_train"],
                r["epochs"],
                f"{r['fit_seconds']:.0f}",
                *(f"{r['test'][s]['accuracy']:.3%}" for s in strategies),
                *(f"{r['predict_samples_per_s'][str(t)]:.3g}" for t in threads),
                f"{max(r['predict_samples_per_s'].values()) / best_exact:.0f}×",
            ]
        )
    table.append(
        [
            "majority class",
            "",
            "",
            "",
            "",
            *(f"{rows[0]['test'][s]['majority_accuracy']:.2%}" for s in strategies),
        ]
        + [""] * (len(threads) + 1)
    )
    header = [
        "model",
        "params",
        "train samples",
        "epochs",
        "fit time (s)",
        *strategies,
        *(f"predict/s ({t} thr)" for t in threads),
        "speedup",
    ]
    ex = ", ".join(f"{v:.3g} samples/s ({t} thr)" for t, v in tp["exact_samples_per_s"].items())
    return "\n".join(
        [
            f"`{result['tag']}`: test accuracy on the test file (seed {cfg.test_seed}, {n_test} converged "
            f"samples) against model size, training samples and training time; data generation "
            f"{result['data_seconds']['train']:.0f} s (train, {cfg.n_train}) + "
            f"{result['data_seconds']['test']:.0f} s (test, {cfg.n_test}).",
            "",
            markdown_table(header, table),
            "",
            f"Exact solve + label ({cfg.solver} solver, float64) on {tp['n_exact']} random actuations: {ex}; "
            f"prediction on {tp['n_predict']} actuations (float32); speedup = best surrogate rate / best "
            "exact rate. Agreement of the last model with those exact labels: "
            + ", ".join(f"{s} {a:.3%}" for s, a in tp["agreement_on_exact"].items()),
        ]
    )


def plot_surrogate(result: Mapping[str, Any], path: Path) -> Path:
    """Left: test accuracy against training time per strategy; right: throughput bars (log) vs exact."""

    import matplotlib.pyplot as plt

    rows, tp = result["rows"], result["throughput"]
    strategies = [k for k in rows[0]["test"] if k != "regression"]
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(12, 4.5))
    for i, s in enumerate(strategies):
        t = [r["fit_seconds"] for r in rows]
        a = [100 * r["test"][s]["accuracy"] for r in rows]
        ax.plot(t, a, "o", color=f"C{i}", label=s)
        for r, ti, ai in zip(rows, t, a, strict=True):
            ax.annotate(
                f"{r['hidden']}x{r['depth']}, {r['n_train']}",
                (ti, ai),
                textcoords="offset points",
                xytext=(4, 3),
                fontsize=7,
            )
    ax.set_xscale("log")
    style_axes(ax, "training time (s)", "test accuracy (%)", "surrogate accuracy against training time")
    labels = [f"{r['hidden']}x{r['depth']}\n{r['n_train']}" for r in rows] + ["exact\nsolve+label"]
    rates = [max(r["predict_samples_per_s"].values()) for r in rows] + [
        max(tp["exact_samples_per_s"].values())
    ]
    bars = bx.bar(range(len(rates)), rates, color=[*(["C0"] * len(rows)), "C3"])
    for b, v in zip(bars, rates, strict=True):
        bx.annotate(f"{v:.3g}", (b.get_x() + b.get_width() / 2, v), ha="center", va="bottom", fontsize=7)
    bx.set_yscale("log")
    bx.set_xticks(range(len(rates)))
    bx.set_xticklabels(labels, fontsize=7)
    style_axes(
        bx, "", "samples per second (best thread count)", "prediction vs exact solve + label", None, "y"
    )
    return save_figure(fig, path)


def bench_surrogate(cfg: SurrogateBenchConfig, work: Path, echo: Echo = print) -> dict[str, Any]:
    """Data, training and throughput (see the module docstring); a JSON-serialisable mapping."""
    work.mkdir(parents=True, exist_ok=True)
    threads = torch.get_num_threads()
    result = run_all(cfg, work, echo)
    counts = sorted({1, threads})
    result["throughput"] = throughput(
        result["rows"], cfg.scene_cfg(), cfg.solver_cfg(), cfg.n_predict, cfg.n_exact, counts, seed=12345
    )
    torch.set_num_threads(threads)
    return result


def config_from(cfg: Mapping[str, Any], quick: bool) -> SurrogateBenchConfig:
    """A :class:`SurrogateBenchConfig` from a ``bench.surrogate`` section (``quick_overrides`` when quick)."""
    return report.suite_config(SurrogateBenchConfig, cfg, quick, "surrogate")


def run(cfg: Mapping[str, Any], out_dir: Path, quick: bool, echo: Echo) -> SuiteReport:
    """The ``surrogate`` suite of ``morphnet-bench``."""
    conf = config_from(cfg, quick)
    work = Path(conf.work_dir) if conf.work_dir else out_dir / "surrogate_work"
    result = bench_surrogate(conf, work, echo)
    figure = plot_surrogate(result, out_dir / "surrogate_accuracy_throughput.png")
    return suite_report("surrogate", conf, result, markdown(result, conf), [figure])
