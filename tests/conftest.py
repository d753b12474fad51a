"""Shared fixtures: small scenes built in code (independent of the shipped YAML files)."""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from morphnet import Magnet, Robot, Scene
from morphnet.loads import UniformField

# one intra-op thread: the solver runs many small batched ops, and on a shared 2-core machine a second
# thread mostly waits for a core (measured 3–16× slower); process-level parallelism is used instead
torch.set_num_threads(1)

L = 0.05
D = 2e-3
E = 1e6
EI = E * math.pi * D**4 / 64
M_TIP = 1.8e-3


def rod(n: int = 20, planar: bool = True, **kw) -> Robot:
    return Robot(length=L, n_joints=n, youngs_modulus=E, outer_diameter=D, planar=planar, **kw)


def tip_magnet_scene(n: int = 20, planar: bool = True, layout: str = "hencky") -> Scene:
    return Scene(rod(n, planar, layout=layout), [Magnet(L, (0.0, 0.0, M_TIP))], [UniformField()])


def field_for(beta: float, phi: float, planar: bool = True) -> np.ndarray:
    """Uniform field of dimensionless strength β = mBL/EI at angle φ from +z (toward +x)."""
    b = beta * EI / (M_TIP * L)
    return np.array(
        [b * math.sin(phi), b * math.cos(phi)] if planar else [b * math.sin(phi), 0.0, b * math.cos(phi)]
    )


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(1234)


@pytest.fixture(scope="session")
def surrogate_data(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Small generated mag3_planar train/test files (see tests/test_surrogate_helpers.py)."""
    from tests.test_surrogate_helpers import dataset_paths

    return dataset_paths(tmp_path_factory)


@pytest.fixture(scope="session")
def trained_run(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """One real short training run on ``surrogate_data``, shared by the surrogate tests."""
    from tests.test_surrogate_helpers import trained_summary

    return trained_summary(tmp_path_factory)


@pytest.fixture
def restore_threads() -> Iterator[None]:
    """Restore torch's thread count after a test that trains (Lightning may change it)."""
    from tests.test_surrogate_helpers import keep_threads

    with keep_threads():
        yield
