"""morphnet: morphology of soft continuum robots.

Batched pseudo-rigid-body statics, topology-inspired (Morse) shape descriptors, labelled equilibrium
datasets, learned surrogates and morphology control. The package is a stack of layers, each importing only
from those below it (the order is checked by the test suite; see the README's "Layout"):
``util``, ``references``, ``data`` → ``physics`` → ``morphology`` → ``tracing`` → ``dynamics`` →
``learning`` → ``sensing`` → ``inverse`` → ``viz`` → ``datagen`` → ``bench`` → ``pipeline`` → ``cli``.

``Robot``, ``Magnet``, ``Scene`` and ``loads`` are imported with the package; ``Surrogate`` and the
subpackages are imported on first access, so ``import morphnet`` stays light and
``morphnet.morphology.morse.describe(...)`` works without importing the module by hand. The module paths of
earlier versions (``morphnet.morse``, ``morphnet.robot``, ``morphnet.models.net``, …) keep importing: they
are names for the modules listed in ``MOVED``.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import importlib.util
import sys
from collections.abc import Sequence
from types import ModuleType
from typing import TYPE_CHECKING

from morphnet.physics import loads
from morphnet.physics.robot import Magnet, Robot
from morphnet.physics.scene import Scene
from morphnet.util.version import __version__

if TYPE_CHECKING:  # what the lazy attributes below resolve to, for type checkers
    from morphnet import (
        bench,
        data,
        datagen,
        dynamics,
        inverse,
        learning,
        morphology,
        physics,
        pipeline,
        references,
        sensing,
        tracing,
        util,
        viz,
    )
    from morphnet.learning.surrogate import Surrogate

__all__ = [
    "MOVED",
    "Magnet",
    "Robot",
    "Scene",
    "Surrogate",
    "__version__",
    "bench",
    "data",
    "datagen",
    "dynamics",
    "inverse",
    "learning",
    "loads",
    "morphology",
    "physics",
    "pipeline",
    "references",
    "sensing",
    "tracing",
    "util",
    "viz",
]

#: Module paths of earlier versions (relative to ``morphnet``) and the modules they name now; a path below
#: an entry (``models.net``) follows its entry (``learning.net``).
MOVED: dict[str, str] = {
    "robot": "physics.robot",
    "so3": "physics.so3",
    "chain": "physics.chain",
    "hessian": "physics.hessian",
    "scene": "physics.scene",
    "equilibrium": "physics.equilibrium",
    "config": "physics.config",
    "loads": "physics.loads",
    "inverse.linalg": "physics.linalg",
    "inverse.sensitivity": "physics.sensitivity",
    "inverse.feasible": "physics.feasible",
    "morse": "morphology",
    "morse_points": "morphology.points",
    "persistence": "morphology.persistence",
    "certify": "morphology.certify",
    "measurements": "morphology.measurements",
    "paths": "tracing.paths",
    "trace": "tracing.trace",
    "hysteresis": "tracing.hysteresis",
    "models.plots": "viz.learning",
    "models": "learning",
    "surrogate": "learning.surrogate",
    "plots": "viz.shapes",
    "trace_plots": "viz.trace",
    "sensing_plots": "viz.sensing",
    "inverse.plot": "viz.inverse",
    "progress": "util.progress",
    "datagen.pipeline": "datagen.blocks",
    "inverse.run_full": "inverse.full_space",
    "inverse.run_reduced": "inverse.reduced",
    "inverse.ledger": "inverse.result",
    "inverse.solver": "inverse.search",
}

_LAZY = frozenset(__all__) - {"MOVED", "Magnet", "Robot", "Scene", "Surrogate", "__version__", "loads"}


def _current(fullname: str) -> str | None:
    """The module an old dotted path names now (``None`` if it is not an old path)."""
    if not fullname.startswith("morphnet."):
        return None
    parts = fullname.split(".")[1:]
    for k in range(len(parts), 0, -1):
        new = MOVED.get(".".join(parts[:k]))
        if new is not None:
            return ".".join(["morphnet", new, *parts[k:]])
    return None


class _MovedModules(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Import an old module path as the module it names now (the same module object, not a copy)."""

    def find_spec(
        self, fullname: str, path: Sequence[str] | None, target: ModuleType | None = None
    ) -> importlib.machinery.ModuleSpec | None:
        if _current(fullname) is None:
            return None
        return importlib.util.spec_from_loader(fullname, self)

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType:
        current = _current(spec.name)
        assert current is not None
        return importlib.import_module(current)

    def exec_module(self, module: ModuleType) -> None:
        """Nothing to run: the module was imported under its current name."""


if not any(isinstance(f, _MovedModules) for f in sys.meta_path):
    sys.meta_path.insert(0, _MovedModules())  # before the path finder, which would load a second copy


def __getattr__(name: str) -> object:
    """Import ``Surrogate`` (and its torch.nn modules), the subpackages and old module names on access."""
    if name == "Surrogate":
        from morphnet.learning.surrogate import Surrogate

        return Surrogate
    if name in _LAZY or name in MOVED:
        return importlib.import_module(f"morphnet.{name}")
    raise AttributeError(f"module 'morphnet' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})
