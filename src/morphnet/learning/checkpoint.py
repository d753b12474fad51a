"""The surrogate checkpoint format, loaded without unpickling arbitrary objects.

A morphnet surrogate file is ``torch.save`` of a plain dict::

    {"format": "morphnet-surrogate", "format_version": 1,
     "metadata": "<JSON text>", "state_dict": {name: tensor}, "tensors": {name: tensor}}

and is read with ``torch.load(..., weights_only=True)``, which only rebuilds tensors and plain containers
(a file holding any other pickled object is refused before anything runs). The JSON metadata is
self-describing: the network ``spec`` (see :func:`morphnet.learning.net.make_spec`), the scene's name,
config and actuation names, strategies and class names, normalisation statistics and the training
summary. ``tensors`` (optional; absent in files written before it) holds other plain tensors, e.g. the
conformal calibration (:mod:`morphnet.learning.calibration`).

Lightning's own ``.ckpt`` files written by :class:`morphnet.learning.module.MorphModule` hold the same
metadata as plain hyperparameters and load the same way.
"""

from __future__ import annotations

import json
import pickle
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from morphnet.util.files import publish

__all__ = [
    "CHECKPOINT_FORMAT",
    "FORMAT_VERSION",
    "CheckpointError",
    "check_metadata",
    "read_checkpoint",
    "read_checkpoint_tensors",
    "write_checkpoint",
]

CHECKPOINT_FORMAT = "morphnet-surrogate"
FORMAT_VERSION = 1
REQUIRED_KEYS = ("spec", "scene", "actuation_names", "strategies", "class_names")


class CheckpointError(ValueError):
    """A file that is not a loadable morphnet surrogate checkpoint."""


def _jsonable(obj: Any, where: str = "metadata") -> None:
    """Raises TypeError if ``obj`` is not made of JSON types only (no tuples-as-keys, tensors, …)."""
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return
    if isinstance(obj, (list, tuple)):
        for i, x in enumerate(obj):
            _jsonable(x, f"{where}[{i}]")
        return
    if isinstance(obj, Mapping):
        for k, v in obj.items():
            if not isinstance(k, str):
                raise TypeError(f"{where}: key {k!r} is not a string")
            _jsonable(v, f"{where}.{k}")
        return
    raise TypeError(f"{where} holds a {type(obj).__name__}; checkpoint metadata must be plain JSON types")


def check_metadata(meta: Mapping[str, Any], source: str = "checkpoint") -> dict[str, Any]:
    """Validates surrogate metadata (required keys, plain types) and returns it as a dict."""
    if not isinstance(meta, Mapping):
        raise CheckpointError(f"{source}: metadata is a {type(meta).__name__}, not a mapping")
    missing = [k for k in REQUIRED_KEYS if k not in meta]
    if missing:
        raise CheckpointError(f"{source}: metadata lacks {', '.join(missing)}")
    try:
        _jsonable(meta)
    except TypeError as exc:
        raise CheckpointError(f"{source}: {exc}") from None
    return dict(meta)


def write_checkpoint(
    path: str | Path,
    state_dict: Mapping[str, Tensor],
    metadata: Mapping[str, Any],
    tensors: Mapping[str, Tensor] | None = None,
) -> Path:
    """Writes a surrogate file atomically (:func:`morphnet.util.files.publish`: temporary name in the same
    folder, fsync, rename, under the lock next to it); ``tensors``: other plain tensors stored beside the
    weights."""
    path = Path(path)
    meta = check_metadata(metadata, str(path))
    payload = {
        "format": CHECKPOINT_FORMAT,
        "format_version": FORMAT_VERSION,
        "metadata": json.dumps(meta, sort_keys=True),
        "state_dict": {k: v.detach().cpu().contiguous() for k, v in state_dict.items()},
    }
    if tensors:
        payload["tensors"] = {k: v.detach().cpu().contiguous() for k, v in tensors.items()}
    with publish(path, overwrite=True) as tmp:
        torch.save(payload, tmp)
    return path


def _safe_load(path: Path) -> Any:
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {path} does not exist")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        text = str(exc)
        detail = text.split("WeightsUnpickler error:", 1)[1] if "WeightsUnpickler error:" in text else ""
        detail = " ".join(detail.split("Check the documentation", 1)[0].split())
        if "Unsupported global" in detail or "Unsupported class" in detail:
            raise CheckpointError(
                f"{path}: refusing to load: the file holds pickled Python objects other than tensors and "
                f"plain containers, which weights_only loading does not execute ({detail[:300]})"
            ) from None
        raise CheckpointError(
            f"{path}: not a readable torch checkpoint (corrupt or another format: "
            f"{detail or text.splitlines()[0]}"[:300]
            + ")"
        ) from None
    except (RuntimeError, EOFError, zipfile.BadZipFile, OSError, ValueError, KeyError) as exc:
        raise CheckpointError(
            f"{path}: not a readable torch checkpoint ({type(exc).__name__}: {exc})"
        ) from None


def read_checkpoint(path: str | Path) -> tuple[dict[str, Tensor], dict[str, Any]]:
    """Reads a surrogate file or a Lightning checkpoint of :class:`MorphModule` without unpickling code.

    Returns:
        ``(state_dict of the MorphNet, metadata)``.

    Raises:
        CheckpointError: pickled objects, an unreadable file, or a foreign checkpoint.
        FileNotFoundError: no such file.
    """
    state, meta, _ = read_checkpoint_tensors(path)
    return state, meta


def read_checkpoint_tensors(path: str | Path) -> tuple[dict[str, Tensor], dict[str, Any], dict[str, Tensor]]:
    """:func:`read_checkpoint` and the file's other plain tensors (``{}`` when it has none)."""
    path = Path(path)
    obj = _safe_load(path)
    extra: Any = {}
    if not isinstance(obj, dict):
        raise CheckpointError(f"{path}: not a morphnet surrogate (holds a {type(obj).__name__})")
    if obj.get("format") == CHECKPOINT_FORMAT:
        version = obj.get("format_version")
        if not isinstance(version, int) or version > FORMAT_VERSION:
            raise CheckpointError(
                f"{path}: surrogate format_version {version!r} is newer than this morphnet reads "
                f"({FORMAT_VERSION})"
            )
        try:
            meta = json.loads(obj["metadata"])
        except (KeyError, TypeError, json.JSONDecodeError) as exc:
            raise CheckpointError(f"{path}: corrupt surrogate metadata ({exc})") from None
        state = obj.get("state_dict")
        extra = obj.get("tensors", {})
    elif isinstance(obj.get("hyper_parameters"), dict) and "morphnet" in obj["hyper_parameters"]:
        meta = obj["hyper_parameters"]["morphnet"]
        full = obj.get("state_dict")
        state = (
            {k[len("net.") :]: v for k, v in full.items() if k.startswith("net.")}
            if isinstance(full, dict)
            else None
        )
    else:
        keys = ", ".join(sorted(map(str, obj))[:8])
        raise CheckpointError(
            f"{path}: foreign checkpoint, not a morphnet surrogate (no format={CHECKPOINT_FORMAT!r} and no "
            f"morphnet hyperparameters; top-level keys: {keys})"
        )
    if not isinstance(state, dict) or not state or not all(isinstance(v, Tensor) for v in state.values()):
        raise CheckpointError(f"{path}: the checkpoint holds no network weights")
    if not isinstance(extra, dict) or not all(isinstance(v, Tensor) for v in extra.values()):
        raise CheckpointError(f"{path}: the checkpoint's tensors entry is not a mapping of tensors")
    return state, check_metadata(meta, str(path)), extra
