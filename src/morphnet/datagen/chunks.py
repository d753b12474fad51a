"""The final file's chunks filtered in threads and written raw: the HDF5 filter pipeline of a dataset
created with ``compression="gzip"``, ``shuffle=True`` and ``fletcher32=True`` (byte shuffle, deflate at
the dataset's level, Fletcher-32 checksum appended) computed here, chunk by chunk, in a thread pool
(``zlib`` releases the GIL), and each chunk stored with ``write_direct_chunk``. HDF5 filters a chunk in the
writing thread, holding h5py's lock: compressing the file was a serial tail of every job.

The chunks are those HDF5 writes, byte for byte (the tests compare them with h5py's): the same rows per
chunk, the last one padded with the fill value 0, the same zlib stream (``compress2`` at the level: what
:func:`zlib.compress` calls), the checksum of ``H5_checksum_fletcher32``. A dataset with other filters is
written through h5py.
"""

from __future__ import annotations

import collections
import zlib
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

import h5py
import numpy as np

from morphnet.util.jit import jit

__all__ = ["ChunkWriter", "fletcher32"]


@jit
def _fletcher32(data):
    """``H5_checksum_fletcher32`` of the bytes ``data`` (uint8): the 16-bit big-endian words summed in runs
    of 360 with the end-around carry folded after each run (uint32 arithmetic, as in C)."""
    m32, m16, s16 = np.uint64(0xFFFFFFFF), np.uint64(0xFFFF), np.uint64(16)
    sum1 = np.uint64(0)
    sum2 = np.uint64(0)
    words = data.shape[0] // 2
    i = 0
    while words > 0:
        run = min(words, 360)
        words -= run
        for _ in range(run):
            sum1 = (sum1 + ((np.uint64(data[i]) << np.uint64(8)) | np.uint64(data[i + 1]))) & m32
            sum2 = (sum2 + sum1) & m32
            i += 2
        sum1 = (sum1 & m16) + (sum1 >> s16)
        sum2 = (sum2 & m16) + (sum2 >> s16)
    if data.shape[0] % 2:
        sum1 = (sum1 + (np.uint64(data[i]) << np.uint64(8))) & m32
        sum2 = (sum2 + sum1) & m32
        sum1 = (sum1 & m16) + (sum1 >> s16)
        sum2 = (sum2 & m16) + (sum2 >> s16)
    sum1 = (sum1 & m16) + (sum1 >> s16)
    sum2 = (sum2 & m16) + (sum2 >> s16)
    return (sum2 << s16) | sum1


def fletcher32(data: bytes) -> int:
    """HDF5's Fletcher-32 checksum of ``data``."""
    return int(_fletcher32(np.frombuffer(data, dtype=np.uint8)))


def _filtered(chunk: np.ndarray, level: int) -> bytes:
    """One chunk ``(rows, ...)`` through shuffle, deflate at ``level`` and Fletcher-32."""
    raw = np.ascontiguousarray(chunk).view(np.uint8).reshape(-1)
    size = chunk.dtype.itemsize
    if size > 1:  # byte shuffle: every element's first bytes, then their second bytes, …
        raw = np.ascontiguousarray(raw.reshape(-1, size).T).reshape(-1)
    packed = zlib.compress(raw.data, level)
    return packed + np.uint32(fletcher32(packed)).astype("<u4").tobytes()


def _direct_level(d: h5py.Dataset) -> int | None:
    """The deflate level where ``d`` has exactly the filters :func:`_filtered` computes, else None."""
    plain = d.dtype.kind in "biuf" and d.dtype.fields is None and d.chunks is not None
    if plain and d.compression == "gzip" and d.shuffle and d.fletcher32 and d.scaleoffset is None:
        return int(d.compression_opts)
    return None


class ChunkWriter:
    """Rows appended to the datasets of an open file, in order, from row 0: full chunks filtered in
    ``workers`` threads (at most ``4 × workers`` waiting) and written raw in row order; :meth:`close` writes
    each dataset's last, partial chunk and waits for the rest (a context manager: leaving it stops the
    threads)."""

    def __init__(self, f: h5py.File, workers: int) -> None:
        self.f = f
        self.pool = ThreadPoolExecutor(max(1, workers), thread_name_prefix="morphnet-deflate")
        self.limit = 4 * max(1, workers)
        self.pending: collections.deque[tuple[h5py.Dataset, tuple[int, ...], Future[bytes]]] = (
            collections.deque()
        )
        self.rows: dict[str, int] = {}  # rows written or queued per dataset
        self.carry: dict[str, np.ndarray] = {}  # rows short of a whole chunk

    def append(self, name: str, rows: np.ndarray) -> None:
        d = self.f[name]
        start = self.rows.get(name, 0)
        self.rows[name] = start + len(rows)
        level = _direct_level(d)
        if level is None:
            d[start : start + len(rows)] = rows
            return
        step = d.chunks[0]
        carry = self.carry.pop(name, None)
        if carry is not None:
            rows = np.concatenate([carry, rows])
            start -= len(carry)
        whole = len(rows) // step * step
        for r in range(0, whole, step):
            self._queue(d, start + r, rows[r : r + step], level)
        if whole < len(rows):
            self.carry[name] = rows[whole:].copy()

    def _queue(self, d: h5py.Dataset, row: int, chunk: np.ndarray, level: int) -> None:
        self.pending.append((d, (row,) + (0,) * (d.ndim - 1), self.pool.submit(_filtered, chunk, level)))
        while len(self.pending) > self.limit:
            self._write_one()

    def _write_one(self) -> None:
        d, offset, done = self.pending.popleft()
        d.id.write_direct_chunk(offset, done.result())

    def close(self) -> None:
        """Pad and write the partial chunks, wait for every chunk, stop the threads."""
        try:
            for name, rows in self.carry.items():
                d = self.f[name]
                level = _direct_level(d)
                assert level is not None
                full = np.zeros((d.chunks[0], *rows.shape[1:]), dtype=rows.dtype)  # HDF5's fill value
                full[: len(rows)] = rows
                self._queue(d, self.rows[name] - len(rows), full, level)
            self.carry.clear()
            while self.pending:
                self._write_one()
        finally:
            self.pool.shutdown(wait=True, cancel_futures=True)

    def __enter__(self) -> ChunkWriter:
        return self

    def __exit__(self, *exc: Any) -> None:
        """Stop the threads (what :meth:`close` did not write is lost: the file is being discarded)."""
        self.pool.shutdown(wait=True, cancel_futures=True)
