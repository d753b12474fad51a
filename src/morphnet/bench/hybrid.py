"""Hybrid prediction ``Surrogate.predict(u, fallback="exact", error_rate=δ)``: fallback rate, agreement with
the exact labels and throughput against the exact solve + label, on fresh samples.

Data and training are the ``surrogate`` suite's (:func:`morphnet.bench.surrogate.run_all` with the keys
under ``data``: a training file, a test file of another seed and one ``morphnet-train`` run, whose test file
is the conformal calibration set). The ``n_fresh`` fresh actuations come from the dataset sampler with a
third seed (the calibration's distribution); they are solved and labelled exactly once (the exact rate and
the reference labels), then predicted by the hybrid for every δ (δ = 0 measured too: every sample solved;
and 1/(n + 1), the smallest δ that lets the network answer), and with the high-probability rule at
``confidence`` for every δ > 0. One torch thread for every timing (the training's threads: a
``threads=`` entry in ``data.extra``).
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from morphnet.bench.report import Echo, SuiteReport, load_average, markdown_table, suite_config, suite_report
from morphnet.bench.surrogate import SurrogateBenchConfig, exact_rate, hybrid_rows, predict_rate, run_all

__all__ = ["HybridBenchConfig", "bench_hybrid", "markdown", "run"]

FRESH_SEED = 3
STRATEGIES = ("initial", "distal", "max")


@dataclass(frozen=True)
class HybridBenchConfig:
    """Sizes of the ``hybrid`` suite (``conf/bench/hybrid.yaml``)."""

    data: SurrogateBenchConfig = field(
        default_factory=lambda: SurrogateBenchConfig(
            models=[[64, 3]], fractions=[1.0], extra=["plots=false", "threads=2"]
        )
    )
    n_fresh: int = 100_000
    error_rates: tuple[float, ...] = (0.0, 1e-4, 1e-3)
    confidence: float = 0.95

    def __post_init__(self) -> None:
        if any(not 0 <= d < 1 for d in self.error_rates) or not 0 < self.confidence < 1:
            raise ValueError(f"error_rates must be in [0, 1) and confidence in (0, 1), got {self}")


def bench_hybrid(conf: HybridBenchConfig, work: Path, echo: Echo = print) -> dict[str, Any]:
    """Data, training and the hybrid rows (see the module docstring); a JSON-serialisable mapping."""
    from morphnet.datagen.config import FieldSampler
    from morphnet.datagen.sampling import make_sampler
    from morphnet.learning.surrogate import Surrogate
    from morphnet.physics.scene import Scene

    work.mkdir(parents=True, exist_ok=True)
    threads = torch.get_num_threads()
    try:
        trained = run_all(conf.data, work, echo)
        scene = Scene.from_config(conf.data.scene_cfg())
        sur = Surrogate.load(trained["rows"][-1]["surrogate"], scene=scene)
        if sur.calibration is None:
            raise ValueError(
                f"the trained surrogate {trained['rows'][-1]['surrogate']} has no calibration set"
            )
        u = make_sampler(FieldSampler(), scene, FRESH_SEED).sample(0, conf.n_fresh)
        load_start = load_average()
        solver = conf.data.solver_cfg()
        rate_exact, (_, labels) = exact_rate(scene, sur, solver, u, threads=1)
        rate_pred = predict_rate(sur, torch.from_numpy(u.astype("float32")), threads=1)
        echo(f"exact solve + label {rate_exact:.3g}/s, surrogate alone {rate_pred:.3g}/s")
        rates = list(conf.error_rates)
        smallest = 1.0 / (len(sur.calibration) + 1)
        rows = hybrid_rows(sur, u, labels, rate_exact, [*rates, smallest], measure_zero=True)
        rows += hybrid_rows(
            sur, u, labels, rate_exact, [d for d in rates if d > 0], confidence=conf.confidence
        )
    finally:
        torch.set_num_threads(threads)
    return {
        "n_calibration": len(sur.calibration),
        "calibration_source": sur.calibration.source,
        "exact_samples_per_s": rate_exact,
        "surrogate_samples_per_s": rate_pred,
        "rows": rows,
        "training": trained,
        "load": [load_start, load_average()],
        "time": time.strftime("%Y-%m-%d %H:%M:%S"),
    }


def markdown(result: Mapping[str, Any], conf: HybridBenchConfig) -> str:
    """One row per δ (and per rule): fallback, agreement, samples/s and the speed-up over exact."""
    rate_exact, rate_pred = result["exact_samples_per_s"], result["surrogate_samples_per_s"]
    model = result["training"]["rows"][-1]
    table = markdown_table(
        ["δ", "confidence", "fallback", "all exact", *STRATEGIES, "samples/s", "vs exact", "threshold"],
        [
            [
                f"{r['error_rate']:.3g}",
                "average" if r["confidence"] is None else f"{r['confidence']:g}",
                f"{r['fallback_rate']:.3%}",
                f"{r['agreement']:.4%}",
                *(f"{r['agreement_per_strategy'][s]:.4%}" for s in STRATEGIES),
                f"{r['samples_per_s']:.3g}",
                f"{r['speedup']:.1f}×",
                f"{r['threshold']:.3g}",
            ]
            for r in result["rows"]
        ],
    )
    return (
        f"`{result['training']['tag']}`: {model['hidden']}×{model['depth']} surrogate trained on "
        f"{model['n_train']} samples, {conf.n_fresh} fresh samples (sampler seed {FRESH_SEED}), calibration "
        f"{result['n_calibration']} samples ({result['calibration_source']}); exact solve + label "
        f"{rate_exact:.3g}/s, surrogate alone {rate_pred:.3g}/s ({rate_pred / rate_exact:.0f}×), one thread; "
        f"load {result['load'][0]} → {result['load'][1]}.\n\n{table}"
    )


def run(cfg: Mapping[str, Any], out_dir: Path, quick: bool, echo: Echo) -> SuiteReport:
    """The ``hybrid`` suite of ``morphnet-bench``."""
    conf = suite_config(HybridBenchConfig, cfg, quick, "hybrid")
    work = Path(conf.data.work_dir) if conf.data.work_dir else out_dir / "hybrid_work"
    result = bench_hybrid(conf, work, echo)
    return suite_report("hybrid", conf, result, markdown(result, conf), [])
