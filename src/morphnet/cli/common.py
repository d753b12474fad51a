"""Helpers shared by the Hydra entry points."""

from __future__ import annotations

import contextlib
import functools
import os
import sys
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

from omegaconf import DictConfig

from morphnet.util.files import OutputExistsError, locked_dir
from morphnet.util.hydra import conf_dir

__all__ = ["claim_run_dir", "hydra_entry", "is_user_error", "run_dir"]


def run_dir() -> Path:
    """The run's output directory (Hydra's run dir; the working directory outside Hydra)."""
    from hydra.core.hydra_config import HydraConfig

    return Path(HydraConfig.get().runtime.output_dir) if HydraConfig.initialized() else Path.cwd()


@contextlib.contextmanager
def claim_run_dir(out: Path, names: Iterable[str], overwrite: bool) -> Iterator[Path]:
    """Hold the run directory's lock (a second writer is refused with one line) after refusing, unless
    ``overwrite``, the files among ``names`` (glob patterns) that an earlier run left there."""
    if not isinstance(overwrite, bool):
        raise ValueError(f"overwrite: expected true/false, got {overwrite!r}")
    with locked_dir(out, what="run directory"):
        found = sorted({p.name for pattern in names for p in out.glob(pattern) if p.is_file()})
        if found and not overwrite:
            raise OutputExistsError(
                f"run directory {out} holds another run's results ({', '.join(found[:3])}"
                f"{', …' if len(found) > 3 else ''}); refusing to overwrite them (pass overwrite=true "
                "to replace them, or choose another hydra.run.dir)"
            )
        yield out


def is_user_error(exc: BaseException) -> bool:
    """Whether ``exc`` reports bad input or configuration (a ``ValueError``, an ``OSError`` such as a
    missing file, or one of morphnet's own ``RuntimeError`` subclasses, e.g. a dataset that exists) rather
    than a bug."""
    if isinstance(exc, ValueError | OSError):
        return True
    return isinstance(exc, RuntimeError) and type(exc).__module__.startswith("morphnet.")


class _PipeSafeStdout:
    """``sys.stdout`` for a command whose reader may close the pipe early (``morphnet-merge … | head -1``):
    the command finishes its work and its exit status stays its own; what it prints after that goes to
    ``/dev/null`` (the file descriptor is redirected, so the final flush at exit is quiet too)."""

    def __init__(self, stream: Any) -> None:
        self._stream = stream

    def _closed(self) -> None:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, self._stream.fileno())
        os.close(devnull)

    def write(self, text: str) -> int:
        try:
            return int(self._stream.write(text))
        except BrokenPipeError:
            self._closed()
            return len(text)

    def flush(self) -> None:
        try:
            self._stream.flush()
        except BrokenPipeError:
            self._closed()

    def __getattr__(self, name: str) -> Any:
        return getattr(self._stream, name)


def _single_run() -> bool:
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    return not HydraConfig.initialized() or HydraConfig.get().mode != RunMode.MULTIRUN


def hydra_entry(config_name: str, task: Callable[[DictConfig], Any]) -> Callable[[], Any]:
    """A console-script ``main`` running ``task`` under Hydra with the shipped ``conf/`` directory.

    Its reader closing stdout early (``| head -1``) is no error: the work goes on, the rest of the output
    is dropped. A user error (:func:`is_user_error`) of a single run prints one line,
    ``morphnet-<name>: error: …``, to stderr and exits with status 1; with ``HYDRA_FULL_ERROR=1`` (and for
    other exceptions, or inside a multirun, where the launcher reports each job) Hydra shows the traceback.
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
        if not isinstance(sys.stdout, _PipeSafeStdout):
            sys.stdout = _PipeSafeStdout(sys.stdout)
        decorated = hydra.main(version_base="1.3", config_path=str(conf_dir()), config_name=config_name)(
            guarded
        )
        return decorated()

    return main
