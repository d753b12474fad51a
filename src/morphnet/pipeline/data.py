"""Stage 1: the training file and a test file (another seed) through ``morphnet.datagen.generate``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from omegaconf import OmegaConf, open_dict

from morphnet.bench.report import SuiteReport, markdown_table
from morphnet.datagen.job import shard_path
from morphnet.pipeline.context import Context
from morphnet.util.hydra import compose_app

__all__ = ["run"]


def _generate_shard(config: Any) -> dict[str, Any]:
    """One shard in a worker process (spawned: a fresh interpreter with its own torch)."""
    from morphnet.datagen import generate

    return generate(config, echo=lambda line: print(f"[shard {config.shard}] {line}", flush=True))


def _local_shards(ctx: Context, shards: list[Any]) -> list[dict[str, Any]]:
    """Shards in parallel spawned processes on this machine."""
    import multiprocessing

    with multiprocessing.get_context("spawn").Pool(len(shards)) as pool:
        parts = pool.map(_generate_shard, shards)
        pool.close()  # let the workers exit on their own (terminate() can leak their semaphores)
        pool.join()
    return parts


def _slurm_shards(ctx: Context, shards: list[Any]) -> list[dict[str, Any]]:
    """The shards not yet published as one Slurm array; the published ones are confirmed here (a file of
    another config is refused as by ``morphnet-generate``)."""
    from morphnet.datagen import generate
    from morphnet.datagen.job import shard_progress
    from morphnet.util.slurm import Failure, failure_line

    assert ctx.slurm is not None
    todo = [c for c in shards if not shard_path(c.out, c.shard, c.num_shards).is_file()]
    done: dict[int, dict[str, Any]] = {}
    if todo:

        def describe(f: Failure) -> str:
            c = todo[f.index]
            rerun = f"the same command with out={ctx.out}"
            return failure_line(f"{Path(c.out).name} shard {c.shard}", f, shard_progress(c), rerun)

        folder = ctx.out / "slurm" / f"data-{Path(todo[0].out).stem}"
        results = ctx.slurm.run(
            _generate_shard, [[c] for c in todo], folder, "morphnet-generate", describe, echo=ctx.say
        )
        done = {c.shard: r for c, r in zip(todo, results, strict=True)}
    return [done.get(c.shard) or generate(c, echo=lambda _line: None) for c in shards]


def _generate_sharded(ctx: Context, config: Any, workers: int) -> dict[str, Any]:
    """``config`` split into ``workers`` shards generated in parallel (local processes, or a Slurm array
    with ``launcher=slurm``), merged into one file."""
    import dataclasses
    import time

    from morphnet.datagen.job import file_summary
    from morphnet.datagen.merge import merge

    # shard 0 shows its progress (the shards are of equal size: its rate and ETA are the file's); on
    # Slurm each shard uses the CPUs of its task (threads=None follows SLURM_CPUS_PER_TASK)
    threads = None if ctx.slurm else 1
    shards = [
        dataclasses.replace(
            config,
            shard=k,
            num_shards=workers,
            threads=threads,
            progress=config.progress and k == 0 and not ctx.slurm,
        )
        for k in range(workers)
    ]
    t0 = time.perf_counter()
    parts = (_slurm_shards if ctx.slurm else _local_shards)(ctx, shards)
    wall = time.perf_counter() - t0
    if workers > 1:
        merge(config.out, echo=ctx.say)
    summary = file_summary(Path(config.out), config.labeller.strategies)
    computed = sum(int(p.get("computed") or 0) for p in parts)
    reused = all(p.get("already_complete") for p in parts)
    size = sum(Path(p["path"]).stat().st_size for p in parts) / max(summary.rows, 1)
    return summary.report(
        path=str(config.out),
        computed=computed,
        wall_s=wall,
        already_complete=reused,
        excluded_unconverged=sum(int(p.get("excluded_unconverged") or 0) for p in parts),
        samples_per_s=computed / wall if computed and wall > 0 else None,
        bytes_per_sample=size,
        workers=workers,
    )


def _generate_one(ctx: Context, role: str, n: int, seed: int) -> dict[str, Any]:
    from morphnet.datagen import generate
    from morphnet.datagen.config import config_from_hydra

    path = ctx.out / "data" / f"{role}.h5"
    args = [*ctx.overrides, f"n_samples={n}", f"seed={seed}", f"out={path}"]
    extra = [f"progress={str(ctx.progress).lower()}", *([f"threads={ctx.threads}"] if ctx.threads else [])]
    gcfg = compose_app("generate", args + extra)
    # the pipeline's own scene and solver are the truth (its overrides should rebuild them exactly)
    for key, mine in (("scene", ctx.scene_cfg), ("solver", ctx.solver_cfg)):
        if OmegaConf.to_container(gcfg[key], resolve=True) != mine:
            ctx.say(f"note: morphnet-generate composes another {key} from {ctx.overrides}; using the run's")
            with open_dict(gcfg):
                gcfg[key] = mine
    config = config_from_hydra(gcfg)
    # shards cover whole solve blocks: no more processes than blocks
    blocks = -(-config.n_samples // config.block_size)
    workers = min(ctx.slurm.shards if ctx.slurm else ctx.cfg.workers, blocks)
    shard_args = [f"shard={','.join(map(str, range(workers)))}", f"num_shards={workers}"]
    if ctx.slurm:
        s = ctx.slurm
        launcher = [f"hydra.launcher.{k}={getattr(s, k)}" for k in ("cpus_per_task", "mem_gb", "timeout_min")]
        launcher += [f"hydra.launcher.{k}={getattr(s, k)}" for k in ("partition", "account") if getattr(s, k)]
        app = "morphnet-generate -m hydra/launcher=slurm"
        ctx.command(f"data ({role})", app, args + shard_args + launcher)
    elif workers > 1:
        ctx.command(f"data ({role})", "morphnet-generate -m hydra/launcher=joblib", args + shard_args)
    else:
        ctx.command(f"data ({role})", "morphnet-generate", args)
    if workers > 1:
        ctx.command(f"data ({role}, merge)", "morphnet-merge", [f"out={path}"])
    where = "Slurm array tasks" if ctx.slurm else "processes"
    ctx.say(f"{role}: {n} samples, seed {seed} → {path}" + (f" ({workers} {where})" if workers > 1 else ""))
    if workers > 1 or ctx.slurm:
        summary = _generate_sharded(ctx, config, workers)
    else:
        summary = generate(config, echo=ctx.say)
    return {"role": role, "path": str(path), "seed": seed, **summary}


def run(ctx: Context) -> SuiteReport:
    """Generate (or reuse, or resume) ``<out>/data/train.h5`` and ``<out>/data/test.h5``."""
    c = ctx.cfg
    files = [
        _generate_one(ctx, "train", c.n_train, c.seed),
        _generate_one(ctx, "test", c.n_test, c.test_seed),
    ]
    ctx.state["train_path"], ctx.state["test_path"] = files[0]["path"], files[1]["path"]
    rows = []
    for f in files:
        rate = f.get("samples_per_s")
        rows.append(
            [
                f["role"],
                f["samples"],
                f["seed"],
                f"{f['converged_rate']:.3%}",
                f"{f['stable_rate']:.3%}",
                "reused" if f.get("already_complete") else (f"{rate:.0f}" if rate else "—"),
                "—" if f.get("already_complete") else f"{f.get('wall_s', 0.0):.1f}",
                f"{f['bytes_per_sample']:.0f}",
            ]
        )
    table = markdown_table(
        ["file", "samples", "seed", "converged", "stable", "samples/s", "time (s)", "bytes/sample"], rows
    )
    strategies = [k[len("classes_") :] for k in files[0] if k.startswith("classes_")]
    hist_rows = []
    for s in strategies:
        for f in files:
            total = max(sum(f[f"classes_{s}"].values()), 1)
            hist = ", ".join(f"{k} {v / total:.1%}" for k, v in f[f"classes_{s}"].items())
            hist_rows.append([s, f["role"], hist, f"{f[f'ambiguous_{s}']:.3%}"])
    md = "\n\n".join(
        [
            f"Scene `{ctx.scene.name}` ({', '.join(ctx.scene.actuation_names)}), equilibria by the "
            f"`{ctx.solver_cfg.get('method')}` solver (float64), Morse labels per strategy; the test file is "
            "drawn with another seed.",
            table,
            "Class frequencies (fraction of labelled samples):",
            markdown_table(["strategy", "file", "classes", "ambiguous"], hist_rows),
            "Commands:\n\n```bash\n"
            + "\n".join(cmd for stage, cmd in ctx.commands if stage.startswith("data"))
            + "\n```",
        ]
    )
    reused = all(f.get("already_complete") for f in files)
    return SuiteReport("data", md, data={"files": files, "reused": reused})
