#!/usr/bin/env python
"""Benchmark of the learned surrogate: accuracy against training time (model size, training samples) and
prediction throughput against the exact solve + label, on data made by the dataset generator.

A thin command-line wrapper of :mod:`morphnet.bench.surrogate` (the pipeline is described there; the same
measurements are the ``surrogate`` suite of ``morphnet-bench``). Training uses
``torch.set_num_threads(--threads)`` (default 2, the 2-core target; 1 with ``--quick``); prediction and the
exact solve are timed with 1 and with ``--threads`` threads. ``--json`` writes every number;
``--rerun-throughput JSON`` re-times the runs of an earlier JSON without training.

Usage::

    python benchmarks/bench_surrogate.py --quick          # smoke run (< 3 min): 20k samples, direct solver
    python benchmarks/bench_surrogate.py                  # mag3_planar, 2·10⁵ training samples
    python benchmarks/bench_surrogate.py --scene mag3_spatial --n-train 200000
    python benchmarks/bench_surrogate.py --models 128x3,256x3 --fractions 0.25,1 --epochs 30
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from dataclasses import asdict
from pathlib import Path

import torch

from morphnet.bench.surrogate import SurrogateBenchConfig, bench_surrogate, markdown, throughput


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="smoke run (< 3 min)")
    ap.add_argument("--scene", default="mag3_planar")
    ap.add_argument("--n-joints", type=int, default=None, help="override the scene's robot.n_joints")
    ap.add_argument("--n-train", type=int, default=200_000, help="samples of the training file")
    ap.add_argument("--n-test", type=int, default=50_000, help="samples of the test file (other seed)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--test-seed", type=int, default=2)
    ap.add_argument("--solver", default="continuation", choices=["continuation", "direct"])
    ap.add_argument("--models", default="64x3,128x3", help="hidden x depth, comma separated")
    ap.add_argument("--fractions", default="0.1,1", help="training-set fractions (learning curve)")
    ap.add_argument("--epochs", type=int, default=20)
    ap.add_argument("--experiment", default="mag3_planar", help="experiment config applied to every run")
    ap.add_argument("--extra", default="", help="more train overrides, space separated")
    ap.add_argument("--n-predict", type=int, default=1 << 20)
    ap.add_argument("--n-exact", type=int, default=4000)
    ap.add_argument("--threads", type=int, default=None, help="training threads; default 2, 1 with --quick")
    ap.add_argument("--out", type=Path, default=Path("/tmp/morphnet_bench_surrogate"))
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument(
        "--rerun-throughput",
        type=Path,
        default=None,
        help="skip data and training: re-measure the throughput of the runs in this --json file",
    )
    args = ap.parse_args()
    if args.quick:
        args.n_train, args.n_test, args.solver = 20_000, 5_000, "direct"
        args.models, args.fractions, args.epochs = "64x3", "1", 8
        args.n_predict, args.n_exact = 1 << 18, 1000
    if args.threads is None:
        args.threads = 1 if args.quick else 2
    old = json.loads(args.rerun_throughput.read_text()) if args.rerun_throughput else {}
    params = dict(
        scene=args.scene,
        n_joints=args.n_joints,
        n_train=args.n_train,
        n_test=args.n_test,
        seed=args.seed,
        test_seed=args.test_seed,
        solver=args.solver,
        models=[[int(x) for x in m.split("x")] for m in args.models.split(",")],
        fractions=[float(f) for f in args.fractions.split(",")],
        epochs=args.epochs,
        experiment=args.experiment or None,
        extra=args.extra.split(),
        n_predict=args.n_predict,
        n_exact=args.n_exact,
        work_dir=str(args.out),
    )
    if old:  # the earlier run's scene, solver and test seed
        params.update({k: old["config"][k] for k in ("scene", "solver", "test_seed", "n_joints")})
    cfg = SurrogateBenchConfig(**params)
    torch.set_num_threads(args.threads)
    print(
        f"bench_surrogate: {cfg.tag}, {cfg.n_train} train + {cfg.n_test} test samples, "
        f"threads={args.threads}, "
        f"torch {torch.__version__}, {platform.processor() or platform.machine()}",
        flush=True,
    )
    t0 = time.perf_counter()
    if old:
        result = {k: old[k] for k in ("rows", "data_seconds", "tag")}
        counts = sorted({1, args.threads})
        result["throughput"] = throughput(
            result["rows"], cfg.scene_cfg(), cfg.solver_cfg(), cfg.n_predict, cfg.n_exact, counts, seed=12345
        )
        torch.set_num_threads(args.threads)
    else:
        result = bench_surrogate(cfg, Path(args.out), echo=lambda line: print(line, flush=True))
    print("\n" + markdown(result, cfg))
    total = time.perf_counter() - t0
    print(f"total {total:.0f} s", flush=True)
    if args.json:
        payload = {"config": asdict(cfg), **result, "total_seconds": total, "python": sys.version.split()[0]}
        args.json.write_text(json.dumps(payload, indent=1, default=str))


if __name__ == "__main__":
    main()
