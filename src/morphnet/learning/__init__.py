"""Learned surrogates: network (:mod:`.net`), checkpoint format (:mod:`.checkpoint`), metrics and plots,
and — imported lazily, since they need pytorch_lightning — the LightningModule and LightningDataModule.

``morphnet.learning.net`` and ``morphnet.learning.checkpoint`` use torch alone; :class:`morphnet.Surrogate`
loads and predicts without importing Lightning.
"""

from __future__ import annotations

from typing import Any

from morphnet.learning.checkpoint import (
    CHECKPOINT_FORMAT,
    FORMAT_VERSION,
    CheckpointError,
    read_checkpoint,
    write_checkpoint,
)
from morphnet.learning.net import ActuationEncoder, MorphNet, make_spec

__all__ = [
    "CHECKPOINT_FORMAT",
    "FORMAT_VERSION",
    "ActuationEncoder",
    "CheckpointError",
    "DataConfig",
    "MorphDataModule",
    "MorphModule",
    "MorphNet",
    "make_spec",
    "read_checkpoint",
    "write_checkpoint",
]

_LAZY = {
    "MorphModule": "morphnet.learning.module",
    "MorphDataModule": "morphnet.learning.datamodule",
    "DataConfig": "morphnet.learning.datamodule",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'morphnet.learning' has no attribute {name!r}")
