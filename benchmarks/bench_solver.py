#!/usr/bin/env python
"""Benchmark: batched ``Scene.solve`` (torch) against a per-sample ``scipy.optimize`` baseline.

A thin command-line wrapper of :mod:`morphnet.bench.solver` (the method and the acceptance rules are in
its docstring; the same measurements are the ``solver`` suite of ``morphnet-bench``).

Usage::

    python benchmarks/bench_solver.py --threads 1     # full: n=10^4, n-scipy 200/100, 3 repeats
    python benchmarks/bench_solver.py --quick         # smoke: n=500, n-scipy=20, 1 repeat, 1 thread
    python benchmarks/bench_solver.py --json out.json --scenes mag3_planar
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import torch

from morphnet.bench.solver import (
    SCENES,
    SolverBenchConfig,
    bench_scene,
    markdown,
    profile_scene,
    scene_index,
    write_json,
)


def parse_args(argv: list[str] | None = None) -> tuple[argparse.Namespace, SolverBenchConfig]:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0] if __doc__ else None)
    p.add_argument("--n", type=int, default=10_000, help="torch batch size (default 10^4)")
    p.add_argument(
        "--n-scipy", type=int, default=None, help="scipy subset size (default 200 planar, 100 spatial)"
    )
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument(
        "--threads", type=int, default=None, help="torch.set_num_threads (default 2; 1 with --quick)"
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--scenes", nargs="+", default=list(SCENES))
    p.add_argument("--chunk-size", type=int, default=None, help="Scene.solve chunk_size (default: auto)")
    p.add_argument("--scipy-maxiter", type=int, default=200, help="trust-exact maxiter per increment")
    p.add_argument("--json", type=Path, default=None, help="write all numbers to this JSON file")
    p.add_argument("--quick", action="store_true", help="tiny configuration: n=500, n-scipy=20, repeats=1")
    p.add_argument("--no-mem-probe", action="store_true", help="skip the memory-probe subprocess")
    p.add_argument("--no-direct", action="store_true", help="skip the method=direct comparison")
    p.add_argument("--profile", action="store_true", help="also print a cProfile of one torch solve a scene")
    args = p.parse_args(argv)
    if args.quick:
        args.n, args.n_scipy, args.repeats, args.no_mem_probe = 500, 20, 1, True
    if args.threads is None:
        args.threads = 1 if args.quick else 2
    try:
        cfg = SolverBenchConfig(
            scenes=args.scenes,
            n=args.n,
            scipy_n=args.n_scipy,
            repeats=args.repeats,
            seed=args.seed,
            chunk_size=args.chunk_size,
            scipy_maxiter=args.scipy_maxiter,
            direct=not args.no_direct,
            mem_probe=not args.no_mem_probe,
        )
    except ValueError as exc:
        p.error(str(exc))
    return args, cfg


def main(argv: list[str] | None = None) -> int:
    args, cfg = parse_args(argv)
    torch.set_num_threads(args.threads)
    t0 = time.perf_counter()
    results: list[dict[str, Any]] = []
    for name in cfg.scenes:
        print(f"[{name}] n={cfg.n_for(name)}, repeats={cfg.repeats}, threads={args.threads}", file=sys.stderr)
        results.append(
            bench_scene(name, scene_index(name, cfg.scenes), cfg, lambda s: print("  " + s, file=sys.stderr))
        )
        if args.json is not None:  # partial results survive an interrupted run
            write_json(args.json, cfg, results, time.perf_counter() - t0, complete=False)
    total = time.perf_counter() - t0
    print(markdown(results, cfg))
    print(f"\n(total wall time {total:.0f} s)")
    if args.profile:
        for name in cfg.scenes:
            print("\n" + profile_scene(name, scene_index(name, cfg.scenes), cfg))
    if args.json is not None:
        write_json(args.json, cfg, results, total, complete=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
