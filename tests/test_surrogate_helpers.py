"""Shared fixtures of the surrogate tests (test_surrogate*, test_train*, test_predict*): a small generated
mag3_planar data set (8 joints, direct solver) and one real training run, both made once per session."""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

import pytest
import torch

from tests.conftest import compose_config, small_scene

N_TRAIN = 4000
N_TEST = 1000


def generate_small(out: Path, n: int, seed: int) -> Path:
    """A generated data set through the generator's Python API (a no-op when already complete)."""
    from morphnet.datagen import GenerateConfig, generate

    cfg = GenerateConfig.from_dict(
        {
            "scene": small_scene(),
            "solver": {"method": "direct"},
            "n_samples": n,
            "seed": seed,
            "out": str(out),
            "progress": False,
            "block_size": 1024,
            "chunk_size": 4096,
        }
    )
    generate(cfg, echo=lambda _: None)
    return out


train_config = functools.partial(compose_config, "train")


QUIET = ["trainer.enable_progress_bar=false", "trainer.enable_model_summary=false", "threads=1"]


class keep_threads:
    """Restore torch's thread count afterwards (train(threads=1) changes it for the whole process)."""

    def __enter__(self) -> None:
        self.n = torch.get_num_threads()

    def __exit__(self, *exc: object) -> None:
        torch.set_num_threads(self.n)


def dataset_paths(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The small training file (seed 0) and test file (seed 1), generated once per session."""
    base = tmp_path_factory.getbasetemp() / "surrogate_data"
    base.mkdir(exist_ok=True)
    return {
        "train": generate_small(base / "mag3_small.h5", N_TRAIN, seed=0),
        "test": generate_small(base / "mag3_small_test.h5", N_TEST, seed=1),
    }


def trained_summary(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """One short real training run (regression head on; test file drawn with another seed), made once per
    session and cached on disk (several test modules ask for it)."""
    import json

    from morphnet.learning.train import train

    data = dataset_paths(tmp_path_factory)
    out = tmp_path_factory.getbasetemp() / "surrogate_run"
    done = out / "fixture_summary.json"
    if done.is_file():
        return json.loads(done.read_text())
    cfg = train_config(
        [
            f"data.path={data['train']}",
            f"data.test_path={data['test']}",
            "data.split=[0.9,0.1]",
            f"output_dir={out}",
            "trainer.max_epochs=15",
            "model.regression=projections_initial",
            "model.hidden=128",
            "data.batch_size=256",
            *QUIET,
        ]
    )
    with keep_threads():
        summary = train(cfg)
    done.write_text(json.dumps(summary, default=str))
    return json.loads(done.read_text())
