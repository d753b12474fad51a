"""Surrogates on noisy-measurement inputs (data.inputs=points): the data module's simulated measurements,
a short real training run, and classifying measured points directly."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from morphnet.morphology import morse
from morphnet.morphology.measurements import synthetic
from morphnet.physics.scene import Scene
from tests.conftest import N_JOINTS, small_scene
from tests.test_surrogate_helpers import QUIET, train_config


def test_datamodule_points_inputs(surrogate_data) -> None:
    from morphnet.data import read_arrays
    from morphnet.learning.datamodule import MorphDataModule

    base = {
        "path": str(surrogate_data["train"]),
        "inputs": "points",
        "points": {"features": 10, "noise": 0.0},
    }
    dm = MorphDataModule(base)
    meta = dm.metadata()
    assert meta["actuation_names"][:4] == ["x_0", "z_0", "x_1", "z_1"] and len(meta["actuation_names"]) == 20
    assert meta["inputs"]["kind"] == "points" and meta["inputs"]["scene_actuation"] == ["B_x", "B_z"]
    train = dm.split("train")
    assert train["u"].shape == (meta["data"]["n_train"], 20)
    # without noise the features are the resampled centreline: the tip feature is the tip position / L
    scene = Scene.from_config(small_scene())
    theta = torch.as_tensor(read_arrays(surrogate_data["train"], ["theta"])["theta"], dtype=torch.float64)
    tip = scene.pose(theta[dm._rows["train"]]).points[:, -1]
    assert torch.allclose(train["u"][:, -2:].double(), tip[:, [0, 2]], atol=1e-5)
    noisy = MorphDataModule({**base, "points": {"features": 10, "noise": 0.01}})
    again = MorphDataModule({**base, "points": {"features": 10, "noise": 0.01}})
    assert torch.equal(noisy.split("train")["u"], again.split("train")["u"])  # seeded
    assert not torch.equal(noisy.split("train")["u"], train["u"])


@pytest.mark.parametrize(
    ("data", "match"),
    [
        ({"inputs": "pixels"}, r"data\.inputs: one of"),
        ({"inputs": "points", "points": {"nosie": 0.1}}, r"data\.points\.nosie: unknown key"),
        ({"inputs": "points", "points": {"coverage": 0.0}}, r"data\.points: coverage must lie in"),
        ({"inputs": "points", "in_memory": False}, r"data\.inputs=points needs data\.in_memory=true"),
    ],
)
def test_points_config_errors_name_the_key(data, match) -> None:
    from morphnet.learning.datamodule import DataConfig

    with pytest.raises(ValueError, match=match):
        DataConfig.from_mapping({"path": "x.h5", **data})


def test_a_surrogate_classifies_measured_points(surrogate_data, tmp_path, restore_threads) -> None:
    from morphnet.learning.surrogate import Surrogate
    from morphnet.learning.train import train
    from morphnet.sensing import classify_points

    cfg = train_config(
        [
            f"data.path={surrogate_data['train']}",
            f"data.test_path={surrogate_data['test']}",
            "data.split=[0.9,0.1]",
            "data.inputs=points",
            "data.points.noise=0.003",
            f"output_dir={tmp_path}",
            "trainer.max_epochs=12",
            "model.hidden=96",
            "data.batch_size=128",
            "plots=false",
            *QUIET,
        ]
    )
    summary = train(cfg)
    test = summary["test"]
    assert test["initial"]["accuracy"] > test["initial"]["majority_accuracy"] + 0.1
    assert test["initial"]["accuracy"] > 0.85
    sur = Surrogate.load(summary["surrogate"])
    assert sur.metadata["inputs"]["kind"] == "points" and sur.metadata["inputs"]["noise"] == 0.003
    # fresh shapes, measured (another noise draw and other arc lengths), classified directly
    scene = Scene.from_config(small_scene())
    assert scene.n_joints == N_JOINTS
    rng = np.random.default_rng(11)
    angle, magnitude = rng.uniform(-np.pi, np.pi, 300), 0.08 * np.sqrt(rng.uniform(size=300))
    eq = scene.solve(np.stack([magnitude * np.sin(angle), magnitude * np.cos(angle)], 1))
    m = synthetic(eq.positions, 40, 0.003 * scene.length, torch.Generator().manual_seed(12))
    pred = classify_points(sur, m.points)
    truth = morse.describe(eq.tangents, "initial").count
    assert float((pred.classes["initial"] == truth).double().mean()) > 0.85
    with pytest.raises(ValueError, match="trained on actuations"):
        classify_points(
            Surrogate.load(summary["surrogate"]).__class__(sur.net, {**sur.metadata, "inputs": None}),
            m.points,
        )
