"""Dataset generation end to end: sample → solve → label ``initial``/``distal``/``max`` → write HDF5.

The job: ``scene`` with ``n_joints`` joints (``mag3_planar``, N = 20), the field sampler (uniform in the
ball |B| ≤ B max), the float64 continuation solver (``conf/solver/default.yaml``), labels ``initial``,
``distal``, ``max``, gzip-4 + shuffle + fletcher32, seed 0. Measured:

* **throughput**: :func:`morphnet.datagen.generate` in this process on ``n`` samples with ``threads``
  torch threads: samples/s of the compute loop and of the whole job including the HDF5 assembly (also per
  CPU second), plus a per-stage breakdown on one solve block (sampling, ``Scene.solve``, labelling with
  each strategy);
* **parallel shards**: ``procs`` concurrent shard processes with one torch thread each (what
  ``hydra/launcher=joblib`` runs): samples/s of the slowest shard's ``generate`` (and including the
  interpreter start-up), then ``merge`` (0: skipped);
* **peak memory**: ``ru_maxrss`` of a fresh interpreter running one whole job for each of ``rss_n``
  (chunks of ``rss_chunk_size``), and of one that only imports the stack (the floor): memory is bounded
  by one chunk of outputs and one solve block, not by ``n_samples``. An exec'd child's ``ru_maxrss``
  starts from its parent's resident size, so the child's own high-water mark (``VmHWM``) is reported
  beside it;
* **bytes per sample** of the published file.
"""

from __future__ import annotations

import json
import platform
import tempfile
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from morphnet.bench.report import (
    Echo,
    SuiteReport,
    load_average,
    markdown_table,
    maxrss_mib,
    python_json,
    rss_mib,
    suite_config,
    suite_report,
)

__all__ = ["DatagenBenchConfig", "bench_datagen", "child_rss", "child_shard", "job", "markdown", "run"]

STRATEGIES = ("initial", "distal", "max")


@dataclass(frozen=True)
class DatagenBenchConfig:
    """Sizes of the ``datagen`` suite (``conf/bench/datagen.yaml``)."""

    scene: str = "mag3_planar"
    n_joints: int = 20
    n: int = 20_000
    rss_n: tuple[int, ...] = (20_000, 100_000)
    chunk_size: int = 65_536
    rss_chunk_size: int = 16_384
    block_size: int = 4096
    threads: int = 2
    procs: int = 2

    def __post_init__(self) -> None:  # the job's sizes are checked by GenerateConfig
        if self.procs < 0:
            raise ValueError(f"procs must be >= 0, got {self.procs}")


def job(conf: DatagenBenchConfig, n: int, **changes: Any) -> dict[str, Any]:
    """The benchmark's ``generate`` config of ``n`` samples as a plain mapping (``changes`` replace keys;
    ``out`` is set by whoever runs it)."""
    from morphnet.physics.config import load_scene_config

    scene = load_scene_config(conf.scene)
    scene["robot"]["n_joints"] = conf.n_joints
    return {
        "scene": scene,
        "n_samples": n,
        "seed": 0,
        "chunk_size": conf.chunk_size,
        "block_size": conf.block_size,
        "threads": conf.threads,
        "progress": False,
        "labeller": {"strategies": list(STRATEGIES)},
        **changes,
    }


def _generate(spec: Mapping[str, Any], out: Path) -> tuple[dict[str, Any], float, float]:
    """Run the job ``spec`` into ``out``: its summary, wall and CPU seconds."""
    from morphnet.datagen import GenerateConfig, generate

    cfg = GenerateConfig.from_dict({**spec, "out": str(out)})
    t0, c0 = time.perf_counter(), time.process_time()
    summary = generate(cfg, echo=lambda *_: None)
    return summary, time.perf_counter() - t0, time.process_time() - c0


def child_rss(spec: str | None) -> None:
    """Fresh-interpreter entry: run the job ``spec`` (JSON; None: only import the stack) and print the peak
    RSS (MiB) as JSON."""
    import morphnet.datagen  # noqa: F401  (the floor: torch and the generator)

    result: dict[str, Any] = {"n": 0}
    if spec is not None:
        job_spec = json.loads(spec)
        with tempfile.TemporaryDirectory(prefix="datagen_bench_") as d:
            summary, wall, _ = _generate(job_spec, Path(d) / "rss.h5")
        result.update(n=job_spec["n_samples"], wall_s=wall, bytes_per_sample=summary["bytes_per_sample"])
    result["peak_rss_mib"] = maxrss_mib()
    result["own_peak_rss_mib"] = rss_mib()[1]
    print(json.dumps(result))


def child_shard(spec: str, out: str) -> None:
    """Fresh-interpreter entry: one shard of the job ``spec`` (JSON); prints its ``generate`` wall time."""
    summary, wall, _ = _generate(json.loads(spec), Path(out))
    print(json.dumps({"wall_s": wall, "computed": summary["computed"]}))


def _in_fresh_interpreters(*calls: str) -> list[Any]:
    return python_json(*(f"from morphnet.bench.datagen import child_rss, child_shard; {c}" for c in calls))


def stages(conf: DatagenBenchConfig) -> dict[str, float]:
    """Seconds per sample of each stage on one solve block (the certificate: error estimate and
    :func:`morphnet.morphology.certify.certify` of the three labels)."""
    from morphnet.datagen import BlockSolver, GenerateConfig
    from morphnet.morphology import morse
    from morphnet.morphology.certify import certify

    n = conf.block_size
    blocks = BlockSolver.build(GenerateConfig.from_dict({**job(conf, n), "out": "unused.h5"}))
    t0 = time.perf_counter()
    u = blocks.sampler.sample(0, n)
    t1 = time.perf_counter()
    eq = blocks.scene.solve(u, options=blocks.options)
    t2 = time.perf_counter()
    out, labels = {}, {}
    for s in STRATEGIES:
        start = time.perf_counter()
        labels[s] = morse.describe(eq.tangents.to(torch.float64), s)
        out[f"label_{s}"] = (time.perf_counter() - start) / n
    start = time.perf_counter()
    certify(blocks.scene, eq, labels, options=blocks.options)
    out["certify"] = (time.perf_counter() - start) / n
    return {**out, "sample": (t1 - t0) / n, "solve": (t2 - t1) / n}


def parallel_shards(conf: DatagenBenchConfig) -> dict[str, Any]:
    """``procs`` concurrent one-thread shard processes of the ``n``-sample job, then ``merge``."""
    from morphnet.datagen import merge

    with tempfile.TemporaryDirectory(prefix="datagen_bench_") as d:
        out = Path(d) / "par.h5"
        calls = [
            f"child_shard({json.dumps(job(conf, conf.n, threads=1, shard=k, num_shards=conf.procs))!r}, "
            f"{str(out)!r})"
            for k in range(conf.procs)
        ]
        t0 = time.perf_counter()
        shards = _in_fresh_interpreters(*calls)
        wall = time.perf_counter() - t0
        merge(out, echo=lambda *_: None)
    slowest = max(s["wall_s"] for s in shards)
    return {
        "procs": conf.procs,
        "n": conf.n,
        "samples_per_s": conf.n / slowest,
        "samples_per_s_incl_startup": conf.n / wall,
        "shard_wall_s": [s["wall_s"] for s in shards],
    }


def bench_datagen(conf: DatagenBenchConfig, echo: Echo = print) -> dict[str, Any]:
    """Every measurement (see the module docstring); a JSON-serialisable mapping."""
    threads = torch.get_num_threads()
    torch.set_num_threads(conf.threads)
    try:
        result: dict[str, Any] = {"load_start": load_average(), "stage_s_per_sample": stages(conf)}
        echo("stages: " + ", ".join(f"{k} {1e6 * v:.1f} µs" for k, v in result["stage_s_per_sample"].items()))
        with tempfile.TemporaryDirectory(prefix="datagen_bench_") as d:
            summary, wall, cpu = _generate(job(conf, conf.n), Path(d) / "bench.h5")
        result["throughput"] = {
            "n": conf.n,
            "compute_samples_per_s": summary["samples_per_s"],
            "end_to_end_samples_per_s": conf.n / wall,
            "end_to_end_samples_per_cpu_s": conf.n / cpu,
            "wall_s": wall,
            "bytes_per_sample": summary["bytes_per_sample"],
            "converged_rate": summary["converged_rate"],
        }
        echo(f"one process: {conf.n / wall:.0f} samples/s end to end")
        if conf.procs:
            result["parallel"] = parallel_shards(conf)
            echo(f"{conf.procs} shards: {result['parallel']['samples_per_s']:.0f} samples/s")
        specs = [json.dumps(job(conf, n, chunk_size=conf.rss_chunk_size)) for n in conf.rss_n]
        result["memory"] = _in_fresh_interpreters("child_rss(None)", *(f"child_rss({s!r})" for s in specs))
        echo("peak RSS (MiB): " + ", ".join(f"{m['peak_rss_mib']:.0f}" for m in result["memory"]))
    finally:
        torch.set_num_threads(threads)
    result["load_end"] = load_average()
    return result


def markdown(result: Mapping[str, Any], conf: DatagenBenchConfig) -> str:
    """The throughput, stage and memory tables."""
    th, par = result["throughput"], result.get("parallel")
    rows = [
        [
            f"end-to-end (sample+solve+label+write), n = {conf.n}",
            f"**{th['end_to_end_samples_per_s']:.0f} samples/s**",
        ],
        [
            "end-to-end per CPU-second (load-independent; = wall rate on an idle core at 1 thread)",
            f"{th['end_to_end_samples_per_cpu_s']:.0f} samples/CPU-s",
        ],
        ["compute loop only (sample+solve+label+part write)", f"{th['compute_samples_per_s']:.0f} samples/s"],
    ]
    if par:
        rows.append(
            [
                f"{par['procs']} shard processes × 1 thread (joblib-style), n = {par['n']}",
                f"**{par['samples_per_s']:.0f} samples/s** ({par['samples_per_s_incl_startup']:.0f} incl. "
                "interpreter start-up)",
            ]
        )
    rows += [
        ["file size", f"{th['bytes_per_sample']:.1f} bytes/sample"],
        ["converged", f"{th['converged_rate']:.4%}"],
    ]
    stage_rows = [[k, f"{v * 1e6:.1f}", f"{1 / v:.0f}"] for k, v in result["stage_s_per_sample"].items()]
    memory_rows = [
        [
            "imports only" if m["n"] == 0 else "generate",
            m["n"],
            f"{m['peak_rss_mib']:.0f}",
            f"{m['own_peak_rss_mib']:.0f}",
            f"{m.get('wall_s', 0):.1f}",
        ]
        for m in result["memory"]
    ]
    return "\n\n".join(
        [
            f"`{conf.scene}`, N = {conf.n_joints}, field sampler, float64 continuation, labels "
            f"{'/'.join(STRATEGIES)}, gzip-4; {conf.threads} torch thread(s) in this process (block "
            f"{conf.block_size}, chunk {conf.chunk_size}); load average {result['load_start']} at the start, "
            f"{result['load_end']} at the end; torch {torch.__version__}, "
            f"{platform.processor() or platform.machine()}.",
            markdown_table(["metric", "value"], rows),
            markdown_table([f"stage (one block of {conf.block_size})", "µs/sample", "samples/s"], stage_rows),
            markdown_table(
                [
                    f"peak RSS run (fresh process, chunk {conf.rss_chunk_size})",
                    "n_samples",
                    "peak RSS (MiB)",
                    "own peak (VmHWM, MiB)",
                    "wall (s)",
                ],
                memory_rows,
            ),
        ]
    )


def run(cfg: Mapping[str, Any], out_dir: Path, quick: bool, echo: Echo) -> SuiteReport:
    """The ``datagen`` suite of ``morphnet-bench``."""
    conf = suite_config(DatagenBenchConfig, cfg, quick, "datagen")
    result = bench_datagen(conf, echo)
    return suite_report("datagen", conf, result, markdown(result, conf), [])
