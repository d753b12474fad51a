"""Shared fixtures and helpers: the reference rod and tip-magnet scene built in code (independent of the
shipped YAML files; defined in :mod:`morphnet.bench.prb`, which the benchmarks share), a small shipped scene,
an app's composed Hydra config, a fresh interpreter's run, the surrogate test data."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir

from morphnet.bench.prb import EI, M_TIP, D, E, L, field_for, rod, tip_magnet_scene
from morphnet.physics.config import load_scene_config
from morphnet.util.hydra import conf_dir

# one intra-op thread: the solver runs many small batched ops, and on a shared 2-core machine a second
# thread mostly waits for a core (measured 3–16× slower); process-level parallelism is used instead
torch.set_num_threads(1)

__all__ = [
    "EI",
    "M_TIP",
    "N_JOINTS",
    "D",
    "E",
    "L",
    "compose_config",
    "field_for",
    "rod",
    "run_python",
    "small_scene",
    "tip_magnet_scene",
]

N_JOINTS = 8
"""Joints of :func:`small_scene`."""


def small_scene(name: str = "mag3_planar", n: int = N_JOINTS) -> dict[str, Any]:
    """The shipped scene ``name``'s config with ``n`` joints (fast to solve)."""
    cfg = load_scene_config(name)
    cfg["robot"]["n_joints"] = n
    return cfg


def run_python(code: str, **kwargs: Any) -> subprocess.CompletedProcess[str]:
    """``python -c code`` in a fresh interpreter (this one's executable), its output captured as text;
    ``kwargs`` are further :func:`subprocess.run` arguments (``timeout``, ``check``, ``cwd``)."""
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, **kwargs)


def compose_config(name: str, overrides: Sequence[str] = (), hydra_node: bool = False) -> Any:
    """The app ``conf/<name>.yaml`` composed with ``overrides`` (``hydra_node``: with the ``hydra`` node)."""
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        return compose(config_name=name, overrides=list(overrides), return_hydra_config=hydra_node)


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
