"""Equilibria along actuation paths: path builders, branch tracing with folds and pitchforks, hysteresis."""

from morphnet.util.lazy import lazy_submodules

__getattr__ = lazy_submodules(__name__)
