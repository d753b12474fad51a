"""Reading morphnet datasets (HDF5, plain or virtual over shards): validation, whole-array and batch reads.

The only h5py readers of the project. A file is validated before anything is read from it (format
attribute, version, required attributes and datasets, consistent lengths and shapes, and for a merged
file the manifest of its shards: a virtual dataset silently reads fill values where a source is missing,
so every source is checked to exist and to be the shard the manifest names).

:class:`MorphDataset` keeps only the path between uses: the HDF5 handle is opened lazily in each process
(re-opened when ``os.getpid()`` changes, dropped when pickled), so it works under fork and spawn
DataLoader workers; batches are read as whole sorted-index selections.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import torch
from torch.utils.data import Dataset, default_collate

from morphnet.data.format import DATASET_FORMAT, JSON_ATTRS, REQUIRED_ATTRS, SUPPORTED_VERSIONS, input_fields

__all__ = ["MorphDataset", "collate", "read_arrays", "read_attrs"]

_CACHE_BYTES = 8 * 2**20  # HDF5 chunk cache per dataset (a few compressed chunks of every field)
_SPAN_FACTOR = 4  # read a contiguous slab instead of a point selection when it spans ≤ 4× the rows


def _decode(name: str, value: Any) -> Any:
    if isinstance(value, bytes):
        value = value.decode()
    if name in JSON_ATTRS and isinstance(value, str):
        return json.loads(value)
    if isinstance(value, np.generic):
        return value.item()
    return value


def _open(path: str | os.PathLike[str]) -> h5py.File:
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"{p}: no such file")
    try:
        return h5py.File(p, "r", rdcc_nbytes=_CACHE_BYTES)
    except OSError as exc:
        raise ValueError(f"{p}: not a readable HDF5 file ({exc})") from None


def _validate(f: h5py.File, path: Path, check_sources: bool = True) -> dict[str, Any]:
    """Attributes of an open file after checking that it is a complete morphnet dataset."""
    fmt = _decode("format", f.attrs.get("format"))
    if fmt != DATASET_FORMAT:
        raise ValueError(
            f"{path}: not a morphnet dataset (format attribute {fmt!r}, expected {DATASET_FORMAT!r})"
        )
    version = _decode("format_version", f.attrs.get("format_version"))
    if version not in SUPPORTED_VERSIONS:
        raise ValueError(
            f"{path}: unsupported format_version {version!r} (this reader: {SUPPORTED_VERSIONS})"
        )
    missing = [a for a in REQUIRED_ATTRS if a not in f.attrs]
    if missing:
        raise ValueError(f"{path}: incomplete morphnet dataset, missing attributes {missing}")
    try:
        attrs = {k: _decode(k, v) for k, v in f.attrs.items()}
    except (ValueError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: corrupt attributes ({exc})") from None
    n = attrs["n_samples"]
    if not isinstance(n, int) or n < 0:
        raise ValueError(f"{path}: bad n_samples attribute {n!r}")
    tails = {
        "actuation": (len(attrs["actuation_names"]),),
        "theta": (attrs["n_joints"], attrs["dof"]),
        "positions": (attrs["n_joints"] + 2, 3),
    }
    inputs = input_fields(attrs)
    if not all(f == "actuation" or f.startswith("actuation_") for f in inputs):
        raise ValueError(f"{path}: bad inputs attribute {inputs!r} (actuation or actuation_<tag> fields)")
    tails |= {f: tails["actuation"] for f in inputs}
    required = [*inputs, "theta", *(f"labels/{s}" for s in attrs["strategies"])]
    for name in dict.fromkeys([*required, *attrs["fields"]]):
        if name not in attrs["fields"]:
            raise ValueError(f"{path}: dataset {name!r} is not listed in the file's fields")
        ds = f.get(name)
        if not isinstance(ds, h5py.Dataset):
            raise ValueError(f"{path}: missing dataset {name!r}")
        if ds.shape[:1] != (n,):
            raise ValueError(
                f"{path}: dataset {name!r} has {ds.shape[0] if ds.shape else 0} rows, "
                f"n_samples attribute says {n}"
            )
        if name in tails and ds.shape[1:] != tails[name]:
            raise ValueError(f"{path}: dataset {name!r} has shape {ds.shape}, expected (n, *{tails[name]})")
    if "shards" in attrs and check_sources:
        _check_shards(path, attrs)
    return attrs


def _check_shards(path: Path, attrs: Mapping[str, Any]) -> None:
    """A merged (virtual) file: every source shard exists and is the one its manifest names."""
    total = 0
    for entry in attrs["shards"]:
        src = path.parent / entry["file"]
        try:
            with _open(src) as g:
                a = _validate(g, src, check_sources=False)
        except ValueError as exc:
            raise ValueError(
                f"{path}: merged dataset with a missing or unreadable shard "
                f"{entry['file']!r} (a virtual dataset would read fill values): {exc}"
            ) from None
        for key in ("config_hash", "n_samples", "sample_offset"):
            if a[key] != entry[key]:
                raise ValueError(
                    f"{path}: shard {entry['file']!r} does not match the manifest "
                    f"({key} {a[key]!r} != {entry[key]!r}); re-run morphnet-merge"
                )
        total += a["n_samples"]
    if total != attrs["n_samples"]:
        raise ValueError(f"{path}: shards hold {total} samples, the merged file says {attrs['n_samples']}")


def read_attrs(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Validated root attributes of a morphnet dataset (JSON attributes decoded).

    Raises:
        ValueError: the file is missing, not HDF5, not a morphnet dataset, of another format version,
            inconsistent, or a merged file whose shards are missing or changed.
    """
    with _open(path) as f:
        return _validate(f, Path(path))


def _index_array(index: Any, n: int, where: str) -> np.ndarray:
    idx = np.asarray(index)
    if idx.dtype == bool:
        if idx.shape != (n,):
            raise ValueError(f"{where}: boolean index must have shape ({n},), got {idx.shape}")
        idx = np.flatnonzero(idx)
    if idx.ndim != 1 or (idx.size and not np.issubdtype(idx.dtype, np.integer)):
        raise ValueError(f"{where}: index must be a 1-D integer array")
    idx = idx.astype(np.int64)
    if idx.size and (idx.min() < -n or idx.max() >= n):
        raise IndexError(f"{where}: index out of range for {n} samples")
    return np.where(idx < 0, idx + n, idx)


def _read_rows(ds: h5py.Dataset, rows: np.ndarray | None) -> np.ndarray:
    """``ds[rows]`` (all rows for None); a checksum or decompression failure is a ValueError naming it."""
    try:
        return ds[()] if rows is None else _select(ds, rows)
    except OSError as exc:
        raise ValueError(f"{ds.file.filename}: corrupt data in {ds.name!r} ({exc})") from None


def _select(ds: h5py.Dataset, rows: np.ndarray) -> np.ndarray:
    """``ds[rows]`` for any 1-D int array: one sorted selection (or slab), reordered in memory."""
    if rows.size == 0:
        return np.empty((0, *ds.shape[1:]), dtype=ds.dtype)
    uniq, inverse = np.unique(rows, return_inverse=True)
    lo, hi = int(uniq[0]), int(uniq[-1]) + 1
    if hi - lo <= _SPAN_FACTOR * uniq.size:
        values = ds[lo:hi]
        values = values if hi - lo == uniq.size else values[uniq - lo]
    else:
        values = ds[uniq]
    if uniq.size == rows.size and np.array_equal(uniq, rows):
        return values
    return values[inverse.reshape(-1)]


def read_arrays(
    path: str | os.PathLike[str], fields: Sequence[str] | None = None, index: Any = None
) -> dict[str, np.ndarray]:
    """Whole arrays (or the rows ``index``) of a validated file as numpy arrays.

    Args:
        path: the file (plain or merged).
        fields: dataset names (``"actuation"``, ``"labels/initial"``, …); None = every field.
        index: optional 1-D integer or boolean row selection, in any order.
    """
    with _open(path) as f:
        attrs = _validate(f, Path(path))
        names = _check_fields(Path(path), attrs, fields)
        rows = None if index is None else _index_array(index, attrs["n_samples"], str(path))
        return {k: _read_rows(f[k], rows) for k in names}


def _check_fields(path: Path, attrs: Mapping[str, Any], fields: Iterable[str] | None) -> tuple[str, ...]:
    if fields is None:
        return tuple(attrs["fields"])
    if isinstance(fields, str):
        fields = (fields,)
    names = tuple(fields)
    unknown = [k for k in names if k not in attrs["fields"]]
    if unknown:
        raise ValueError(f"{path}: no field {unknown[0]!r}; available: {', '.join(attrs['fields'])}")
    return names


def collate(batch: Any) -> Any:
    """DataLoader ``collate_fn`` for :class:`MorphDataset`: a batch dict passes through, a list is stacked."""
    if isinstance(batch, Mapping):
        return dict(batch)
    return default_collate(batch)


class MorphDataset(Dataset):
    """A morphnet dataset as a map-style torch dataset of dicts of tensors.

    Args:
        path: HDF5 file (a generated file or a merged virtual one).
        fields: dataset names to return; default ``actuation`` and ``labels/<s>`` of every strategy.
        index: optional row subset (1-D int or boolean array); item ``i`` is row ``index[i]``.
        in_memory: read the selected fields whole on first use (once per process; inherited through
            fork, re-read after spawn) and serve batches from memory. Shuffled batches straight from a
            compressed file decompress one HDF5 chunk per sample (≈ 0.4 s per random batch of 1024 from
            10⁶ samples, 2 fields, vs ≈ 0.4 s to read both fields whole), so use it whenever the fields
            fit in memory.

    ``ds[i]`` gives one sample; ``ds[list_or_array]`` and ``ds.__getitems__(indices)`` read the whole
    batch with one sorted selection per field and return batched tensors (the DataLoader's batched
    fetch uses ``__getitems__``: pass ``collate_fn=morphnet.data.collate``, or use
    ``batch_size=None`` with a ``BatchSampler`` as the sampler). Returned dtypes are the file's
    (``bool``, ``int16``, ``uint8``, ``float32``, ``float64``). Only the path is kept between uses.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        fields: Sequence[str] | None = None,
        index: Any = None,
        in_memory: bool = False,
    ) -> None:
        self.path = Path(path)
        with _open(self.path) as f:
            self._attrs = _validate(f, self.path)
        if fields is None:
            fields = ("actuation", *(f"labels/{s}" for s in self._attrs["strategies"]))
        self.fields = _check_fields(self.path, self._attrs, fields)
        n = self._attrs["n_samples"]
        self.index = None if index is None else _index_array(index, n, str(self.path))
        self.in_memory = bool(in_memory)
        self._h5: h5py.File | None = None
        self._pid: int | None = None
        self._arrays: dict[str, np.ndarray] | None = None

    # ------------------------------------------------------------------ metadata
    @property
    def attrs(self) -> dict[str, Any]:
        """Root attributes: ``actuation_names``, ``class_names``, ``strategies``, ``scene``, ``n_samples``,
        ``n_joints``, ``dof``, ``config`` (YAML), ``seed``, ``fields``, …"""
        return dict(self._attrs)

    def __len__(self) -> int:
        return int(self._attrs["n_samples"] if self.index is None else self.index.size)

    def __repr__(self) -> str:
        return f"MorphDataset({str(self.path)!r}, n={len(self)}, fields={list(self.fields)})"

    # ------------------------------------------------------------------ handles
    def _file(self) -> h5py.File:
        pid = os.getpid()
        if self._h5 is None or self._pid != pid:
            # A handle inherited through fork is dropped, not used (nor closed: it belongs to the parent).
            f = _open(self.path)
            try:
                attrs = _validate(f, self.path)
            except ValueError:
                f.close()
                raise
            if (
                attrs["config_hash"] != self._attrs["config_hash"]
                or attrs["n_samples"] != self._attrs["n_samples"]
            ):
                f.close()
                raise ValueError(f"{self.path}: the file changed since the dataset was created")
            self._h5, self._pid = f, pid
        return self._h5

    def close(self) -> None:
        """Close this process's handle (it is reopened on the next read)."""
        if self._h5 is not None and self._pid == os.getpid():
            self._h5.close()
        self._h5 = self._pid = None

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_h5"] = state["_pid"] = state["_arrays"] = None  # arrays are re-read, not pickled
        return state

    # ------------------------------------------------------------------ reads
    def _rows(self, positions: np.ndarray) -> np.ndarray:
        rows = _index_array(positions, len(self), str(self.path))
        return rows if self.index is None else self.index[rows]

    def read(self, positions: Any) -> dict[str, np.ndarray]:
        """Numpy arrays of the items ``positions`` (any order, duplicates allowed)."""
        rows = self._rows(np.asarray(positions))
        if self.in_memory:
            if self._arrays is None:
                f = self._file()
                self._arrays = {k: _read_rows(f[k], None) for k in self.fields}
                self.close()
            return {k: v[rows] for k, v in self._arrays.items()}
        f = self._file()
        return {k: _read_rows(f[k], rows) for k in self.fields}

    def __getitem__(self, item: Any) -> dict[str, torch.Tensor]:
        if isinstance(item, (int, np.integer)):
            out = self.read(np.array([item]))
            return {
                k: torch.from_numpy(v[0]) if v.ndim > 1 else torch.as_tensor(v[0]) for k, v in out.items()
            }
        if isinstance(item, slice):
            item = np.arange(len(self))[item]
        return {k: torch.from_numpy(v) for k, v in self.read(item).items()}

    def __getitems__(self, indices: Sequence[int]) -> dict[str, torch.Tensor]:
        return {k: torch.from_numpy(v) for k, v in self.read(np.asarray(indices, dtype=np.int64)).items()}
