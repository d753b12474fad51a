#!/usr/bin/env python
"""Benchmark of the hybrid prediction ``Surrogate.predict(u, fallback="exact", error_rate=δ)``: fallback
rate, agreement with the exact labels and throughput against the exact solve + label, on fresh samples.

Data and training as the ``surrogate`` suite does (:mod:`morphnet.bench.surrogate`: a training file, a test
file of another seed, one ``morphnet-train`` run, whose test file is the conformal calibration set); the
fresh actuations come from the dataset sampler with a third seed (the calibration's distribution), are
solved and labelled exactly once (the exact rate and the reference labels), then predicted by the hybrid
for every δ (δ = 0 measured too: every sample solved). One torch thread for every timing.

Usage::

    python benchmarks/bench_hybrid.py                      # mag3_planar, 2·10⁵ train, 10⁵ fresh samples
    python benchmarks/bench_hybrid.py --quick              # smoke run
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import torch

from morphnet.bench.report import markdown_table
from morphnet.bench.surrogate import exact_rate, generate, hybrid_rows, predict_rate, train_one


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="smoke run")
    ap.add_argument("--scene", default="mag3_planar")
    ap.add_argument("--n-train", type=int, default=200_000)
    ap.add_argument("--n-test", type=int, default=50_000, help="test file = calibration set")
    ap.add_argument("--n-fresh", type=int, default=100_000)
    ap.add_argument("--epochs", type=int, default=20)
    ap.add_argument("--model", default="64x3")
    ap.add_argument("--experiment", default="mag3_planar")
    ap.add_argument("--error-rates", default="0,1e-4,1e-3")
    ap.add_argument("--confidence", type=float, default=0.95, help="also rows of the high-probability rule")
    ap.add_argument("--train-threads", type=int, default=2)
    ap.add_argument("--out", type=Path, default=Path("/tmp/morphnet_bench_hybrid"))
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    if args.quick:
        args.n_train, args.n_test, args.n_fresh, args.epochs = 20_000, 5_000, 5_000, 4
    from morphnet import Scene, Surrogate
    from morphnet.datagen.config import FieldSampler
    from morphnet.datagen.sampling import make_sampler

    args.out.mkdir(parents=True, exist_ok=True)
    solver = {"method": "continuation"}
    train_path, t_train = generate(args.scene, args.n_train, 1, args.out / "train.h5", solver)
    test_path, t_test = generate(args.scene, args.n_test, 2, args.out / "test.h5", solver)
    hidden, depth = (int(x) for x in args.model.split("x"))
    torch.set_num_threads(args.train_threads)
    summary = train_one(
        train_path,
        test_path,
        args.out / f"run_{args.model}",
        hidden,
        depth,
        None,
        args.epochs,
        [f"experiment={args.experiment}", f"threads={args.train_threads}", "plots=false"],
    )
    torch.set_num_threads(1)
    sur = Surrogate.load(summary["surrogate"], scene=args.scene)
    scene = Scene.from_config(args.scene)
    u = make_sampler(FieldSampler(), scene, 3).sample(0, args.n_fresh)
    load0 = os.getloadavg()
    rate_exact, (_, labels) = exact_rate(scene, sur, solver, u, threads=1)
    rate_pred = predict_rate(sur, torch.from_numpy(u.astype("float32")), threads=1)
    rates = [float(x) for x in args.error_rates.split(",")]
    assert sur.calibration is not None
    smallest = 1.0 / (len(sur.calibration) + 1)
    rows = hybrid_rows(sur, u, labels, rate_exact, [*rates, smallest], measure_zero=True)
    rows += hybrid_rows(sur, u, labels, rate_exact, [d for d in rates if d > 0], confidence=args.confidence)
    load1 = os.getloadavg()
    table = markdown_table(
        [
            "δ",
            "confidence",
            "fallback",
            "all exact",
            "initial",
            "distal",
            "max",
            "samples/s",
            "vs exact",
            "threshold",
        ],
        [
            [
                f"{r['error_rate']:.3g}",
                "average" if r["confidence"] is None else f"{r['confidence']:g}",
                f"{r['fallback_rate']:.3%}",
                f"{r['agreement']:.4%}",
                *(f"{r['agreement_per_strategy'][s]:.4%}" for s in ("initial", "distal", "max")),
                f"{r['samples_per_s']:.3g}",
                f"{r['speedup']:.1f}×",
                f"{r['threshold']:.3g}",
            ]
            for r in rows
        ],
    )
    print(
        f"{args.scene}: {args.n_fresh} fresh samples (sampler seed 3), calibration {len(sur.calibration)} "
        f"samples ({sur.calibration.source}); exact solve + label {rate_exact:.3g}/s, surrogate alone "
        f"{rate_pred:.3g}/s ({rate_pred / rate_exact:.0f}×), one thread; load {load0} → {load1}\n{table}"
    )
    result = {
        "scene": args.scene,
        "n_fresh": args.n_fresh,
        "n_calibration": len(sur.calibration),
        "exact_samples_per_s": rate_exact,
        "surrogate_samples_per_s": rate_pred,
        "rows": rows,
        "test": summary.get("test"),
        "calibration": summary.get("calibration"),
        "data_seconds": [t_train, t_test],
        "train_seconds": summary.get("wall_seconds"),
        "load": [load0, load1],
        "time": time.strftime("%Y-%m-%d %H:%M:%S"),
    }
    if args.json:
        args.json.write_text(json.dumps(result, indent=1, default=str))


if __name__ == "__main__":
    main()
