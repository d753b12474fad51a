"""Dynamics of the PRB chain: inertia, damping, actuation over time and implicit time integration."""

from morphnet.util.lazy import lazy_submodules

__getattr__ = lazy_submodules(__name__)
