"""numba, where it imports: the one setting of the compiled kernels (``cache=True``: compiled on the first
call of a fresh install, loaded from numba's cache by later processes; no fast-math, so results are those
of IEEE float64 arithmetic in the order written).

numba validates a cached function against its own source file only, while the kernels call each other
across modules (the dynamics kernels call the statics kernels): a change to a callee's module would leave
its callers' cached machine code stale, a crash when a scratch layout changed. Functions of this package
are therefore cached under a stamp of every kernel module's source (:func:`_kernel_stamp`): any change to
one recompiles them all.

The compiled batch kernels release the GIL and compute every sample alone, so :func:`rowwise` drivers run a
large batch as contiguous chunks in a thread pool (``torch.get_num_threads()`` threads: the process's one
thread setting), each chunk by the same serial kernel: the results are those of one serial call, bit for
bit, for any thread count."""

from __future__ import annotations

import functools
import hashlib
import inspect
import itertools
import os
import threading
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import torch

__all__ = ["ERROR", "FALSE", "MIN_CHUNK_ROWS", "TRUE", "fma", "jit", "leaf", "numba", "rowwise", "threads"]

FALSE, TRUE = np.bool_(False), np.bool_(True)
"""Flags for calls between compiled functions. numba types a literal ``True`` or ``False`` argument by its
value and compiles a specialisation of the callee for each (and another for a runtime flag); these are
typed as plain ``bool``, so every caller shares one compilation."""

numba: Any = None
ERROR: str | None = None
try:  # numba is a dependency; a broken or missing install falls back to the torch paths
    import numba
except Exception as exc:  # pragma: no cover - depends on the environment
    ERROR = f"{type(exc).__name__}: {exc}"


_PACKAGE = Path(__file__).resolve().parents[1]


@functools.lru_cache(maxsize=1)
def _kernel_stamp() -> bytes:
    """SHA-256 of the sources of the package's modules that compile kernels (those importing this one)."""
    digest = hashlib.sha256()
    for path in sorted(_PACKAGE.rglob("*.py")):
        text = path.read_bytes()
        if b"morphnet.util.jit import" in text:
            digest.update(str(path.relative_to(_PACKAGE)).encode() + b"\0" + text)
    return digest.digest()


def _stamped(base: Any) -> Any:
    """numba's cache locator ``base`` with the package-wide source stamp, for this package's files only."""

    class Locator(base):  # type: ignore[misc, valid-type]
        def get_source_stamp(self) -> bytes:
            return _kernel_stamp()

        @classmethod
        def from_function(cls, py_func: Any, py_file: str) -> Any:
            if not Path(py_file).resolve().is_relative_to(_PACKAGE):
                return None
            return super().from_function(py_func, py_file)

    Locator.__name__ = Locator.__qualname__ = f"Stamped{base.__name__}"
    return Locator


if numba is not None:
    try:
        from numba.core import caching

        _bases = (caching.UserProvidedCacheLocator, caching.InTreeCacheLocator, caching.UserWideCacheLocator)
        caching.CacheImpl._locator_classes[:0] = [_stamped(b) for b in _bases]
    except (ImportError, AttributeError):  # pragma: no cover - another numba layout: its own stamps
        pass


def jit(fn: Any) -> Any:
    """``fn`` compiled in nopython mode (``fn`` itself when numba is unavailable)."""
    if numba is None:
        return fn
    return numba.njit(cache=True, fastmath=False, error_model="numpy", nogil=True)(fn)


def leaf(fn: Any, inline: bool = False, fastmath: bool | set[str] = False) -> Any:
    """:func:`jit` without reference counting, for a function that neither allocates nor returns arrays (its
    array arguments are borrowed from the caller). numba otherwise increments and decrements the count of
    every array it unpacks from a tuple argument at each call: for the kernels' evaluations, which unpack
    some thirty scratch and model arrays, that bookkeeping costs about as much as the arithmetic.
    ``inline``: compiled into each caller (no call, whose tuple arguments numba copies array by array;
    a longer first compilation). ``fastmath``: numba's fast-math flags, for the dynamics' Newton matrices
    (:func:`morphnet.dynamics.fused.jit_linear`)."""
    if numba is None:
        return fn
    how = "always" if inline else "never"
    flags = {"cache": True, "fastmath": fastmath, "error_model": "numpy", "nogil": True}
    return numba.njit(**flags, _nrt=False, inline=how)(fn)


MIN_CHUNK_ROWS = 256
"""Fewest samples per chunk of a :func:`rowwise` call: a smaller batch (a batch of one, an interactive
call) runs serially in the calling thread and pays nothing for the pool."""

_POOL: dict[str, Any] = {"pool": None, "size": 0, "pid": 0}
_POOL_LOCK = threading.Lock()


def threads() -> int:
    """The threads a :func:`rowwise` call runs on: ``torch.get_num_threads()`` (the one thread setting of a
    process: ``torch.set_num_threads``, generate's ``threads``), 1 without numba (Python kernels hold the
    GIL)."""
    return torch.get_num_threads() if numba is not None else 1


def _pool(size: int) -> ThreadPoolExecutor:
    """The module's thread pool with at least ``size`` workers (made again in a forked child, whose copy of
    the parent's pool has no threads)."""
    with _POOL_LOCK:
        if _POOL["pool"] is None or _POOL["size"] < size or _POOL["pid"] != os.getpid():
            if _POOL["pool"] is not None and _POOL["pid"] == os.getpid():
                _POOL["pool"].shutdown(wait=False)  # a smaller one: its idle threads end
            pool = ThreadPoolExecutor(size, thread_name_prefix="morphnet-kernel")
            _POOL.update(pool=pool, size=size, pid=os.getpid())
        current: ThreadPoolExecutor = _POOL["pool"]
        return current


def _chunks(n: int, threads: int) -> list[slice]:
    """Contiguous slices covering ``range(n)``: one per thread, none under :data:`MIN_CHUNK_ROWS` rows
    (one slice when ``n`` is small or ``threads`` is 1)."""
    k = max(1, min(threads, n // MIN_CHUNK_ROWS))
    edges = [n * i // k for i in range(k + 1)]
    return [slice(a, b) for a, b in itertools.pairwise(edges)]


def rowwise(*rows: str) -> Callable[[Any], Any]:
    """A driver of the compiled batch kernel it decorates (applied above :func:`jit`): the arguments named
    ``rows`` carry the sample axis first (inputs and the outputs it fills; the kernel returns nothing), the
    others are shared. The batch is cut by :func:`_chunks` for :func:`threads` threads; the calling thread
    computes the first chunk, the pool the others. One chunk is exactly the plain call."""

    def wrap(kernel: Any) -> Any:
        names = list(inspect.signature(getattr(kernel, "py_func", kernel)).parameters)
        unknown = set(rows) - set(names)
        if unknown:
            raise TypeError(f"rowwise: {names} has no argument {sorted(unknown)}")
        index = {names.index(r) for r in rows}
        first = min(index)

        @functools.wraps(getattr(kernel, "py_func", kernel))
        def driver(*args: Any) -> None:
            parts = _chunks(args[first].shape[0], threads())
            if len(parts) == 1:
                kernel(*args)
                return

            def call(s: slice) -> None:
                kernel(*(a[s] if i in index else a for i, a in enumerate(args)))

            pending: list[Future[None]] = [_pool(len(parts) - 1).submit(call, s) for s in parts[1:]]
            try:
                call(parts[0])
            finally:
                for f in pending:
                    f.result()

        driver.kernel = kernel  # type: ignore[attr-defined]  # the serial kernel (its numba dispatcher)
        return driver

    return wrap


def _fma_intrinsic() -> Any:
    """``fma(a, b, c)``: ``a·b + c`` rounded once (LLVM's ``llvm.fma``), callable from compiled kernels."""
    from llvmlite import ir
    from numba.extending import intrinsic

    @intrinsic
    def fma(typingctx: Any, a: Any, b: Any, c: Any) -> Any:
        f64 = numba.types.float64
        sig = f64(f64, f64, f64)

        def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
            d = ir.DoubleType()
            fn = builder.module.declare_intrinsic("llvm.fma", [d], fnty=ir.FunctionType(d, [d, d, d]))
            return builder.call(fn, args)

        return sig, codegen

    return fma


def _fma_python(a: float, b: float, c: float) -> float:
    """``a·b + c`` rounded twice: without numba the kernels that call :data:`fma` are not used."""
    return a * b + c


fma: Any = _fma_intrinsic() if numba is not None else _fma_python
"""``a·b + c`` rounded once, for compiled kernels: torch's vectorised CPU kernels (vector norms, cross
products) accumulate with fused multiply-adds, and a kernel that reproduces their bits does the same."""
