#!/usr/bin/env python
"""Benchmark: end-to-end dataset generation (sample → solve → label initial/distal/max → write HDF5).

Scene ``mag3_planar`` (N = 20, field sampler: uniform in the 80 mT disc), float64 continuation solver
(``conf/solver/default.yaml``), labels ``initial``, ``distal``, ``max``; gzip-4 + shuffle + fletcher32.

Measured:

* **throughput**: ``morphnet.datagen.generate`` in this process on ``--n`` samples (samples/s of the
  compute loop and of the whole job including the HDF5 assembly), plus a per-stage breakdown on one
  solve block (sampling, ``Scene.solve``, labelling with the three strategies, part write + assembly).
* **peak memory**: ``ru_maxrss`` of a fresh subprocess that runs one whole job for each of ``--rss-n``
  (same ``--rss-chunk-size``), and of a subprocess that only imports the stack (the floor). Memory is
  bounded by one chunk of outputs and one solve block, not by ``n_samples``.
* **parallel shards**: ``--procs`` concurrent shard processes with one torch thread each (what
  ``hydra/launcher=joblib`` runs), samples/s of the slowest shard's ``generate`` (and including the
  interpreter start-up), then ``merge``.
* **bytes per sample** of the published file.

Usage::

    python benchmarks/bench_datagen.py                # n = 2·10⁴ throughput; RSS at 2·10⁴ and 10⁵
    python benchmarks/bench_datagen.py --quick        # < 1 min: n = 8192; RSS at 8192 and 24576
    python benchmarks/bench_datagen.py --json out.json --threads 1 --procs 2
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any


def job_config(out: Path, n: int, args: argparse.Namespace) -> Any:
    from morphnet.datagen import GenerateConfig
    from morphnet.physics.config import load_scene_config

    scene = load_scene_config(args.scene)
    scene["robot"]["n_joints"] = args.n_joints
    return GenerateConfig.from_dict(
        {
            "scene": scene,
            "n_samples": n,
            "seed": 0,
            "out": str(out),
            "chunk_size": args.chunk_size,
            "block_size": args.block_size,
            "threads": args.threads,
            "progress": False,
            "labeller": {"strategies": ["initial", "distal", "max"]},
        }
    )


def _child_command(args: argparse.Namespace, *extra: str, threads: int) -> list[str]:
    """This script re-run with the job-shaping options of ``args`` (scene, joints, chunk and block size)."""
    return [
        sys.executable,
        __file__,
        *extra,
        "--scene",
        args.scene,
        "--n-joints",
        str(args.n_joints),
        "--chunk-size",
        str(args.chunk_size),
        "--block-size",
        str(args.block_size),
        "--threads",
        str(threads),
    ]


def child_shard(args: argparse.Namespace) -> None:
    """One shard of a parallel job (``--procs``): prints its generate() wall time as JSON."""
    from morphnet.datagen import generate

    cfg = job_config(Path(args.out), args.n, args)
    cfg = type(cfg).from_dict({**cfg.to_dict(), "shard": args.child_shard, "num_shards": args.procs})
    t0 = time.perf_counter()
    report = generate(cfg, echo=lambda *_: None)
    print(json.dumps({"wall_s": time.perf_counter() - t0, "computed": report["computed"]}))


def parallel_shards(n: int, args: argparse.Namespace) -> dict[str, Any]:
    """``--procs`` concurrent shard processes (1 thread each) + merge: aggregate samples/s."""
    from morphnet.datagen import merge

    with tempfile.TemporaryDirectory(prefix="datagen_bench_") as d:
        out = Path(d) / "par.h5"
        cmd = _child_command(args, "--n", str(n), "--procs", str(args.procs), "--out", str(out), threads=1)
        t0 = time.perf_counter()
        procs = [
            subprocess.Popen([*cmd, "--child-shard", str(k)], stdout=subprocess.PIPE, text=True)
            for k in range(args.procs)
        ]
        outs = [json.loads(p.communicate()[0].strip().splitlines()[-1]) for p in procs]
        wall = time.perf_counter() - t0
        merge(out, echo=lambda *_: None)
    slowest = max(o["wall_s"] for o in outs)
    return {
        "procs": args.procs,
        "n": n,
        "samples_per_s": n / slowest,
        "samples_per_s_incl_startup": n / wall,
        "shard_wall_s": [o["wall_s"] for o in outs],
    }


def child_rss(n: int, args: argparse.Namespace) -> None:
    """Run one job (n = 0: only import the stack) and print the peak RSS (MiB) as JSON."""
    import torch  # noqa: F401

    import morphnet.datagen  # noqa: F401

    result: dict[str, Any] = {"n": n}
    if n:
        from morphnet.datagen import generate

        with tempfile.TemporaryDirectory(prefix="datagen_bench_") as d:
            t0 = time.perf_counter()
            report = generate(job_config(Path(d) / "rss.h5", n, args), echo=lambda *_: None)
            result["wall_s"] = time.perf_counter() - t0
            result["bytes_per_sample"] = report["bytes_per_sample"]
    result["peak_rss_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(json.dumps(result))


def rss_in_subprocess(n: int, args: argparse.Namespace) -> dict[str, Any]:
    cmd = _child_command(args, "--child-rss", str(n), threads=args.threads)
    res = subprocess.run(cmd, capture_output=True, text=True, check=True)
    return json.loads(res.stdout.strip().splitlines()[-1])


def stages(args: argparse.Namespace) -> dict[str, float]:
    """Per-stage seconds per sample on one solve block."""
    import torch

    from morphnet import morse
    from morphnet.datagen import Pipeline

    with tempfile.TemporaryDirectory(prefix="datagen_bench_") as d:
        pipe = Pipeline.build(job_config(Path(d) / "s.h5", args.block_size, args))
    n = args.block_size
    t0 = time.perf_counter()
    u = pipe.sampler.sample(0, n)
    t1 = time.perf_counter()
    eq = pipe.scene.solve(u, options=pipe.options)
    t2 = time.perf_counter()
    out = {}
    for s in ("initial", "distal", "max"):
        ts = time.perf_counter()
        morse.describe(eq.tangents.to(torch.float64), s)
        out[f"label_{s}"] = (time.perf_counter() - ts) / n
    out.update(sample=(t1 - t0) / n, solve=(t2 - t1) / n)
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="small sizes (< 1 min)")
    p.add_argument(
        "--n", type=int, default=None, help="samples of the throughput run (default 20000; quick 8192)"
    )
    p.add_argument("--rss-n", type=int, nargs="+", default=None, help="job sizes of the memory runs")
    p.add_argument("--scene", default="mag3_planar")
    p.add_argument("--n-joints", type=int, default=20)
    p.add_argument("--chunk-size", type=int, default=None, help="default 65536 (quick 8192)")
    p.add_argument("--block-size", type=int, default=4096)
    p.add_argument(
        "--rss-chunk-size", type=int, default=None, help="chunk size of the memory runs (16384; quick 8192)"
    )
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--json", type=Path, default=None, help="write the results as JSON")
    p.add_argument("--procs", type=int, default=2, help="concurrent 1-thread shard processes (0: skip)")
    p.add_argument("--child-rss", type=int, default=None, help=argparse.SUPPRESS)
    p.add_argument("--child-shard", type=int, default=None, help=argparse.SUPPRESS)
    p.add_argument("--out", default=None, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.chunk_size is None:
        args.chunk_size = 8192 if args.quick else 65536
    if args.child_rss is not None:
        child_rss(args.child_rss, args)
        return
    if args.child_shard is not None:
        child_shard(args)
        return
    n = args.n or (8192 if args.quick else 20000)
    rss_n = args.rss_n or ([8192, 24576] if args.quick else [20000, 100000])
    rss_chunk = args.rss_chunk_size or (8192 if args.quick else 16384)

    import torch

    torch.set_num_threads(args.threads)
    from morphnet.datagen import generate

    results: dict[str, Any] = {
        "scene": args.scene,
        "n_joints": args.n_joints,
        "threads": args.threads,
        "block_size": args.block_size,
        "chunk_size": args.chunk_size,
        "python": platform.python_version(),
        "torch": torch.__version__,
        "cpu": platform.processor() or platform.machine(),
        "cpus": os.cpu_count(),
        "load_avg_1min": os.getloadavg()[0],
    }
    results["stage_s_per_sample"] = stages(args)
    with tempfile.TemporaryDirectory(prefix="datagen_bench_") as d:
        t0, c0 = time.perf_counter(), time.process_time()
        report = generate(job_config(Path(d) / "bench.h5", n, args), echo=lambda *_: None)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    results["throughput"] = {
        "n": n,
        "compute_samples_per_s": report["samples_per_s"],
        "end_to_end_samples_per_s": n / wall,
        "end_to_end_samples_per_cpu_s": n / cpu,
        "wall_s": wall,
        "bytes_per_sample": report["bytes_per_sample"],
        "converged_rate": report["converged_rate"],
    }
    if args.procs:
        results["parallel"] = parallel_shards(n, args)
    rss_args = argparse.Namespace(**{**vars(args), "chunk_size": rss_chunk})
    results["memory"] = [rss_in_subprocess(0, rss_args)] + [rss_in_subprocess(k, rss_args) for k in rss_n]

    st = results["stage_s_per_sample"]
    th = results["throughput"]
    lines = [
        f"## Dataset generation — {args.scene}, N = {args.n_joints}, {args.threads} threads "
        f"(block {args.block_size}, chunk {args.chunk_size}; load avg {results['load_avg_1min']:.1f}, "
        f"{results['cpus']} CPUs)",
        "",
        "| metric | value |",
        "|---|---|",
        f"| end-to-end (sample+solve+label+write), n = {n} | "
        f"**{th['end_to_end_samples_per_s']:.0f} samples/s** |",
        f"| end-to-end per CPU-second (load-independent; = wall rate on an idle core at 1 thread) | "
        f"{th['end_to_end_samples_per_cpu_s']:.0f} samples/CPU-s |",
        f"| compute loop only (sample+solve+label+part write) | "
        f"{th['compute_samples_per_s']:.0f} samples/s |",
        *(
            [
                f"| {args.procs} shard processes × 1 thread (joblib-style), n = {n} | "
                f"**{results['parallel']['samples_per_s']:.0f} samples/s** "
                f"({results['parallel']['samples_per_s_incl_startup']:.0f} incl. interpreter start-up) |"
            ]
            if args.procs
            else []
        ),
        f"| file size | {th['bytes_per_sample']:.1f} bytes/sample |",
        f"| converged | {th['converged_rate']:.4%} |",
        "",
        f"| stage (one block of {args.block_size}) | µs/sample | samples/s |",
        "|---|---|---|",
    ]
    for k, v in st.items():
        lines.append(f"| {k} | {v * 1e6:.1f} | {1 / v:.0f} |")
    lines += [
        "",
        f"| peak RSS run (fresh process, chunk {rss_chunk}) | n_samples | peak RSS (MiB) | wall (s) |",
        "|---|---|---|---|",
    ]
    for m in results["memory"]:
        lines.append(
            f"| {'imports only' if m['n'] == 0 else 'generate'} | {m['n']} | {m['peak_rss_mib']:.0f} | "
            f"{m.get('wall_s', 0):.1f} |"
        )
    print("\n".join(lines))
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
