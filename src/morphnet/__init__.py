"""morphnet: morphology of soft continuum robots.

Batched pseudo-rigid-body statics, topology-inspired (Morse) shape descriptors, labelled equilibrium
datasets, learned surrogates and morphology control.

``Robot``, ``Magnet``, ``Scene`` and ``loads`` are imported with the package; ``Surrogate`` and the
subpackages (``morphnet.morse``, ``morphnet.inverse``, ``morphnet.datagen``, …) are imported on first
access, so ``import morphnet`` stays light and ``morphnet.morse.describe(...)`` works without importing
``morphnet.morse`` by hand.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

from morphnet import loads
from morphnet.robot import Magnet, Robot
from morphnet.scene import Scene

if TYPE_CHECKING:  # what the lazy attributes below resolve to, for type checkers
    from morphnet import (
        bench,
        certify,
        config,
        data,
        datagen,
        equilibrium,
        inverse,
        models,
        morse,
        plots,
        references,
        so3,
    )
    from morphnet.surrogate import Surrogate

__version__ = "0.1.0"

__all__ = [
    "Magnet",
    "Robot",
    "Scene",
    "Surrogate",
    "__version__",
    "bench",
    "certify",
    "config",
    "data",
    "datagen",
    "equilibrium",
    "inverse",
    "loads",
    "models",
    "morse",
    "plots",
    "references",
    "so3",
]

_SUBPACKAGES = frozenset(__all__) - {"Magnet", "Robot", "Scene", "Surrogate", "__version__", "loads"}


def __getattr__(name: str) -> object:
    """Import ``Surrogate`` (and its torch.nn modules) and the public subpackages on first access."""
    if name == "Surrogate":
        from morphnet.surrogate import Surrogate

        return Surrogate
    if name in _SUBPACKAGES:
        return importlib.import_module(f"morphnet.{name}")
    raise AttributeError(f"module 'morphnet' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})
