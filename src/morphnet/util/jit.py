"""numba, where it imports: the one setting of the compiled kernels (``cache=True``: compiled on the first
call of a fresh install, loaded from numba's cache by later processes; no fast-math, so results are those
of IEEE float64 arithmetic in the order written)."""

from __future__ import annotations

from typing import Any

__all__ = ["ERROR", "jit", "leaf", "numba"]

numba: Any = None
ERROR: str | None = None
try:  # numba is a dependency; a broken or missing install falls back to the torch paths
    import numba
except Exception as exc:  # pragma: no cover - depends on the environment
    ERROR = f"{type(exc).__name__}: {exc}"


def jit(fn: Any) -> Any:
    """``fn`` compiled in nopython mode (``fn`` itself when numba is unavailable)."""
    if numba is None:
        return fn
    return numba.njit(cache=True, fastmath=False, error_model="numpy", nogil=True)(fn)


def leaf(fn: Any) -> Any:
    """:func:`jit` without reference counting, for a function that neither allocates nor returns arrays (its
    array arguments are borrowed from the caller). numba otherwise increments and decrements the count of
    every array it unpacks from a tuple argument at each call: for the kernels' evaluations, which unpack
    some thirty scratch and model arrays, that bookkeeping costs about as much as the arithmetic."""
    if numba is None:
        return fn
    return numba.njit(cache=True, fastmath=False, error_model="numpy", nogil=True, _nrt=False)(fn)
