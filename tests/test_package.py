"""The top-level package: lazy public subpackages, listed in ``__all__``, in a fresh interpreter."""

from __future__ import annotations

import pytest

from tests.conftest import run_python


def fresh(code: str) -> str:
    out = run_python(code, timeout=120)
    assert out.returncode == 0, out.stderr[-3000:]
    return out.stdout.strip()


def test_subpackages_resolve_on_first_access_in_a_fresh_interpreter() -> None:
    code = """
import math, sys
import morphnet
import torch
assert "morphnet.morphology.morse" not in sys.modules and "morphnet.inverse" not in sys.modules
# a half circle bent away from +z: its height along the base tangent has one critical point (a C shape)
phi = torch.linspace(0, math.pi, 21, dtype=torch.float64)
t = torch.stack((torch.sin(phi), torch.zeros_like(phi), torch.cos(phi)), -1)[None]
r = morphnet.morphology.morse.describe(t, direction="initial")
assert int(r.count[0]) == 1, r.count
assert callable(morphnet.inverse.solve) and callable(morphnet.datagen.generate)
assert "pytorch_lightning" not in sys.modules
print(sorted(n for n in morphnet.__all__ if getattr(morphnet, n, None) is None))
"""
    assert fresh(code) == "[]"  # every name of __all__ resolves


def test_all_lists_every_public_subpackage_and_nothing_unknown() -> None:
    import morphnet

    layers = ("physics", "morphology", "tracing", "viz", "learning", "sensing", "inverse", "datagen", "bench")
    for name in (*layers, "references", "data", "util", "pipeline"):
        assert name in morphnet.__all__ and name in dir(morphnet)
        assert getattr(morphnet, name).__name__ == f"morphnet.{name}"
    assert morphnet.loads.__name__ == "morphnet.physics.loads"
    # earlier names still resolve, to the modules they name now
    assert morphnet.morse is morphnet.morphology and morphnet.models is morphnet.learning
    assert morphnet.equilibrium is morphnet.physics.equilibrium
    assert morphnet.Surrogate.__name__ == "Surrogate"
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        morphnet.nope  # noqa: B018
