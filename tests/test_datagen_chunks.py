"""morphnet.datagen.chunks: the chunks filtered in threads are HDF5's own, byte for byte (h5py writing the
same rows is the reference), for every stored dtype, rows appended across chunk boundaries, a partial
last chunk and a dataset of other filters."""

from __future__ import annotations

import itertools
from pathlib import Path

import h5py
import numpy as np

from morphnet.datagen.chunks import ChunkWriter

ROWS, CHUNK = 1000, 96


def _arrays() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(0)
    return {
        "f32": rng.standard_normal((ROWS, 5, 3)).astype(np.float32),
        "f64": np.cumsum(rng.standard_normal(ROWS)),
        "i16": rng.integers(-1, 4, ROWS).astype(np.int16),
        "i64": np.arange(ROWS, dtype=np.int64) * 3,
        "u8": rng.integers(0, 5, ROWS).astype(np.uint8),
        "flag": rng.random(ROWS) > 0.3,
    }


def _create(f: h5py.File, arrays: dict[str, np.ndarray]) -> None:
    for name, a in arrays.items():
        comp = {"compression": "lzf"} if name == "u8" else {"compression": "gzip", "compression_opts": 4}
        comp.update(chunks=(CHUNK, *a.shape[1:]), shuffle=True, fletcher32=True)
        f.create_dataset(name, shape=a.shape, dtype=a.dtype, **comp)


def test_threaded_chunks_equal_hdf5s(tmp_path: Path) -> None:
    arrays = _arrays()
    ref, out = tmp_path / "ref.h5", tmp_path / "out.h5"
    with h5py.File(ref, "w") as f:
        _create(f, arrays)
        for name, a in arrays.items():
            f[name][:] = a
    cuts = [0, 1, 95, 96, 300, 577, 800, ROWS]  # pieces shorter, longer and across chunks
    with h5py.File(out, "w") as f, ChunkWriter(f, workers=2) as writer:
        _create(f, arrays)
        for a0, a1 in itertools.pairwise(cuts):
            for name, a in arrays.items():
                writer.append(name, a[a0:a1])
        writer.close()
    with h5py.File(ref) as r, h5py.File(out) as o:
        for name, a in arrays.items():
            assert np.array_equal(o[name][()], a), name  # read back: HDF5 checks every chunk's checksum
            n = r[name].id.get_num_chunks()
            assert n == o[name].id.get_num_chunks() == -(-ROWS // CHUNK)
            for i in range(n):
                offset = r[name].id.get_chunk_info(i).chunk_offset
                assert r[name].id.read_direct_chunk(offset) == o[name].id.read_direct_chunk(offset), (name, i)
