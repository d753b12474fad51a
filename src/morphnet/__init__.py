"""morphnet: morphology of soft continuum robots.

Batched pseudo-rigid-body statics, topology-inspired (Morse) shape descriptors, labelled equilibrium
datasets, learned surrogates and morphology control.
"""

from morphnet import loads
from morphnet.robot import Magnet, Robot
from morphnet.scene import Scene

__version__ = "0.1.0"

__all__ = ["Magnet", "Robot", "Scene", "Surrogate", "__version__", "loads"]


def __getattr__(name: str) -> object:  # lazy: the surrogate (and its torch.nn modules) only on demand
    if name == "Surrogate":
        from morphnet.surrogate import Surrogate

        return Surrogate
    raise AttributeError(f"module 'morphnet' has no attribute {name!r}")
