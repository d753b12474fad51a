"""Result files of named arrays (``morphnet-trace``, ``morphnet-measure``): one dataset per key, ``/`` nesting
groups, and root attributes, as HDF5 or npz (by suffix)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["save_arrays"]


def save_arrays(target: Path, data: dict[str, np.ndarray], attrs: dict[str, Any]) -> Path:
    """Write ``data`` (one dataset per key, ``/`` nests groups) and ``attrs`` to HDF5 or npz (by suffix),
    through a temporary name. In an npz the attributes are the JSON text ``__attrs__`` (bytes); in HDF5
    strings and numbers are stored as they are, anything else as JSON text."""
    tmp = target.with_name(f".{target.name}.tmp")
    if target.suffix == ".npz":
        payload: dict[str, Any] = {
            "__attrs__": np.frombuffer(json.dumps(attrs).encode(), dtype=np.uint8),
            **data,
        }
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, **payload)
    else:
        import h5py

        with h5py.File(tmp, "w") as f:
            for k, v in data.items():
                f.create_dataset(k, data=v, compression="gzip" if v.size > 1024 else None)
            for k, v in attrs.items():
                f.attrs[k] = v if isinstance(v, (str, int, float)) else json.dumps(v)
    tmp.replace(target)
    return target
