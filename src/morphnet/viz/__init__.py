"""Every figure of the package. No matplotlib backend is chosen here: scripts and console commands save
figures with whatever backend matplotlib picks (Agg without a display)."""

from morphnet.util.lazy import lazy_submodules

__getattr__ = lazy_submodules(__name__)
