"""Merge the shards of a job into one HDF5 file of virtual datasets, after checking their manifest.

The shards of ``out`` are the files ``<stem>-shard-<i>-of-<n><suffix>`` next to it (written by
``morphnet-generate ... shard=i num_shards=n``). Before anything is written, every shard ``0 … n−1``
must exist and be a complete morphnet dataset (published files only: a shard still running has just its
``.parts`` directory), all with the same job (config hash without the shard index), the same layout, and
sample ranges that tile ``[0, n_samples)`` in shard order. A missing or incomplete shard is an error:
a virtual dataset would silently read fill values in its place. The merged file records the manifest
(``shards`` attribute: file, range, rows and config hash of every shard; paths relative to the merged
file) and :class:`morphnet.data.MorphDataset` re-checks it on every open. ``out`` must not be one of the
shards (refused before anything is written) and is published through :func:`morphnet.util.files.publish`
(temporary file, atomic rename, under the lock ``.<name>.lock`` next to it).
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import h5py

from morphnet.data.format import JSON_ATTRS
from morphnet.data.reader import read_attrs
from morphnet.datagen.config import config_diff
from morphnet.datagen.job import DatasetExistsError, file_summary, shard_path, stored_content, work_dir
from morphnet.util.files import locked, publish, same_file

__all__ = ["MergeError", "find_shards", "merge"]


class MergeError(RuntimeError):
    """The shards do not form one complete job."""


def find_shards(out: str | os.PathLike[str]) -> tuple[int, dict[int, Path]]:
    """``num_shards`` and the shard files present for ``out`` (``{index: path}``)."""
    p = Path(out)
    pattern = re.compile(rf"^{re.escape(p.stem)}-shard-(\d{{5}})-of-(\d{{5}}){re.escape(p.suffix)}$")
    found: dict[int, dict[int, Path]] = {}
    if p.parent.is_dir():
        for q in p.parent.iterdir():
            m = pattern.match(q.name)
            if m and q.is_file():
                found.setdefault(int(m.group(2)), {})[int(m.group(1))] = q
            elif q.name.endswith(".parts"):
                m = pattern.match(q.name[: -len(".parts")])
                if m:
                    found.setdefault(int(m.group(2)), {})
    if not found:
        raise MergeError(
            f"no shards of {p} found (expected files {p.stem}-shard-<i>-of-<n>{p.suffix} in {p.parent})"
        )
    if len(found) > 1:
        raise MergeError(
            f"shards of {p} from jobs with different num_shards: {sorted(found)}; remove the stale ones"
        )
    (n,) = found
    return n, found[n]


_SHARD_NAME = re.compile(r"^(?P<stem>.*)-shard-\d{5}-of-\d{5}(?P<suffix>\.[^.]*)?$")


def _missing_shards(paths: Sequence[Path], infos: Sequence[dict[str, Any]]) -> str | None:
    """The message for shards of one job of ``N`` shards given as fewer (or more) files than ``N``."""
    totals = {int(a["num_shards"]) for a in infos}
    if len(totals) != 1:
        return None
    (total,) = totals
    if total == len(paths):
        return None
    given = sorted({int(a["shard"]) for a in infos})
    missing = [i for i in range(total) if i not in given]
    if not missing:
        return None
    m = _SHARD_NAME.match(paths[0].name)
    names = [f"{m['stem']}-shard-{i:05d}-of-{total:05d}{m['suffix'] or ''}" for i in missing] if m else []
    files = f" ({', '.join(names)})" if names else ""
    return (
        f"the job has {total} shards but {len(paths)} were given: missing shard"
        f"{'s' if len(missing) > 1 else ''} {', '.join(map(str, missing))}{files}"
    )


def _job_diff(a: dict[str, Any], b: dict[str, Any]) -> str:
    """The settings in which two shards' jobs differ (the shard index aside)."""
    ca, cb = stored_content(a), stored_content(b)
    ca.pop("shard", None)
    cb.pop("shard", None)
    return config_diff(ca, cb)


def _plain_attrs(attrs: dict[str, Any]) -> dict[str, Any]:
    return {k: json.dumps(v) if k in JSON_ATTRS else v for k, v in attrs.items()}


def merge(
    out: str | os.PathLike[str],
    shards: Sequence[str | os.PathLike[str]] | None = None,
    overwrite: bool = False,
    echo: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Build ``out`` as a file of virtual datasets over the job's shards.

    Args:
        out: the merged file (also names the shards, see the module doc).
        shards: explicit shard files in shard order (default: found next to ``out``).
        overwrite: replace an existing ``out`` that is not this exact merge.

    Returns:
        The manifest: ``{"out", "n_samples", "num_shards", "shards": [...]}``.

    Raises:
        MergeError: a shard is missing, incomplete, of another job or out of order.
        DatasetExistsError: ``out`` exists and is something else (without ``overwrite``).
    """
    out = Path(out)
    if shards is None:
        n, present = find_shards(out)
        missing = [i for i in range(n) if i not in present]
        if missing:
            running = [i for i in missing if work_dir(shard_path(out, i, n)).exists()]
            note = (
                f" (still running or interrupted: {running}; re-run their command to finish them)"
                if running
                else ""
            )
            raise MergeError(f"{out}: {len(missing)} of {n} shards missing: {missing}{note}")
        paths = [present[i] for i in range(n)]
    else:
        paths = [Path(s) for s in shards]
        n = len(paths)
        if n == 0:
            raise MergeError("no shards given")
    if not out.parent.is_dir():
        raise MergeError(
            f"out: the directory {out.parent} does not exist (the merged file refers to its shards by paths "
            "relative to it; create the directory first)"
        )
    for i, path in enumerate(paths):
        if same_file(out, path):
            raise MergeError(
                f"out: {out} is shard {i} ({path}); merging into it would destroy its samples — choose "
                "another out"
            )
    infos = []
    for i, path in enumerate(paths):
        try:
            a = read_attrs(path)
        except ValueError as exc:
            raise MergeError(f"shard {i}: {exc}") from None
        if "shards" in a:
            raise MergeError(f"shard {i}: {path} is itself a merged file")
        infos.append(a)
    first = infos[0]
    incomplete = _missing_shards(paths, infos)
    if incomplete:
        raise MergeError(incomplete)
    total = 0
    for i, (path, a) in enumerate(zip(paths, infos, strict=True)):
        if a["num_shards"] != n or a["shard"] != i:
            raise MergeError(f"{path}: is shard {a['shard']} of {a['num_shards']}, expected shard {i} of {n}")
        if a["job_hash"] != first["job_hash"]:
            raise MergeError(
                f"{path}: generated with a different config than {paths[0]} ({_job_diff(first, a)})"
            )
        if a["fields"] != first["fields"]:
            raise MergeError(f"{path}: fields differ from {paths[0]}")
        if a["sample_offset"] != total:
            raise MergeError(
                f"{path}: covers samples from {a['sample_offset']}, expected {total} (not contiguous)"
            )
        total += a["n_requested"]
    if total != first["job_n_samples"]:
        raise MergeError(f"shards cover {total} of the job's {first['job_n_samples']} samples")
    manifest = [
        {
            "file": os.path.relpath(p, out.parent),
            "shard": a["shard"],
            "sample_offset": a["sample_offset"],
            "n_requested": a["n_requested"],
            "n_samples": a["n_samples"],
            "config_hash": a["config_hash"],
        }
        for p, a in zip(paths, infos, strict=True)
    ]
    rows = sum(a["n_samples"] for a in infos)
    with locked(out, what="out"):  # a second merge into out is refused, not interleaved
        if out.exists():
            try:
                old = read_attrs(out)
                same = old.get("shards") == manifest
            except ValueError:
                same = False
            if same and not overwrite:
                echo(f"{out}: already merged ({rows} samples, {n} shards)")
                return {
                    "out": str(out),
                    "n_samples": rows,
                    "num_shards": n,
                    "shards": manifest,
                    "already_merged": True,
                }
            if not overwrite:
                raise DatasetExistsError(
                    f"{out} exists and is not this merge of {n} shards; refusing to overwrite "
                    "it (pass overwrite=true to replace it)"
                )
        attrs = dict(first)
        attrs.update(
            n_samples=rows,
            n_requested=total,
            sample_offset=0,
            shard=-1,
            excluded_unconverged=sum(a["excluded_unconverged"] for a in infos),
            config_hash=first["job_hash"],
            shards=manifest,
            merged=True,
        )
        with (
            publish(out, overwrite=True, lock=False) as tmp,  # existing files checked above
            h5py.File(paths[0], "r") as f0,
            h5py.File(tmp, "w") as g,
        ):
            for name in first["fields"]:
                ds0 = f0[name]
                layout = h5py.VirtualLayout(shape=(rows, *ds0.shape[1:]), dtype=ds0.dtype)
                pos = 0
                for entry in manifest:
                    k = entry["n_samples"]
                    if k:
                        layout[pos : pos + k] = h5py.VirtualSource(
                            entry["file"], name, shape=(k, *ds0.shape[1:])
                        )
                    pos += k
                g.create_virtual_dataset(name, layout)
            g.attrs.update(_plain_attrs(attrs))
        merged = read_attrs(out)  # the reader's own manifest check
    summary = file_summary(out, tuple(merged["strategies"]))
    echo(f"merged {n} shards into {out}: {rows} samples (virtual datasets; keep the shard files next to it)")
    echo(summary.text(excluded_unconverged=merged["excluded_unconverged"]))
    return {
        "out": str(out),
        "n_samples": rows,
        "num_shards": n,
        "shards": manifest,
        "already_merged": False,
        "summary": summary.report(),
    }
