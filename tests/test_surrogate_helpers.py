"""Shared fixtures of the surrogate tests (test_surrogate*, test_train*, test_predict*): a small generated
mag3_planar data set (8 joints, direct solver) and one real training run, both made once per session."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import torch
from hydra import compose, initialize_config_dir

from morphnet.config import conf_dir, load_scene_config

N_JOINTS = 8
N_TRAIN = 4000
N_TEST = 1000


def small_scene() -> dict[str, Any]:
    cfg = load_scene_config("mag3_planar")
    cfg["robot"]["n_joints"] = N_JOINTS
    return cfg


def generate_small(out: Path, n: int, seed: int) -> Path:
    """A generated data set through the generator's Python API (a no-op when already complete)."""
    from morphnet.datagen import GenerateConfig, generate

    cfg = GenerateConfig.from_dict({
        "scene": small_scene(), "solver": {"method": "direct"}, "n_samples": n, "seed": seed,
        "out": str(out), "progress": False, "block_size": 1024, "chunk_size": 4096,
    })
    generate(cfg, echo=lambda _: None)
    return out


def train_config(overrides: list[str]) -> Any:
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        return compose("train", overrides=overrides)


QUIET = ["trainer.enable_progress_bar=false", "trainer.enable_model_summary=false", "threads=1"]


@pytest.fixture
def restore_threads() -> Iterator[None]:
    n = torch.get_num_threads()
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="session")
def surrogate_data(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    base = tmp_path_factory.getbasetemp() / "surrogate_data"
    base.mkdir(exist_ok=True)
    return {
        "train": generate_small(base / "mag3_small.h5", N_TRAIN, seed=0),
        "test": generate_small(base / "mag3_small_test.h5", N_TEST, seed=1),
    }


@pytest.fixture(scope="session")
def trained_run(surrogate_data: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """One short real training run (with the regression head; test file drawn with another seed)."""
    from morphnet.cli.train import train

    out = tmp_path_factory.getbasetemp() / "surrogate_run"
    cfg = train_config([
        f"data.path={surrogate_data['train']}", f"data.test_path={surrogate_data['test']}",
        "data.split=[0.9,0.1]", f"output_dir={out}", "trainer.max_epochs=25", "model.regression=projections_initial",
        "model.hidden=128", "data.batch_size=256", *QUIET,
    ])
    n = torch.get_num_threads()
    try:
        summary = train(cfg)
    finally:
        torch.set_num_threads(n)
    return summary
