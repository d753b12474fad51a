"""Tables of numbers read from files by meaning: CSV columns by header name, ``.npy`` arrays by their
documented layout, HDF5 datasets by name. The one reader of every command that reads rows (measured points,
actuation paths, actuations to predict).

* **CSV**: the first non-blank line is a header naming the columns; columns are found by name, in any
  order, and others are ignored. A UTF-8 byte-order mark is dropped and names are stripped; a name given
  twice is refused. A file without a header needs the explicit column order (``order``: the name of each
  column, first to last). LF and CRLF line ends are read alike; blank lines are skipped.
* **.npy**: a numeric array whose last axis holds the columns in the documented order, or a structured
  array with a field per column.
* Every value must be finite and at most :data:`LIMIT` in magnitude ("out of range": no SI quantity
  morphnet reads comes near it, and a float32 model would overflow beyond it).

Every refusal is a ``ValueError`` of one line naming the option, the file, the line and the column.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "LIMIT",
    "Table",
    "check_values",
    "read_actuations",
    "read_csv",
    "read_h5",
    "read_npy",
    "split_groups",
]

LIMIT = 1e30
"""Largest magnitude of a value read from a table (anything larger is "out of range")."""


@dataclass(frozen=True)
class Table:
    """Rows read from a CSV file.

    Attributes:
        path: the file.
        values: ``(n, C)`` float64, the requested columns in the requested order.
        columns: their names.
        group: ``(n,)`` the group column's values (e.g. the curve or path of each row), or None.
        lines: ``(n,)`` the 1-based line of every row in the file.
    """

    path: Path
    values: np.ndarray
    columns: tuple[str, ...]
    group: np.ndarray | None
    lines: np.ndarray


def _existing(path: str | Path, where: str) -> Path:
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"{where}: {p} does not exist")
    return p


def _text_lines(p: Path, where: str) -> list[str]:
    try:
        text = p.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ValueError(f"{where}: {p}: not a UTF-8 text file ({exc.reason} at byte {exc.start})") from None
    return text.splitlines()


def _is_number(cell: str) -> bool:
    try:
        float(cell)
    except ValueError:
        return False
    return True


def read_csv(
    path: str | Path,
    columns: Sequence[str],
    *,
    where: str,
    group: str | None = None,
    order: Sequence[str] | None = None,
    order_key: str = "columns",
    what: str = "column",
    row: str | None = None,
    limit: float = LIMIT,
) -> Table:
    """The columns ``columns`` (and the optional ``group`` column) of a CSV file, by header name.

    Args:
        path: the file.
        columns: required column names, in the order of the returned values.
        where: the option that named the file (the prefix of every message).
        group: an optional column of group ids (``curve``, ``path``): absent is allowed.
        order: the names of the file's columns, first to last, for a file without a header line.
        order_key: the option that gives ``order`` (named in the hint for a file without a header).
        what: the noun of a column in messages (``actuation`` → "actuation B_x is not finite").
        row: the noun of a row in messages (``sample`` → "(sample 3)"), or None.
        limit: largest allowed magnitude.

    Raises:
        ValueError: a missing or empty file, no header line (and no ``order``), a repeated or missing
            column name, a cell that is not a number, a non-finite or out-of-range value.
    """
    if order is not None and (isinstance(order, str) or not all(isinstance(c, str) for c in order)):
        raise ValueError(f"{order_key}: expected a list of column names, got {order!r}")
    p = _existing(path, where)
    lines = _text_lines(p, where)
    first = next((i for i, line in enumerate(lines) if line.strip()), None)
    need = list(columns)
    if first is None:
        raise ValueError(f"{where}: {p}: empty file (expected a header line naming {', '.join(need)})")
    head = [c.strip() for c in next(csv.reader([lines[first]]))]
    if order is not None:
        if not all(_is_number(c) for c in head):
            raise ValueError(
                f"{where}: {p}: line {first + 1} is a header ({', '.join(head)}); {order_key}= is the "
                "column order of a file without one: drop it to read the columns by name"
            )
        header, start = [str(c).strip() for c in order], first
    else:
        if all(_is_number(c) for c in head):
            raise ValueError(
                f"{where}: {p}: line {first + 1} is not a header naming the columns ({', '.join(need)}); "
                f"add one, or give the column order with {order_key}=[…]"
            )
        header, start = head, first + 1
    seen: dict[str, int] = {}
    for k, name in enumerate(header):
        if name and name in seen:
            raise ValueError(
                f"{where}: {p}: column {name!r} appears twice in the header (columns {seen[name] + 1} "
                f"and {k + 1})"
            )
        seen.setdefault(name, k)
    missing = [n for n in need if n not in seen]
    if missing:
        source = f"the CSV header {header}" if order is None else f"{order_key}={header}"
        raise ValueError(f"{where}: {p}: {source} lacks the {what} columns {missing}")
    wanted = need + ([group] if group is not None and group in seen else [])
    index = [seen[n] for n in wanted]
    rows: list[list[float]] = []
    at: list[int] = []
    reader = csv.reader(lines[start:])
    for offset, cells in enumerate(reader):
        line_no = start + offset + 1
        if not cells or all(not c.strip() for c in cells):
            continue
        try:
            rows.append([float(cells[i]) for i in index])
        except IndexError:
            raise ValueError(
                f"{where}: {p}, line {line_no}: {len(cells)} value(s), the header names {len(header)}"
            ) from None
        except ValueError:
            bad = next(k for k, i in enumerate(index) if not _is_number(cells[i]))
            raise ValueError(
                f"{where}: {p}, line {line_no}: {what} {wanted[bad]}: not a number "
                f"({cells[index[bad]].strip()!r})"
            ) from None
        at.append(line_no)
    if not rows:
        raise ValueError(f"{where}: {p}: no data rows after the header")
    data = np.asarray(rows, dtype=np.float64)
    line_arr = np.asarray(at, dtype=np.int64)
    check_values(data, wanted, where=f"{where}: {p}", what=what, lines=line_arr, row=row, limit=limit)
    values = data[:, : len(need)]
    groups = data[:, len(need)] if len(wanted) > len(need) else None
    return Table(p, values, tuple(need), groups, line_arr)


def read_npy(
    path: str | Path,
    columns: Sequence[str],
    *,
    where: str,
    ndims: Sequence[int],
    shape: str,
    what: str = "column",
    rows: Sequence[str] = ("row",),
    limit: float = LIMIT,
) -> np.ndarray:
    """A numeric ``.npy`` array whose last axis holds ``columns`` (or a structured array with those
    fields), float64.

    Args:
        path: the file.
        columns: the names of the last axis's entries, in order.
        where: the option that named the file.
        ndims: the allowed numbers of dimensions.
        shape: the expected shape in words, for the message (``"(T, 2) or (B, T, 2)"``).
        what: the noun of a column in messages.
        rows: the nouns of the leading axes in messages (``("path", "step")``).
        limit: largest allowed magnitude.

    Raises:
        ValueError: not a readable ``.npy``, not numbers, another shape, non-finite or out-of-range values.
    """
    p = _existing(path, where)
    names = list(columns)
    try:
        arr = np.load(p, allow_pickle=False)
    except (ValueError, OSError, EOFError) as exc:
        raise ValueError(f"{where}: {p}: not a readable .npy array ({' '.join(str(exc).split())})") from None
    if not isinstance(arr, np.ndarray):  # an .npz archive under an .npy name
        raise ValueError(f"{where}: {p}: not a .npy array")
    if arr.dtype.names:
        missing = [n for n in names if n not in arr.dtype.names]
        if missing:
            raise ValueError(f"{where}: {p}: structured array lacks fields {missing} (needs {names})")
        try:
            arr = np.stack([np.asarray(arr[n], dtype=np.float64) for n in names], axis=-1)
        except (TypeError, ValueError):
            raise ValueError(f"{where}: {p}: fields {names} are not all numbers") from None
    elif arr.dtype.kind not in "iuf":
        raise ValueError(
            f"{where}: {p}: holds {arr.dtype} values, not numbers: expected {shape} for {what} {names}"
        )
    arr = np.asarray(arr, dtype=np.float64)
    if arr.ndim not in tuple(ndims) or arr.shape[-1] != len(names):
        raise ValueError(f"{where}: {p}: expected {shape} for {what} {names}, got shape {arr.shape}")
    if arr.size == 0:
        raise ValueError(f"{where}: {p}: empty array of shape {arr.shape}")
    check_values(arr, names, where=f"{where}: {p}", what=what, rows=rows, limit=limit)
    return arr


def check_values(
    values: np.ndarray,
    columns: Sequence[str],
    *,
    where: str,
    what: str = "column",
    lines: np.ndarray | None = None,
    row: str | None = None,
    rows: Sequence[str] = ("row",),
    limit: float = LIMIT,
    valid: np.ndarray | None = None,
) -> None:
    """Refuse the first non-finite or out-of-range entry of ``values (…, C)`` (where ``valid (…)`` is True).

    The message names ``where``, the file line (``lines``: the line of each row of a 2-D table) or the
    index (``rows``: nouns of the leading axes), and the column.
    """
    v = np.asarray(values, dtype=np.float64)
    finite = np.isfinite(v)
    bad = ~finite | (np.abs(np.where(finite, v, 0.0)) > limit)
    if valid is not None:
        bad &= np.asarray(valid, dtype=bool)[..., None]
    if not bad.any():
        return
    idx = tuple(int(i) for i in np.argwhere(bad)[0])
    x, col = float(v[idx]), columns[idx[-1]]
    problem = "is not finite" if not np.isfinite(x) else f"= {x:.3g} is out of range (|value| > {limit:g})"
    if lines is not None:
        at = f", line {int(lines[idx[0]])}"
        tail = f" ({row} {idx[0]})" if row else ""
    else:
        at, lead = "", idx[:-1]
        nouns = list(rows)[-len(lead) :] if lead else []
        nouns = ["row"] * (len(lead) - len(nouns)) + nouns
        tail = " (" + ", ".join(f"{n} {i}" for n, i in zip(nouns, lead, strict=True)) + ")" if lead else ""
    raise ValueError(f"{where}{at}: {what} {col} {problem}{tail}")


def split_groups(table: Table) -> list[np.ndarray]:
    """The rows of ``table`` per group id, in the order of each group's first row (one group when the table
    has no group column)."""
    if table.group is None:
        return [table.values]
    ids, first = np.unique(table.group, return_index=True)
    ids = ids[np.argsort(first)]
    return [table.values[table.group == i] for i in ids]


def read_h5(
    path: str | Path, names: Sequence[str], *, where: str
) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """The datasets ``names`` that an HDF5 file holds (absent ones are left out) and its root attributes
    (JSON text decoded where it parses as a list or mapping)."""
    import h5py

    p = _existing(path, where)
    try:
        f = h5py.File(p, "r")
    except OSError as exc:
        raise ValueError(f"{where}: {p}: not a readable HDF5 file ({exc})") from None
    with f:
        data = {n: np.asarray(f[n]) for n in names if n in f and isinstance(f[n], h5py.Dataset)}
        attrs = {k: _attr(v) for k, v in f.attrs.items()}
    return data, attrs


def _attr(value: Any) -> Any:
    if isinstance(value, bytes):
        value = value.decode()
    if isinstance(value, str) and value[:1] in "[{":
        try:
            return json.loads(value)
        except ValueError:
            return value
    return value.item() if isinstance(value, np.generic) else value


def read_actuations(
    path: str | Path, names: Sequence[str], *, where: str = "input", order: Sequence[str] | None = None
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Actuations ``(n, n_u)`` float64 in the layout ``names`` from ``.npy`` (``(n, n_u)``, a single
    ``(n_u,)`` row, or a structured array), ``.csv`` (by header name, or by ``order``) or ``.h5`` (a
    morphnet dataset's ``actuation``).

    Returns:
        ``(u, stored)``: ``stored`` holds ``labels/<s>`` and ``converged`` of a morphnet dataset (else {}).
    """
    p = Path(path)
    names = list(names)
    suffix = p.suffix.lower()
    if not p.is_file():
        raise FileNotFoundError(f"{where} {p} does not exist")
    if suffix == ".npy":
        arr = read_npy(
            p, names, where=where, ndims=(1, 2), shape=f"an (n, {len(names)}) array", what="actuation",
            rows=("sample",),
        )  # fmt: skip
        return (arr[None] if arr.ndim == 1 else arr), {}
    if suffix == ".csv":
        table = read_csv(p, names, where=where, order=order, what="actuation", row="sample")
        return table.values, {}
    if suffix in (".h5", ".hdf5"):
        from morphnet.data.format import input_fields, input_names
        from morphnet.data.reader import read_arrays, read_attrs

        attrs = read_attrs(p)
        inputs = input_fields(attrs)
        columns = input_names(attrs["actuation_names"], inputs)
        if columns != names:
            raise ValueError(
                f"{where} {p}: dataset of scene {attrs['scene']!r} with inputs {', '.join(inputs)} "
                f"(columns {columns}), the checkpoint expects {names}"
            )
        fields = [*inputs, "converged", *(f"labels/{s}" for s in attrs["strategies"])]
        data = read_arrays(p, fields)
        u = np.concatenate([data.pop(f).astype(np.float64) for f in inputs], axis=1)
        check_values(u, names, where=f"{where}: {p}", what="actuation", rows=("sample",))
        return u, data
    raise ValueError(f"{where} {p}: unknown file type {suffix!r} (use .npy, .csv or .h5)")
