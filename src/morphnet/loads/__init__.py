"""Energy terms of a scene: magnetic fields, gravity, tendons and tip forces."""

from morphnet.loads.base import Load, LoadContext, LoadTerms
from morphnet.loads.field import DipoleField, UniformField
from morphnet.loads.gravity import Gravity
from morphnet.loads.tendon import Tendon
from morphnet.loads.tip import TipForce

__all__ = ["DipoleField", "Gravity", "Load", "LoadContext", "LoadTerms", "Tendon", "TipForce", "UniformField"]
