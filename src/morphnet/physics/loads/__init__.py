"""Energy terms of a scene: magnetic fields, gravity, tendons and tip forces."""

from morphnet.physics.loads.base import Load, LoadContext, LoadTerms
from morphnet.physics.loads.field import DipoleField, UniformField
from morphnet.physics.loads.gravity import Gravity
from morphnet.physics.loads.tendon import Tendon
from morphnet.physics.loads.tip import TipForce

__all__ = ["DipoleField", "Gravity", "Load", "LoadContext", "LoadTerms", "Tendon", "TipForce", "UniformField"]
