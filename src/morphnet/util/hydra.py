"""Hydra configs as the library composes and reads them: an app's composed config with overrides (as its
console script builds it), the resolved plain config with unset values named, dtype names, the shipped
``conf/`` directory, the ``${morphnet.run_id:}`` resolver of the run directories and the callback that keeps
an earlier run's records when a run directory is reused."""

from __future__ import annotations

import secrets
import shutil
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import torch
from hydra.experimental.callback import Callback
from omegaconf import DictConfig, OmegaConf

__all__ = ["KeepRunRecords", "compose_app", "conf_dir", "plain_config", "run_id", "torch_dtype"]

_RUN_ID = secrets.token_hex(3)


def run_id() -> str:
    """A short random token, fixed for the process: the suffix ``${morphnet.run_id:}`` of the default run
    directories in ``conf/*.yaml`` (``outputs/<app>/…/<time>-<run id>``), so that two runs started in the
    same second never share one."""
    return _RUN_ID


OmegaConf.register_new_resolver("morphnet.run_id", run_id, use_cache=True, replace=True)


class KeepRunRecords(Callback):
    """Before a single run writes its records (``.hydra/config.yaml``, ``hydra.yaml``, ``overrides.yaml``)
    into a run directory that already holds an earlier run's, move those to
    ``.hydra/previous/<UTC time>[-k]/``: a reused ``hydra.run.dir`` (refused or not by the command's own
    output checks) never loses the record of what made the files already there."""

    def on_run_start(self, config: DictConfig, **kwargs: Any) -> None:
        subdir = OmegaConf.select(config, "hydra.output_subdir")
        run_dir = OmegaConf.select(config, "hydra.run.dir")
        if subdir is None or run_dir is None:
            return
        records = Path(str(run_dir)) / str(subdir)
        found = [records / name for name in ("config.yaml", "hydra.yaml", "overrides.yaml")]
        found = [f for f in found if f.is_file()]
        if not found:
            return
        stamp = time.strftime("%Y-%m-%d_%H-%M-%S", time.gmtime(max(f.stat().st_mtime for f in found)))
        archive, k = records / "previous" / stamp, 1
        while archive.exists():
            archive, k = records / "previous" / f"{stamp}-{k}", k + 1
        archive.mkdir(parents=True)
        for f in found:
            shutil.move(str(f), archive / f.name)


def conf_dir() -> Path:
    """The shipped Hydra config directory (inside the package; a link to the repo's ``conf/``)."""
    here = Path(__file__).resolve().parents[1] / "conf"
    if here.is_dir():
        return here
    repo = Path(__file__).resolve().parents[3] / "conf"
    if repo.is_dir():
        return repo
    raise FileNotFoundError("morphnet's conf/ directory was not found next to the package")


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
