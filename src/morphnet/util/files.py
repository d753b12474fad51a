"""Output files that never destroy an input: the one writer every command publishes its files through.

* :func:`check_output` refuses, before any work, an output that is one of the inputs (the same file under
  any name), a directory, or an existing file without ``overwrite``;
* :func:`locked` holds an advisory ``fcntl`` lock on a lock file next to the output (``.<name>.lock``,
  removed afterwards; :func:`locked_dir`: ``.lock`` inside a run directory) for as long as a process
  writes it: a second writer of the same output — another process or another thread — is refused with one
  line (:class:`OutputBusyError`) instead of mixing its bytes into the first one's;
* :func:`publish` writes to a temporary file in the output's directory, fsyncs it, renames it over the
  output (``os.replace``: readers see the old file or the new one, never a part) and fsyncs the directory;
  an exception leaves the old output as it was (and no temporary file; a ``kill -9`` may leave a
  ``.<name>.*.tmp<suffix>`` beside it, never a torn output).

:func:`write_bytes`, :func:`write_text` and :func:`write_json` (strict JSON: a NaN or an infinity is
written as ``null``) publish a whole payload in one call.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import math
import os
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

__all__ = [
    "OutputBusyError",
    "OutputError",
    "OutputExistsError",
    "SameFileError",
    "check_output",
    "fsync_dir",
    "fsync_file",
    "json_safe",
    "lock_path",
    "locked",
    "locked_dir",
    "publish",
    "same_file",
    "write_bytes",
    "write_json",
    "write_text",
]

PathLike = str | os.PathLike[str]


class OutputError(RuntimeError):
    """An output that must not be written (a user error of the command that writes it)."""


class OutputExistsError(OutputError):
    """The output exists (or is a directory) and ``overwrite`` was not given."""


class OutputBusyError(OutputError):
    """Another process (or thread) is writing the same output."""


class SameFileError(OutputError):
    """The output is one of the command's inputs."""


def fsync_file(path: PathLike) -> None:
    """Flush a written file's data to the disk (of a directory: its entries)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def fsync_dir(path: PathLike) -> None:
    """Flush a directory's entries (a rename into it) to the disk: a directory opens and syncs as a file."""
    fsync_file(path)


def same_file(a: PathLike, b: PathLike) -> bool:
    """Whether ``a`` and ``b`` name the same file (links and relative names included; two names of which
    one does not exist are compared as resolved paths)."""
    try:
        return os.path.samefile(a, b)
    except OSError:
        return Path(a).resolve() == Path(b).resolve()


def check_output(
    path: PathLike,
    *,
    inputs: Iterable[PathLike | None] = (),
    overwrite: bool = False,
    what: str = "output",
) -> Path:
    """Refuse an output that must not be written, before any work is done.

    Args:
        path: the output file.
        inputs: the command's input files (None entries are skipped).
        overwrite: allow replacing an existing file.
        what: the output's name in messages (the config key, e.g. ``output``).

    Raises:
        SameFileError: ``path`` is one of ``inputs``.
        OutputExistsError: ``path`` is a directory, or exists without ``overwrite``.
    """
    p = Path(path)
    for q in inputs:
        if q is not None and same_file(p, q):
            raise SameFileError(
                f"{what}: {p} is also an input ({q}); writing it would destroy the input — choose another "
                f"{what}"
            )
    if p.is_dir():
        raise OutputExistsError(f"{what}: {p} is a directory; give a file name")
    if p.exists() and not overwrite:
        raise OutputExistsError(
            f"{what}: {p} exists; refusing to overwrite it (pass overwrite=true to replace it)"
        )
    return p


def lock_path(path: PathLike) -> Path:
    """The lock file of an output file: ``.<name>.lock`` in the same directory."""
    p = Path(path)
    return p.with_name(f".{p.name}.lock")


@contextlib.contextmanager
def locked_dir(directory: PathLike, *, what: str = "output directory") -> Iterator[Path]:
    """:func:`locked` for a run directory, with its lock file ``.lock`` inside it. The directory is created
    for the lock; the folders this call created are removed again if the run left them empty (a run that
    failed before writing leaves nothing behind)."""
    d = Path(directory)
    created = [q for q in (d, *d.parents) if not q.exists()]  # leaf first
    d.mkdir(parents=True, exist_ok=True)
    try:
        with locked(d, what=what, lock_file=d / ".lock") as lf:
            yield lf
    finally:
        for q in created:
            try:
                q.rmdir()  # only if empty
            except OSError:
                break


@contextlib.contextmanager
def locked(
    path: PathLike,
    *,
    what: str = "output",
    lock_file: PathLike | None = None,
    busy: str | None = None,
    remove: bool = True,
) -> Iterator[Path]:
    """Hold the advisory lock of ``path`` (non-blocking). A second holder is refused whether it is another
    process, another thread or the same code again (``flock`` locks belong to an open file): a writer that
    holds the lock calls :func:`publish` with ``lock=False``.

    Args:
        path: the output (file or directory) the lock protects.
        what: the output's name in the message.
        lock_file: the lock file (default :func:`lock_path` of ``path``).
        busy: the message when another writer holds it (default: names ``path`` and the lock file).
        remove: delete the lock file when released (while still holding it; a writer that opened it
            before re-checks after it gets the lock and locks the new file instead).

    Raises:
        OutputBusyError: another writer holds the lock.
    """
    lf = Path(lock_file) if lock_file is not None else lock_path(path)
    message = busy or (
        f"{what}: {path} is being written by another process (it holds {lf}); wait for it to finish "
        f"or choose another {what}"
    )
    lf.parent.mkdir(parents=True, exist_ok=True)
    while True:
        fd = os.open(lf, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise OutputBusyError(message) from None
        try:
            current = os.path.samestat(os.fstat(fd), os.stat(lf))
        except FileNotFoundError:
            current = False
        if current:
            break
        os.close(fd)  # the previous holder removed it meanwhile: lock the new file
    try:
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        yield lf
    finally:
        if remove:
            with contextlib.suppress(OSError):
                lf.unlink()
        os.close(fd)


@contextlib.contextmanager
def publish(
    path: PathLike,
    *,
    overwrite: bool = False,
    inputs: Iterable[PathLike | None] = (),
    what: str = "output",
    lock: bool = True,
    tmp_dir: PathLike | None = None,
) -> Iterator[Path]:
    """Write ``path`` atomically: yields a temporary path to write (in the same directory, with the same
    suffix); on success it is fsynced and renamed over ``path`` (then the directory is fsynced); on an
    exception it is removed and ``path`` is untouched.

    Args:
        path: the output file (its directory is created).
        overwrite, inputs, what: as in :func:`check_output` (checked again under the lock).
        lock: hold :func:`locked` of ``path`` while writing (False where the caller holds a lock that
            covers it).
        tmp_dir: where the temporary file goes (default: next to ``path``; must be on the same file
            system, e.g. a work directory beside it).
    """
    p = Path(path)
    with locked(p, what=what) if lock else contextlib.nullcontext():
        inputs = list(inputs)
        check_output(p, inputs=inputs, overwrite=overwrite, what=what)
        p.parent.mkdir(parents=True, exist_ok=True)
        # ".<name>.<random>.tmp<suffix>": a writer that picks its format by the suffix (np.save, h5py,
        # a writer of .h5 or .npz by name) writes the temporary file as it would the output
        fd, name = tempfile.mkstemp(prefix=f".{p.name}.", suffix=f".tmp{p.suffix}", dir=tmp_dir or p.parent)
        os.close(fd)
        tmp = Path(name)
        try:
            yield tmp
            fsync_file(tmp)
            os.replace(tmp, p)
            fsync_dir(p.parent)
        finally:
            tmp.unlink(missing_ok=True)


def write_bytes(path: PathLike, data: bytes, **kwargs: Any) -> Path:
    """Publish ``data`` as ``path`` (keyword arguments as in :func:`publish`)."""
    with publish(path, **kwargs) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def write_text(path: PathLike, text: str, **kwargs: Any) -> Path:
    """Publish ``text`` (UTF-8) as ``path`` (keyword arguments as in :func:`publish`)."""
    return write_bytes(path, text.encode("utf-8"), **kwargs)


def json_safe(obj: Any) -> Any:
    """``obj`` with every non-finite float replaced by None (strict JSON has no NaN or infinity)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_safe(v) for v in obj]
    return obj


def write_json(path: PathLike, obj: Any, *, indent: int | None = 1, **kwargs: Any) -> Path:
    """Publish ``obj`` as strict JSON (non-finite floats as ``null``; other objects by ``str``)."""
    text = json.dumps(json_safe(obj), indent=indent, default=str, allow_nan=False)
    return write_text(path, text + "\n", **kwargs)
