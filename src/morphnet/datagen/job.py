"""A resumable, crash-safe generation job: parts in a work directory, atomic publication of the file.

Layout next to the output ``<out>`` (or ``<stem>-shard-<i>-of-<n><suffix>`` for a shard)::

    <out>.parts/manifest.json                  config hash + content config of the job (written first)
    <out>.parts/part-<b0>-<b1>.npz             solve blocks [b0, b1): written to a temp name, fsynced, renamed
    <out>.parts/lock                           flock held by the running process

A job killed at any moment (``kill -9`` included) and started again with the same command keeps every
complete part (a part exists under its final name only once fully written), computes the missing blocks
and assembles the HDF5 file under a temporary name in the work directory, then publishes it by atomic
rename (:func:`morphnet.util.files.publish`, the writer every command shares) and removes the work
directory. The samples of a block depend only on the content
config, so the assembled file is identical to an uninterrupted run's. A file already at ``out`` is
never replaced unless ``overwrite=true``: a complete file of the same config is reported as already
complete; a foreign, corrupt or differently-configured file is refused (checked again under the lock, so
a file another process published meanwhile is never replaced either).
"""

from __future__ import annotations

import collections
import contextlib
import json
import logging
import os
import re
import shutil
import sys
import time
import zipfile
from collections.abc import Callable, Generator, Iterable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import torch
import yaml

from morphnet.data.format import DATASET_FORMAT, FORMAT_VERSION
from morphnet.data.reader import MorphDataset, read_attrs
from morphnet.datagen.blocks import BlockSolver
from morphnet.datagen.chunks import ChunkWriter
from morphnet.datagen.config import (
    NON_CONTENT_KEYS,
    GenerateConfig,
    config_diff,
    config_hash,
    content_config,
    without_new_defaults,
)
from morphnet.datagen.summary import Summary
from morphnet.morphology import morse
from morphnet.physics.hessian import one_thread
from morphnet.physics.scene import PHYSICS_VERSION
from morphnet.util.files import OutputBusyError, OutputExistsError, locked, publish, write_bytes
from morphnet.util.progress import progress_bar
from morphnet.util.slurm import allocated_cpus

__all__ = [
    "DatasetExistsError",
    "file_summary",
    "generate",
    "shard_path",
    "shard_progress",
    "stored_content",
    "work_dir",
]

log = logging.getLogger("morphnet.datagen")

PARTS_FORMAT = "morphnet-parts"
_PART_RE = re.compile(r"^part-(\d{8})-(\d{8})\.npz$")
_META = "__meta__"


class DatasetExistsError(OutputExistsError):
    """``out`` (or its work directory) holds something this job must not overwrite."""


def shard_path(out: str | os.PathLike[str], shard: int, num_shards: int) -> Path:
    """The file a shard writes: ``out`` itself for one shard, else ``<stem>-shard-<i>-of-<n><suffix>``."""
    p = Path(out)
    if num_shards == 1:
        return p
    return p.with_name(f"{p.stem}-shard-{shard:05d}-of-{num_shards:05d}{p.suffix}")


def work_dir(target: Path) -> Path:
    return target.with_name(target.name + ".parts")


@contextlib.contextmanager
def _locked(directory: Path) -> Iterator[None]:
    """The job's lock: ``<work dir>/lock`` (kept in the work directory, which goes when the job is done)."""
    with contextlib.ExitStack() as stack:
        try:
            stack.enter_context(locked(directory, lock_file=directory / "lock", remove=False))
        except OutputBusyError:
            raise DatasetExistsError(
                f"{directory}: another morphnet-generate process is writing this dataset"
            ) from None
        yield


def stored_content(attrs: dict[str, Any]) -> dict[str, Any]:
    """The content config a dataset file records (its config attribute without the non-content keys,
    plus the package and physics versions), for :func:`morphnet.datagen.config.config_diff`."""
    try:
        full = yaml.safe_load(attrs.get("config", "")) or {}
    except yaml.YAMLError:
        return {}
    if not isinstance(full, dict):
        return {}
    return without_new_defaults(
        {
            **{k: v for k, v in full.items() if k not in NON_CONTENT_KEYS},
            "package_version": attrs.get("package_version"),
            "physics_version": attrs.get("physics_version", 1),  # files before the attribute: model 1
        }
    )


# ------------------------------------------------------------------------------------------ parts
@dataclass
class _Part:
    blocks: tuple[int, int]
    path: Path
    rows: int
    requested: int
    excluded: int


def _part_name(b0: int, b1: int) -> str:
    return f"part-{b0:08d}-{b1:08d}.npz"


def _read_meta(path: Path) -> dict[str, Any]:
    with zipfile.ZipFile(path) as z:
        names = set(z.namelist())
        meta = json.loads(bytes(np.load(z.open(f"{_META}.npy"), allow_pickle=False)).decode())
    meta["_members"] = sorted(n[:-4] for n in names if n.endswith(".npy") and n != f"{_META}.npy")
    return meta


def _write_part(
    directory: Path, blocks: tuple[int, int], arrays: dict[str, np.ndarray], meta: dict[str, Any]
) -> Path:
    path = directory / _part_name(*blocks)
    payload: dict[str, Any] = {_META: np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8), **arrays}
    with publish(path, overwrite=True, lock=False) as tmp, open(tmp, "wb") as fh:  # under the job's lock
        np.savez(fh, **payload)
    return path


def _load_part(part: _Part, specs: dict[str, tuple[np.dtype, tuple[int, ...]]]) -> dict[str, np.ndarray]:
    """All arrays of a part (zip CRCs checked), validated against the layout."""
    with np.load(part.path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in specs}
    for k, (dt, tail) in specs.items():
        a = arrays[k]
        if a.dtype != dt or a.shape != (part.rows, *tail):
            raise ValueError(
                f"{part.path.name}: {k} has {a.dtype}{a.shape}, expected {dt}{(part.rows, *tail)}"
            )
    return arrays


def _blocks_in_threads(
    compute: Callable[[int], tuple[dict[str, np.ndarray], int]], blocks: list[int], workers: int
) -> Generator[tuple[dict[str, np.ndarray], int], None, None]:
    """``compute(block)`` of each block, yielded in block order; with ``workers > 1``, ``workers`` blocks at
    a time in threads (at most ``2 × workers`` ahead of the consumer), each on one torch thread (so one
    kernel thread too): a block is computed alone by the same code whichever thread runs it, so the results
    are those of the serial loop bit for bit. torch and the compiled kernels release the GIL; the blocks
    share no state but read-only caches. Threads per block instead of per operation: no barrier between the
    threads at every torch operation, which on a busy machine stalls each one until all are scheduled."""
    if workers <= 1:
        yield from map(compute, blocks)
        return
    pending: collections.deque[Future[tuple[dict[str, np.ndarray], int]]] = collections.deque()
    with one_thread(), ThreadPoolExecutor(workers, thread_name_prefix="morphnet-block") as pool:
        try:
            for block in blocks:
                pending.append(pool.submit(compute, block))
                if len(pending) > 2 * workers:
                    yield pending.popleft().result()
            while pending:
                yield pending.popleft().result()
        finally:
            for f in pending:
                f.cancel()


class _Job:
    def __init__(self, config: GenerateConfig, echo: Callable[[str], None]) -> None:
        self.config = config
        self.echo = echo
        self.solver = BlockSolver.build(config)
        self.blocks = self.solver.shard_blocks()
        b0, b1 = self.blocks
        self.start = self.solver.block_range(b0)[0]
        self.stop = self.solver.block_range(b1 - 1)[1]
        self.target = shard_path(config.out, config.shard, config.num_shards)
        self.workdir = work_dir(self.target)
        self.content = content_config(config)
        self.hash = config_hash(self.content)
        self.job_hash = config_hash(content_config(config, with_shard=False))
        self.specs = self.solver.specs()

    # ------------------------------------------------------------------ checks
    def existing_target(self) -> bool:
        """True when ``target`` already holds this job's complete file; raises when it must not be touched."""
        t = self.target
        if not t.exists():
            return False
        if t.is_dir():
            raise DatasetExistsError(f"{t} is a directory; choose another out")
        try:
            attrs = read_attrs(t)
        except ValueError as exc:
            if self.config.overwrite:
                return False
            raise DatasetExistsError(
                f"{t} exists and is not a readable morphnet dataset ({exc}); refusing to overwrite it "
                "(pass overwrite=true to replace it)"
            ) from None
        if attrs["config_hash"] == self.hash and not self.config.overwrite:
            return True
        if self.config.overwrite:
            return False
        raise DatasetExistsError(
            f"{t} is a morphnet dataset generated with a different config "
            f"({config_diff(stored_content(attrs), self.content)}); refusing to overwrite it "
            "(pass overwrite=true to replace it, or choose another out)"
        )

    def prepare_workdir(self) -> None:
        d = self.workdir
        for p in d.iterdir():
            if ".tmp" in p.name:
                p.unlink()
        manifest = d / "manifest.json"
        if manifest.exists():
            try:
                data = json.loads(manifest.read_text())
                ok = data.get("format") == PARTS_FORMAT and data.get("config_hash") == self.hash
            except (ValueError, OSError):
                data, ok = {}, False
            if not ok:
                if not self.config.overwrite:
                    raise DatasetExistsError(
                        f"{d} holds parts of a different config "
                        f"({config_diff(data.get('content', {}), self.content)}); re-run the original "
                        "command to finish it, or pass overwrite=true to discard it"
                    )
                self.echo(f"overwrite=true: discarding the parts in {d}")
                for p in d.iterdir():
                    if p.name != "lock":
                        shutil.rmtree(p) if p.is_dir() else p.unlink()
        if not manifest.exists():
            text = json.dumps(
                {
                    "format": PARTS_FORMAT,
                    "config_hash": self.hash,
                    "job_hash": self.job_hash,
                    "blocks": list(self.blocks),
                    "target": self.target.name,
                    "content": self.content,
                },
                indent=1,
                sort_keys=True,
                default=str,
            )
            write_bytes(manifest, text.encode(), overwrite=True, lock=False)  # under the job's lock

    def scan_parts(self) -> list[_Part]:
        """Complete parts of this job, non-overlapping, in block order (corrupt ones are removed)."""
        found: list[_Part] = []
        for p in sorted(self.workdir.iterdir()):
            m = _PART_RE.match(p.name)
            if not m:
                continue
            b0, b1 = int(m.group(1)), int(m.group(2))
            try:
                meta = _read_meta(p)
            except (OSError, ValueError, KeyError, zipfile.BadZipFile) as exc:
                log.warning("removing unreadable part %s (%s)", p.name, exc)
                p.unlink()
                continue
            if meta.get("config_hash") != self.hash:
                raise DatasetExistsError(
                    f"{p}: a part of another config in this job's work directory; "
                    "pass overwrite=true to discard the work directory"
                )
            if (
                meta.get("blocks") != [b0, b1]
                or set(meta["_members"]) != set(self.specs)
                or not self.blocks[0] <= b0 < b1 <= self.blocks[1]
            ):
                log.warning("removing inconsistent part %s", p.name)
                p.unlink()
                continue
            found.append(_Part((b0, b1), p, int(meta["rows"]), int(meta["requested"]), int(meta["excluded"])))
        chosen: list[_Part] = []
        covered = self.blocks[0]
        for part in sorted(found, key=lambda q: q.blocks):
            if part.blocks[0] >= covered:
                chosen.append(part)
                covered = part.blocks[1]
        return chosen

    def todo(self, parts: list[_Part]) -> list[tuple[int, int]]:
        """Missing block ranges, cut on the chunk grid of this job."""
        per = max(1, -(-self.config.chunk_size // self.config.block_size))
        covered = np.zeros(self.blocks[1] - self.blocks[0], dtype=bool)
        for p in parts:
            covered[p.blocks[0] - self.blocks[0] : p.blocks[1] - self.blocks[0]] = True
        ranges: list[tuple[int, int]] = []
        b = self.blocks[0]
        while b < self.blocks[1]:
            if covered[b - self.blocks[0]]:
                b += 1
                continue
            grid_end = self.blocks[0] + ((b - self.blocks[0]) // per + 1) * per
            e = b
            while e < min(grid_end, self.blocks[1]) and not covered[e - self.blocks[0]]:
                e += 1
            ranges.append((b, e))
            b = e
        return ranges

    # ------------------------------------------------------------------ run
    def parts_in_order(
        self,
        parts: list[_Part],
        done: int,
        workers: int = 1,
        ranges: list[tuple[int, int]] | None = None,
    ) -> Generator[tuple[_Part, dict[str, np.ndarray] | None], None, None]:
        """Every part of the job in block order, with its arrays: the complete ``parts`` found (arrays None:
        read when written into the file) and the missing ``ranges`` (default :meth:`todo`) computed,
        ``workers`` blocks at a time (:func:`_blocks_in_threads`), each written as a part before it is
        yielded; ``done``: the samples of ``parts`` (the progress bar's start)."""
        cfg = self.config
        bar = progress_bar(
            self.stop - self.start,
            desc=f"{self.solver.scene.name}"
            + (f" shard {cfg.shard}/{cfg.num_shards}" if cfg.num_shards > 1 else ""),
            unit="sample",
            initial=done,
            file=sys.stderr,
            enabled=cfg.progress,
            unit_scale=True,
            dynamic_ncols=True,
            mininterval=1.0,
            smoothing=0.1,
        )
        ranges = self.todo(parts) if ranges is None else ranges
        ends = dict(ranges)
        slots = sorted([(p.blocks[0], p) for p in parts] + [(b0, None) for b0 in ends], key=lambda x: x[0])
        blocks = [b for b0, b1 in ranges for b in range(b0, b1)]
        results = _blocks_in_threads(self.solver.compute, blocks, workers)
        try:
            for b0, part in slots:
                if part is not None:
                    yield part, None
                    continue
                b1 = ends[b0]
                chunks, excluded, requested = [], 0, 0
                for block in range(b0, b1):
                    arrays, ex = next(results)
                    chunks.append(arrays)
                    excluded += ex
                    s, e = self.solver.block_range(block)
                    requested += e - s
                    bar.update(e - s)
                merged = {k: np.concatenate([c[k] for c in chunks]) for k in self.specs}
                rows = len(merged["sample_index"])
                meta = {
                    "format": PARTS_FORMAT,
                    "config_hash": self.hash,
                    "blocks": [b0, b1],
                    "rows": rows,
                    "requested": requested,
                    "excluded": excluded,
                }
                path = _write_part(self.workdir, (b0, b1), merged, meta)
                yield _Part((b0, b1), path, rows, requested, excluded), merged
        finally:
            results.close()
            bar.close()

    def attrs(self, rows: int, requested: int, excluded: int) -> dict[str, Any]:
        cfg, scene = self.config, self.solver.scene
        import h5py as _h5py

        from morphnet.util.version import __version__

        return {
            "format": DATASET_FORMAT,
            "format_version": FORMAT_VERSION,
            "config": yaml.safe_dump(
                cfg.to_dict()
                if not isinstance(cfg.scene, str)
                else {**cfg.to_dict(), "scene": self.content["scene"]},
                sort_keys=False,
            ),
            "config_hash": self.hash,
            "job_hash": self.job_hash,
            "actuation_names": json.dumps(list(scene.actuation_names)),
            "class_names": json.dumps(
                {
                    s: {str(c): morse.class_name(c, s) for c in range(scene.n_joints + 1)}
                    for s in cfg.labeller.strategies
                }
            ),
            "strategies": json.dumps(list(cfg.labeller.strategies)),
            "fields": json.dumps(list(self.specs)),
            "scene": scene.name,
            "seed": cfg.seed,
            "n_samples": rows,
            "n_requested": requested,
            "job_n_samples": cfg.n_samples,
            "sample_offset": self.start,
            "shard": cfg.shard,
            "num_shards": cfg.num_shards,
            "block_size": cfg.block_size,
            "sampler": cfg.sampler.name,
            "package_version": __version__,
            "physics_version": PHYSICS_VERSION,
            "torch_version": str(torch.__version__),
            "h5py_version": str(_h5py.__version__),
            "n_joints": scene.n_joints,
            "dof": scene.dof,
            "excluded_unconverged": excluded,
            **self.identity_attrs(),
        }

    def identity_attrs(self) -> dict[str, Any]:
        """``scene_hash``, ``physics_hash`` and the readable ``identity`` (JSON) of the samples' physics
        (:mod:`morphnet.morphology.identity`); not part of the content hash (it follows from the config)."""
        from morphnet.morphology.identity import identity_attrs, physics_identity

        lab = self.config.labeller
        identity = physics_identity(
            self.solver.scene, self.solver.options, lab.tol, lab.n_directions, lab.tau
        )
        record = identity_attrs(identity)
        return {**record, "identity": json.dumps(record["identity"], sort_keys=False)}

    def assemble(
        self,
        parts: Iterable[tuple[_Part, dict[str, np.ndarray] | None]],
        rows: int,
        summary: Summary,
        workers: int = 1,
    ) -> list[_Part]:
        """Write the HDF5 file of ``rows`` rows from ``parts`` in block order (:meth:`parts_in_order`: each
        part's rows written as it comes, its chunks compressed in ``workers`` threads by
        :class:`morphnet.datagen.chunks.ChunkWriter`, so that a computing job writes its file as it goes)
        under a temp name, then publish it atomically; returns the parts."""
        st = self.config.store
        comp: dict[str, Any] = {}
        if st.compression != "none":
            comp = {"compression": st.compression, "shuffle": True}
            if st.compression == "gzip":
                comp["compression_opts"] = st.compression_level
        written: list[_Part] = []
        with (
            publish(self.target, overwrite=True, lock=False, tmp_dir=self.workdir) as tmp,
            h5py.File(tmp, "w") as f,
            ChunkWriter(f, workers) as writer,
        ):
            for name, (dt, tail) in self.specs.items():
                f.create_dataset(
                    name,
                    shape=(rows, *tail),
                    dtype=dt,
                    chunks=(max(1, min(st.hdf5_chunk, rows)), *tail),
                    maxshape=(None if rows == 0 else rows, *tail),
                    fletcher32=True,
                    **comp,
                )
            last, edge, pos = self.start - 1, self.blocks[0], 0
            for part, arrays in parts:
                if part.blocks[0] != edge or pos + part.rows > rows:
                    raise RuntimeError(
                        f"internal error: part {part.blocks} does not continue the file at block {edge}"
                    )
                edge, pos = part.blocks[1], pos + part.rows
                if arrays is None:
                    try:
                        arrays = _load_part(part, self.specs)
                    except (OSError, ValueError, KeyError, zipfile.BadZipFile) as exc:
                        part.path.unlink(missing_ok=True)
                        raise RuntimeError(
                            f"{part.path} was corrupt ({exc}) and has been removed; run the same "
                            "command again to regenerate it"
                        ) from None
                idx = arrays["sample_index"]
                if idx.size and (idx[0] <= last or np.any(np.diff(idx) <= 0)):
                    raise RuntimeError(f"internal error: {part.path.name} breaks the sample order")
                last = int(idx[-1]) if idx.size else last
                for name in self.specs:
                    writer.append(name, arrays[name])
                summary.add(arrays)
                written.append(part)
            requested = sum(p.requested for p in written)
            if edge != self.blocks[1] or requested != self.stop - self.start or pos != rows:
                raise RuntimeError(
                    f"internal error: parts {[p.blocks for p in written]} do not tile blocks {self.blocks}"
                )
            writer.close()
            f.attrs.update(self.attrs(rows, requested, sum(p.excluded for p in written)))
        return written


def file_summary(path: Path, strategies: tuple[str, ...]) -> Summary:
    """Convergence and class counts of a dataset file (or a merged file of virtual datasets)."""
    fields = [
        "converged",
        "stable",
        *(f"labels/{s}" for s in strategies),
        *(f"ambiguous/{s}" for s in strategies),
    ]
    stored = set(read_attrs(path)["fields"])
    fields += [f"certified/{s}" for s in strategies if f"certified/{s}" in stored]  # as generate prints
    ds = MorphDataset(path, fields=fields)
    summary = Summary(strategies)
    step = 1 << 20
    for s in range(0, len(ds), step):
        summary.add(ds.read(np.arange(s, min(s + step, len(ds)))))
    ds.close()
    return summary


def _already_complete(job: _Job, echo: Callable[[str], None]) -> dict[str, Any]:
    summary = file_summary(job.target, job.config.labeller.strategies)
    attrs = read_attrs(job.target)
    size = job.target.stat().st_size / max(attrs["n_samples"], 1)
    echo(f"{job.target}: already complete ({attrs['n_samples']} samples, same config); nothing to do")
    echo(summary.text(excluded_unconverged=attrs["excluded_unconverged"], bytes_per_sample=size))
    return summary.report(
        path=str(job.target),
        already_complete=True,
        bytes_per_sample=size,
        excluded_unconverged=attrs["excluded_unconverged"],
    )


def shard_progress(config: GenerateConfig) -> tuple[int, int]:
    """Parts (chunks) of ``config``'s shard that are complete, and how many it has: ``(n, n)`` once its file
    is published, ``(k, n)`` from its work directory while it is unfinished (reads file names only)."""
    job = _Job(config, lambda _line: None)
    total = len(job.todo([]))
    if job.target.is_file():
        return total, total
    parts = []
    if job.workdir.is_dir():
        for p in job.workdir.iterdir():
            m = _PART_RE.match(p.name)
            if m:
                parts.append(_Part((int(m.group(1)), int(m.group(2))), p, 0, 0, 0))
    return total - len(job.todo(parts)), total


def generate(config: GenerateConfig, echo: Callable[[str], None] = print) -> dict[str, Any]:
    """Run (or resume, or confirm) one generation job; returns its summary.

    Raises:
        DatasetExistsError: ``out`` or its work directory belongs to something else (see the module doc).
        ValueError: an invalid config.
    """
    t0 = time.perf_counter()
    threads = config.threads if config.threads is not None else allocated_cpus()  # Slurm: cpus_per_task
    if threads is not None:
        torch.set_num_threads(threads)
    job = _Job(config, echo)
    strategies = config.labeller.strategies
    job.target.parent.mkdir(parents=True, exist_ok=True)
    if job.existing_target():
        if job.workdir.exists():
            shutil.rmtree(job.workdir, ignore_errors=True)
        return _already_complete(job, echo)
    job.workdir.mkdir(exist_ok=True)
    with _locked(job.workdir):
        try:
            published = job.existing_target()  # another process may have published it since the check
        except DatasetExistsError:
            if not (job.workdir / "manifest.json").exists():  # the work directory is only this run's
                shutil.rmtree(job.workdir, ignore_errors=True)
            raise
        if published:
            shutil.rmtree(job.workdir, ignore_errors=True)
            return _already_complete(job, echo)
        job.prepare_workdir()
        parts = job.scan_parts()
        done = sum(p.requested for p in parts)
        if done:
            total = job.stop - job.start
            echo(f"resuming {job.target}: {done} of {total} samples already done ({len(parts)} parts)")
        if config.chunk_size % config.block_size:
            per = -(-config.chunk_size // config.block_size)
            log.info(
                "chunk_size=%d rounded up to %d (%d solve blocks of %d)",
                config.chunk_size,
                per * config.block_size,
                per,
                config.block_size,
            )
        workers = torch.get_num_threads()
        t_pass = time.perf_counter()
        summary = Summary(strategies)
        with contextlib.closing(job.parts_in_order(parts, done, workers)) as stream:
            items: Iterable[tuple[_Part, dict[str, np.ndarray] | None]] = stream
            rows = job.stop - job.start
            if config.filter.exclude_unconverged:  # the rows are known once every part is
                items = [(p, None) for p, _ in stream]
                rows = sum(p.rows for p, _ in items)
            parts = job.assemble(items, rows, summary, workers)
        computed, compute_time = job.stop - job.start - done, time.perf_counter() - t_pass
        shutil.rmtree(job.workdir, ignore_errors=True)
    wall = time.perf_counter() - t0
    rows = summary.rows
    size = job.target.stat().st_size / max(rows, 1)
    excluded = sum(p.excluded for p in parts)
    extra = {
        "excluded_unconverged": excluded,
        "samples_per_s": computed / compute_time if computed and compute_time > 0 else None,
        "bytes_per_sample": size,
    }
    echo(
        f"wrote {job.target} ({rows} samples, global range [{job.start}, {job.stop}), "
        f"{job.target.stat().st_size / 2**20:.1f} MiB) in {wall:.1f} s"
    )
    echo(summary.text(**extra))
    return summary.report(
        path=str(job.target), computed=computed, wall_s=wall, already_complete=False, **extra
    )
