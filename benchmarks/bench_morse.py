"""Throughput of the Morse descriptor and accuracy of the sampled search against the exact maximum.

Usage:
    python benchmarks/bench_morse.py [--quick] [--json PATH] [--threads N]

Curves are random walks of unit tangents (K = 21 links, base along +z, about ``--step`` rad of
turning per link). Every timing is the median of ``--repeats`` runs after one warm-up run; the CPU
column (process time over all threads, per curve) is the steadier figure on a shared machine. There,
run with ``OMP_WAIT_POLICY=PASSIVE`` or ``--threads 1``: spinning OpenMP workers that wait for a busy
core multiply the time of every small op.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from collections.abc import Callable

import torch

from morphnet import morse


def random_walk(batch: int, n_links: int, step: float, seed: int) -> torch.Tensor:
    """``(batch, n_links, 3)`` float64 unit tangents of a random walk starting along +z."""
    g = torch.Generator().manual_seed(seed)
    t = torch.empty(batch, n_links, 3, dtype=torch.float64)
    t[:, 0] = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    for k in range(1, n_links):
        u = t[:, k - 1] + step * torch.randn(batch, 3, dtype=torch.float64, generator=g)
        t[:, k] = u / torch.linalg.vector_norm(u, dim=-1, keepdim=True)
    return t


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


def throughput(task: str, fn: Callable[[], object], n_curves: int, repeats: int) -> dict[str, object]:
    """One row of the throughput table."""
    wall, cpu = measure(fn, repeats)
    return {
        "task": task,
        "curves": n_curves,
        "seconds": wall,
        "curves_per_s": n_curves / wall,
        "cpu_us_per_curve": 1e6 * cpu / n_curves,
    }


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--quick", action="store_true", help="smaller batches and fewer repeats")
    parser.add_argument("--json", metavar="PATH", help="also write the results as JSON")
    parser.add_argument("--threads", type=int, default=None, help="torch intra-op threads")
    parser.add_argument("--step", type=float, default=0.45, help="turning per link of the random walks (rad)")
    parser.add_argument("--repeats", type=int, default=None, help="timed runs per measurement")
    args = parser.parse_args()
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    repeats = args.repeats or (3 if args.quick else 5)
    n_links = 21
    n_fixed = 200_000 if args.quick else 1_000_000
    n_max = 4_000 if args.quick else 20_000
    n_sampled = 500 if args.quick else 2_000
    budgets = (50, 200, 1000, 5000)

    fixed = random_walk(n_fixed, n_links, args.step, seed=0)
    v = torch.tensor([0.3, -0.2, 0.9], dtype=torch.float64)
    rows = [
        throughput("morse_number, fixed v", lambda: morse.morse_number(fixed, v), n_fixed, repeats),
        throughput('describe, "initial"', lambda: morse.describe(fixed, "initial"), n_fixed, repeats),
        throughput("describe, fixed v", lambda: morse.describe(fixed, v), n_fixed, repeats),
    ]

    spatial = random_walk(n_max, n_links, args.step, seed=1)
    rows.append(throughput('describe, "max" (exact)', lambda: morse.describe(spatial, "max"), n_max, repeats))
    res = morse.describe(spatial, "max")
    assert torch.equal(morse.morse_number(spatial, res.direction), res.count)

    sample = spatial[:n_sampled]
    exact = res.count[:n_sampled]
    sampled_rows: list[dict[str, object]] = []
    for n_dir in budgets:
        wall, _ = measure(lambda n_dir=n_dir: morse.describe(sample, "sampled", n_directions=n_dir), repeats)
        deficit = (exact - morse.describe(sample, "sampled", n_directions=n_dir).count).to(torch.float64)
        assert (deficit >= 0).all(), "sampled search exceeded the exact maximum"
        sampled_rows.append(
            {
                "n_directions": n_dir,
                "curves": n_sampled,
                "error_rate": float((deficit > 0).to(torch.float64).mean()),
                "mean_deficit": float(deficit.mean()),
                "max_deficit": int(deficit.max()),
                "us_per_curve": 1e6 * wall / n_sampled,
            }
        )

    env = {
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "cpu": platform.processor() or platform.machine(),
        "n_links": n_links,
        "step": args.step,
        "repeats": repeats,
        "mean_exact_count": float(res.count.to(torch.float64).mean()),
        "ambiguous_exact": float(res.ambiguous.to(torch.float64).mean()),
    }
    print(f"torch {env['torch']}, {env['threads']} threads, K = {n_links}, step {args.step} rad/link")
    print()
    print("| task | curves | median s | curves/s | CPU µs/curve |")
    print("|---|---:|---:|---:|---:|")
    for r in rows:
        print(
            f"| {r['task']} | {r['curves']:,} | {r['seconds']:.4f} | {r['curves_per_s']:,.0f} "
            f"| {r['cpu_us_per_curve']:.2f} |"
        )
    print()
    print(
        f"Sampled search vs exact max ({n_sampled} curves, mean exact count {env['mean_exact_count']:.2f}):"
    )
    print()
    print("| n_directions | error rate | mean deficit | max deficit | µs/curve |")
    print("|---:|---:|---:|---:|---:|")
    for r in sampled_rows:
        print(
            f"| {r['n_directions']} | {r['error_rate']:.3f} | {r['mean_deficit']:.3f} | {r['max_deficit']} "
            f"| {r['us_per_curve']:.1f} |"
        )
    exact_us = 1e6 / float(rows[-1]["curves_per_s"])  # type: ignore[arg-type]
    print(f"| exact max | 0 | 0 | 0 | {exact_us:.1f} |")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"env": env, "throughput": rows, "sampled": sampled_rows}, f, indent=2)


if __name__ == "__main__":
    main()
