"""Inverse-solver benchmark: verified success and time per target, cold vs warm vs SciPy.

A thin command-line wrapper of :mod:`morphnet.bench.inverse` (the ``inverse`` suite of
``morphnet-bench``), whose docstring describes the targets, methods and timings.

Usage::

    python benchmarks/bench_inverse.py --quick                  # < 1 min, planar only
    python benchmarks/bench_inverse.py --n 200 --json out.json  # 200 targets, default surrogates
    python benchmarks/bench_inverse.py --scenes mag3_planar --ckpt mag3_planar=surrogate.pt --out report/
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from morphnet.bench import inverse as suite


def _parse_ckpts(items: list[str]) -> dict[str, str] | str | None:
    out: dict[str, str] = {}
    for item in items:
        scene, sep, path = item.partition("=")
        if not sep:
            return item
        out[scene] = path
    return out or None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", nargs="+", default=["mag3_planar", "mag3_spatial"])
    ap.add_argument("--n", type=int, default=200, help="random feasible targets per scene")
    ap.add_argument("--latency", type=int, default=20, help="targets timed one call each (0: skip)")
    ap.add_argument("--scipy-n", type=int, default=None, help="targets for the SciPy method (default: --n)")
    ap.add_argument("--methods", nargs="+", default=list(suite.METHODS))
    ap.add_argument("--ckpt", nargs="*", default=[], help="surrogate checkpoint(s): PATH or SCENE=PATH")
    ap.add_argument(
        "--ranker",
        choices=suite.RANKERS,
        default="surrogate",
        help="warm starts: surrogate (--ckpt, else a small default one, trained once and cached) or pool",
    )
    ap.add_argument("--cache-dir", default="outputs/bench/cache", help="folder of the default surrogates")
    ap.add_argument("--pool-ranker", type=int, default=1024, help="exact pool size of the stand-in ranker")
    ap.add_argument("--n-starts", type=int, default=4)
    ap.add_argument("--margin", type=float, default=1e-3)
    ap.add_argument("--direction", default="random", help="random, initial, distal or x,y,z")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--option", nargs="*", default=[], help="InverseOptions KEY=VALUE (JSON)")
    ap.add_argument("--quick", action="store_true", help="the suite's quick sizes (< 1 min)")
    ap.add_argument("--json", default=None, help="write the result to this file")
    ap.add_argument("--out", default=None, help="folder for the success-vs-time plot")
    args = ap.parse_args()
    direction = args.direction
    if direction not in ("random", "initial", "distal"):
        direction = [float(x) for x in direction.split(",")]
    options = {}
    for item in args.option:
        key, _, value = item.partition("=")
        options[key] = json.loads(value)
    cfg = {
        "scenes": args.scenes,
        "n": args.n,
        "latency": args.latency,
        "scipy_n": args.scipy_n,
        "methods": args.methods,
        "ckpt": _parse_ckpts(args.ckpt),
        "ranker": args.ranker,
        "cache_dir": args.cache_dir,
        "pool_ranker": args.pool_ranker,
        "n_starts": args.n_starts,
        "margin": args.margin,
        "direction": direction,
        "seed": args.seed,
        "threads": args.threads,
        "options": options,
    }
    if args.quick:
        cfg.update(suite.QUICK)
    result = suite.bench_inverse(suite.config_from(cfg, quick=False), print)
    print()
    print(suite.markdown(result))
    if args.out:
        print("plot:", suite.plot_success_time(result, Path(args.out) / "inverse_success_vs_time.png"))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2, default=str))


if __name__ == "__main__":
    main()
