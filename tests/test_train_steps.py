"""Surrogates of actuation steps: a morphnet-simulate step dataset is a morphnet dataset whose inputs are the
actuations before and after the step; morphnet-train learns the class after the motion from it, the checkpoint
records the input layout, and static and step checkpoints refuse each other's inputs naming the field."""

from __future__ import annotations

import functools
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from morphnet.data import read_arrays, read_attrs
from tests.conftest import compose_config, small_scene
from tests.test_surrogate_helpers import QUIET, keep_threads, train_config

predict_cfg = functools.partial(compose_config, "predict")

STEPS = [
    "scene.robot.n_joints=8",
    "time.dt=0.004",
    "time.duration=0.4",
    "time.save_every=5",
    "damping.retardation=0.05",
    "progress=false",
    "steps.n=96",
    "steps.random_before=true",
    "steps.hold=0.1",
    "strategies=[initial,distal]",
]


@pytest.fixture(scope="module")
def step_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """96 random steps between random fields, tip magnet, 8 joints, well damped (a few seconds)."""
    import os

    from morphnet.cli import simulate as simulate_app

    out = tmp_path_factory.mktemp("steps")
    cwd = Path.cwd()
    os.chdir(out)
    try:
        simulate_app.run(compose_config("simulate", STEPS))
    finally:
        os.chdir(cwd)
    return out / "steps.h5"


def _train(data: Path, out: Path, *extra: str) -> dict[str, Any]:
    from morphnet.learning.train import train

    cfg = train_config(
        [f"data.path={data}", f"output_dir={out}", "trainer.max_epochs=2", "model.hidden=32", "plots=false",
         "data.batch_size=32", *extra, *QUIET]
    )  # fmt: skip
    with keep_threads():
        return train(cfg)


@pytest.fixture(scope="module")
def step_run(step_file: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    return _train(step_file, tmp_path_factory.mktemp("step_run"), "model.regression=settling_time")


@pytest.fixture(scope="module")
def static_run(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """A static surrogate of the same scene (tip magnet, 8 joints): 256 generated equilibria."""
    from morphnet.datagen import GenerateConfig, generate

    base = tmp_path_factory.mktemp("static")
    cfg = GenerateConfig.from_dict(
        {"scene": small_scene("tip_magnet_planar"), "solver": {"method": "direct"}, "n_samples": 256,
         "seed": 0, "out": str(base / "static.h5"), "progress": False,
         "labeller": {"strategies": ["initial", "distal"]}}
    )  # fmt: skip
    generate(cfg, echo=lambda _: None)
    return {"data": base / "static.h5", **_train(base / "static.h5", base / "run")}


def test_the_step_file_is_a_dataset_with_two_inputs(step_file: Path) -> None:
    attrs = read_attrs(step_file)  # validated like any morphnet dataset
    assert attrs["kind"] == "steps" and attrs["inputs"] == ["actuation_before", "actuation"]
    assert attrs["num_shards"] == 1 and attrs["n_samples"] == 96 and attrs["physics_hash"]
    assert set(attrs["identity"]) == {"scene", "solver", "labels", "dynamics"}
    assert attrs["identity"]["dynamics"]["dt"] == 0.004
    a = read_arrays(step_file)
    assert not np.allclose(a["actuation_before"], a["actuation"])  # the start of each step, not its end
    for s in ("initial", "distal"):
        for name in ("labels", "margins", "ambiguous", "quasi_static", "static", "start", "transient"):
            assert a[f"{name}/{s}"].shape == (96,)
    assert a["theta"].shape == (96, 8, 1) and a["converged"].any()
    # settled: inside the band for steps.hold = 0.1 s before the end of the 0.4 s run (else NaN, unconverged)
    st, ok = a["settling_time"], a["converged"]
    assert np.array_equal(np.isfinite(st), ok) and (st[ok] <= 0.4 - 0.1 + 1e-9).all() and not ok.all()
    # the start class is the class of the static equilibrium at the start field (the motion begins at rest)
    from morphnet.morphology.morse import describe
    from morphnet.physics.scene import Scene

    scene = Scene.from_config(small_scene("tip_magnet_planar"))
    start = describe(scene.solve(a["actuation_before"]).tangents, "initial").count.numpy()
    assert np.array_equal(start, a["start/initial"])


def test_train_on_steps_records_the_inputs_and_predicts(step_run: dict[str, Any], step_file: Path) -> None:
    from morphnet.learning.surrogate import Surrogate

    sur = Surrogate.load(step_run["surrogate"])
    assert sur.input_fields == ["actuation_before", "actuation"]
    assert sur.actuation_names == ["B_x_before", "B_z_before", "B_x", "B_z"]
    assert (
        sur.metadata["inputs"]["scene_actuation"] == ["B_x", "B_z"]
        and sur.metadata["data"]["kind"] == "steps"
    )
    assert len(sur.domain.low) == 4 and sur.domain.field_columns == (2, 3)
    a = read_arrays(step_file, ["actuation_before", "actuation"])
    u = np.concatenate([a["actuation_before"], a["actuation"]], axis=1)
    pred = sur.predict(u)
    assert pred.classes["initial"].shape == (96,) and bool(pred.in_domain.any())
    assert pred.regression_name == "settling_time" and pred.regression.shape == (96, 1)  # seconds
    assert step_run["test"]["regression"]["name"] == "settling_time"
    with pytest.raises(ValueError, match=r"shape \(B, 4\) for actuation \['B_x_before'"):
        sur.predict(a["actuation"])
    # the test metrics compare with the dataset's baselines: the quasi-static and the static class
    test = step_run["test"]["initial"]
    assert set(test["baselines"]) == {"quasi_static", "static"}
    assert 0 <= test["baselines"]["static"]["differs"] <= 1
    # no exact fallback or verification: the static solver does not compute the class after a motion
    with pytest.raises(ValueError, match="predicts the class after an actuation step"):
        sur.predict(u, fallback="exact", error_rate=0.0)


def test_predict_cli_on_a_step_file(step_run: dict[str, Any], step_file: Path, capsys) -> None:
    from morphnet.cli.predict import run

    summary = run(predict_cfg([f"ckpt={step_run['surrogate']}", f"input={step_file}", "max_rows=3"]))
    assert summary["n"] == 96 and set(summary["stored_agreement"]) == {"initial", "distal"}
    assert "B_x_before" in capsys.readouterr().out
    with pytest.raises(ValueError, match="predicts the class after an actuation step"):
        run(predict_cfg([f"ckpt={step_run['surrogate']}", f"input={step_file}", "verify=true"]))


def test_static_and_step_checkpoints_refuse_each_others_inputs(
    static_run: dict[str, Any], step_run: dict[str, Any], step_file: Path
) -> None:
    from morphnet.cli.predict import run
    from morphnet.learning.surrogate import SceneMismatchError

    with pytest.raises(
        SceneMismatchError, match=r"inputs actuation_before, actuation, .* reads actuation \("
    ):
        run(predict_cfg([f"ckpt={static_run['surrogate']}", f"input={step_file}"]))
    with pytest.raises(SceneMismatchError, match=r"inputs actuation, .* reads actuation_before, actuation"):
        run(predict_cfg([f"ckpt={step_run['surrogate']}", f"input={static_run['data']}"]))
    # the command line: one line naming the field
    out = subprocess.run(
        [sys.executable, "-m", "morphnet.cli.predict", f"ckpt={static_run['surrogate']}",
         f"input={step_file}", f"hydra.run.dir={step_file.parent}"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    lines = out.stderr.strip().splitlines()
    assert out.returncode != 0 and len(lines) == 1 and lines[0].startswith("morphnet-predict: error:")
    assert "actuation_before" in lines[0]


def test_input_fields_select_and_refuse(step_file: Path, tmp_path: Path) -> None:
    """``data.input_fields=[actuation]`` trains on the actuation after the step only (the static layout on
    the dynamic labels); a field the file does not declare is refused naming the key; ``--cfg job``
    shows the key."""
    from morphnet.learning.datamodule import MorphDataModule

    meta = MorphDataModule({"path": str(step_file), "input_fields": ["actuation"]}).metadata()
    assert meta["actuation_names"] == ["B_x", "B_z"] and meta["inputs"]["fields"] == ["actuation"]
    from morphnet.learning.net import build_net, make_spec
    from morphnet.learning.surrogate import Surrogate

    spec = make_spec(actuation_names=meta["actuation_names"], strategies=meta["strategies"],
                     num_classes=meta["num_classes"], hidden=8, depth=1)  # fmt: skip
    after_only = Surrogate(build_net({**meta, "spec": spec}), {**meta, "spec": spec})
    with pytest.raises(ValueError, match="predicts the class after an actuation step"):
        after_only.exact(np.zeros((1, 2)))  # its labels are still the class after the motion
    with pytest.raises(ValueError, match=r"data\.input_fields: 'actuation_after' is not an input of"):
        MorphDataModule({"path": str(step_file), "input_fields": ["actuation_after"]}).metadata()
    with pytest.raises(ValueError, match=r"data\.input_fields: must be null with data\.inputs=points"):
        MorphDataModule({"path": str(step_file), "inputs": "points", "input_fields": ["actuation"]})
    out = subprocess.run(
        [sys.executable, "-m", "morphnet.cli.train", "--cfg", "job", "data.path=x.h5",
         "data.input_fields=[actuation_before,actuation]"],
        capture_output=True, text=True, timeout=120, cwd=tmp_path,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert "input_fields:\n  - actuation_before\n  - actuation" in out.stdout
