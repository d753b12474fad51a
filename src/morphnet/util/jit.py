"""numba, where it imports: the one setting of the compiled kernels (``cache=True``: compiled on the first
call of a fresh install, loaded from numba's cache by later processes; no fast-math, so results are those
of IEEE float64 arithmetic in the order written).

numba validates a cached function against its own source file only, while the kernels call each other
across modules (the dynamics kernels call the statics kernels): a change to a callee's module would leave
its callers' cached machine code stale, a crash when a scratch layout changed. Functions of this package
are therefore cached under a stamp of every kernel module's source (:func:`_kernel_stamp`): any change to
one recompiles them all."""

from __future__ import annotations

import functools
import hashlib
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["ERROR", "FALSE", "TRUE", "fma", "jit", "leaf", "numba"]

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


def leaf(fn: Any, inline: bool = False) -> Any:
    """:func:`jit` without reference counting, for a function that neither allocates nor returns arrays (its
    array arguments are borrowed from the caller). numba otherwise increments and decrements the count of
    every array it unpacks from a tuple argument at each call: for the kernels' evaluations, which unpack
    some thirty scratch and model arrays, that bookkeeping costs about as much as the arithmetic.
    ``inline``: compiled into each caller (no call, whose tuple arguments numba copies array by array;
    a longer first compilation)."""
    if numba is None:
        return fn
    how = "always" if inline else "never"
    return numba.njit(cache=True, fastmath=False, error_model="numpy", nogil=True, _nrt=False, inline=how)(fn)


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
