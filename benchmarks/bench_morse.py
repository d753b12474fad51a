"""Throughput of the Morse descriptor and accuracy of the sampled search against the exact maximum.

A thin command-line wrapper of :mod:`morphnet.bench.labeller` (also the ``labeller`` suite of
``morphnet-bench``).

Usage:
    python benchmarks/bench_morse.py [--quick] [--json PATH] [--threads N] [--equilibria N]
"""

from __future__ import annotations

import argparse
import json

import torch

from morphnet.bench.labeller import LabellerBenchConfig, bench_labeller, markdown


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--quick", action="store_true", help="smaller batches and fewer repeats")
    parser.add_argument("--json", metavar="PATH", help="also write the results as JSON")
    parser.add_argument("--threads", type=int, default=None, help="torch intra-op threads")
    parser.add_argument("--step", type=float, default=0.45, help="turning per link of the random walks (rad)")
    parser.add_argument("--repeats", type=int, default=None, help="timed runs per measurement")
    parser.add_argument(
        "--equilibria", type=int, default=0, help="also this many mag3_spatial equilibrium shapes (default 0)"
    )
    args = parser.parse_args()
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    cfg = LabellerBenchConfig(
        step=args.step,
        n_fixed=200_000 if args.quick else 1_000_000,
        n_max=4_000 if args.quick else 20_000,
        n_sampled=500 if args.quick else 2_000,
        n_directions=[50, 200, 1000, 5000],
        repeats=args.repeats or (3 if args.quick else 5),
        equilibria={"scene": "mag3_spatial", "n": args.equilibria, "seed": 0},
    )
    result = bench_labeller(cfg, echo=lambda line: print("  " + line, flush=True))
    print(markdown(result))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=2)


if __name__ == "__main__":
    main()
