"""Shape labels: Morse numbers of chains (``morse``) and of measured points (``points``), persistence of
extrema (``persistence``), label certificates (``certify``), measured-point helpers (``measurements``),
the compiled kernels of the labeller and the certificate (``fused``).

The labellers' public names are importable from here (``morphology.describe``,
``morphology.describe_points``); the other modules are imported on first access.
"""

from morphnet.morphology.morse import (
    CLASS_NAMES,
    STRATEGIES,
    MaxSet,
    MorseResult,
    as_direction,
    class_name,
    default_tau,
    describe,
    distal_direction,
    fibonacci_sphere,
    label_all,
    morse_number,
    sphere_map,
    tau_count,
)
from morphnet.morphology.points import POINT_STRATEGIES, PointsResult, describe_points
from morphnet.util.lazy import lazy_submodules

__all__ = [
    "CLASS_NAMES",
    "POINT_STRATEGIES",
    "STRATEGIES",
    "MaxSet",
    "MorseResult",
    "PointsResult",
    "as_direction",
    "class_name",
    "default_tau",
    "describe",
    "describe_points",
    "distal_direction",
    "fibonacci_sphere",
    "label_all",
    "morse_number",
    "sphere_map",
    "tau_count",
]

__getattr__ = lazy_submodules(__name__)
