"""Helpers shared by the Hydra entry points."""

from __future__ import annotations

import functools
import os
import sys
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from morphnet.config import conf_dir

__all__ = ["compose_app", "hydra_entry", "is_user_error", "plain_config", "random_actuations", "torch_dtype"]


def is_user_error(exc: BaseException) -> bool:
    """Whether ``exc`` reports bad input or configuration (a ``ValueError``, an ``OSError`` such as a
    missing file, or one of morphnet's own ``RuntimeError`` subclasses, e.g. a dataset that exists) rather
    than a bug."""
    if isinstance(exc, ValueError | OSError):
        return True
    return isinstance(exc, RuntimeError) and type(exc).__module__.startswith("morphnet.")


def _single_run() -> bool:
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    return not HydraConfig.initialized() or HydraConfig.get().mode != RunMode.MULTIRUN


def hydra_entry(config_name: str, task: Callable[[DictConfig], Any]) -> Callable[[], Any]:
    """A console-script ``main`` running ``task`` under Hydra with the shipped ``conf/`` directory.

    A user error (:func:`is_user_error`) of a single run prints one line, ``morphnet-<name>: error: …``, to
    stderr and exits with status 1; with ``HYDRA_FULL_ERROR=1`` (and for other exceptions, or inside a
    multirun, where the launcher reports each job) Hydra shows the traceback.
    """
    import hydra

    @functools.wraps(task)
    def guarded(cfg: DictConfig) -> Any:
        try:
            return task(cfg)
        except Exception as exc:
            if not is_user_error(exc) or os.environ.get("HYDRA_FULL_ERROR") == "1" or not _single_run():
                raise
            message = " ".join(str(exc).split()) or type(exc).__name__
            print(
                f"morphnet-{config_name}: error: {message} (HYDRA_FULL_ERROR=1 shows the traceback)",
                file=sys.stderr,
            )
            raise SystemExit(1) from None

    def main() -> Any:
        decorated = hydra.main(version_base="1.3", config_path=str(conf_dir()), config_name=config_name)(
            guarded
        )
        return decorated()

    return main


def plain_config(cfg: DictConfig, example: str = "") -> dict[str, Any]:
    """The resolved config as plain containers (no ``hydra`` node); a ``???`` value left unset is a
    ``ValueError`` naming the keys (``example``: a hint such as ``out=FILE.h5``)."""
    missing = sorted(OmegaConf.missing_keys(cfg))
    if missing:
        hint = f" (e.g. {example})" if example else ""
        raise ValueError(f"missing value for {', '.join(missing)}{hint}")
    data = OmegaConf.to_container(cfg, resolve=True)
    assert isinstance(data, dict)
    data.pop("hydra", None)
    return {str(k): v for k, v in data.items()}


def torch_dtype(name: str) -> torch.dtype:
    table = {"float64": torch.float64, "float32": torch.float32}
    if name not in table:
        raise ValueError(f"dtype must be one of {sorted(table)}, got {name!r}")
    return table[name]


def random_actuations(
    lower: np.ndarray, upper: np.ndarray, field_max: float | None, n: int, rng: np.random.Generator
) -> np.ndarray:
    """Uniform samples in the actuation box, or in the ball ``|B| ≤ field_max`` for a field scene."""
    if field_max is not None and lower.size in (2, 3):
        d = rng.normal(size=(n, lower.size))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        return d * field_max * rng.uniform(size=(n, 1)) ** (1 / lower.size)
    if not (np.all(np.isfinite(lower)) and np.all(np.isfinite(upper))):
        raise ValueError("the scene's actuation bounds must be finite to sample it")
    return rng.uniform(lower, upper, size=(n, lower.size))


@contextmanager
def _hydra_ready() -> Iterator[None]:
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    if GlobalHydra.instance().is_initialized():  # inside @hydra.main or a caller's initialize()
        yield
        return
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        yield


def compose_app(name: str, overrides: Sequence[str]) -> Any:
    """The composed config of the app ``conf/<name>.yaml`` with ``overrides`` (a ``DictConfig``), as its
    console script would build it (inside a running Hydra app its search path is reused)."""
    from hydra import compose

    with _hydra_ready():
        return compose(name, overrides=list(overrides))
