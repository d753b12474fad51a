"""Identity is physics, not a name: datasets, checkpoints and calibrations record the physics identity of
their scene, solver and labeller; training with a test file, calibrating, predicting (``scene=``, an
``.h5`` input) and ``Surrogate.load(..., scene=...)`` refuse other physics naming the first differing field
(``allow_mismatch`` accepts it, reported); files and checkpoints written before the identity are compared
through what they record. And bit-for-bit: the solver's results do not depend on the torch thread count."""

from __future__ import annotations

import functools
import json
import shutil
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest
import torch

from morphnet.data import read_arrays, read_attrs
from morphnet.learning.checkpoint import CheckpointError
from morphnet.learning.datamodule import MorphDataModule
from morphnet.learning.surrogate import SceneMismatchError, Surrogate
from morphnet.morphology.identity import (
    LABEL_VERSION,
    identity_attrs,
    physics_identity,
    recorded_identity,
)
from morphnet.physics.config import load_scene_config
from morphnet.physics.equilibrium import SolverOptions
from morphnet.physics.identity import (
    PhysicsMismatchError,
    first_difference,
    identity_hash,
    scene_identity,
)
from morphnet.physics.scene import Scene
from tests.conftest import compose_config, small_scene

predict_cfg = functools.partial(compose_config, "predict")

IDENTITY_ATTRS = ("identity", "scene_hash", "physics_hash")


def _generate(out: Path, scene: dict[str, Any], n: int = 200, seed: int = 5) -> Path:
    from morphnet.datagen import GenerateConfig, generate

    cfg = {"scene": scene, "solver": {"method": "direct"}, "n_samples": n, "seed": seed, "out": str(out)}
    generate(GenerateConfig.from_dict({**cfg, "progress": False, "block_size": 256}), echo=lambda _: None)
    return out


def _stiffer() -> dict[str, Any]:
    """The fixtures' small mag3_planar robot (8 joints) with twice the Young's modulus, same name."""
    cfg = small_scene()
    cfg["robot"]["youngs_modulus"] = 2.0e6
    return cfg


@pytest.fixture(scope="module")
def other(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Small files of other physics than the surrogate fixtures': a stiffer robot under the same scene
    name, and tip_magnet_planar (the same actuation names B_x, B_z)."""
    base = tmp_path_factory.mktemp("identity")
    return {
        "stiffer": _generate(base / "stiffer.h5", _stiffer()),
        "tip": _generate(base / "tip.h5", small_scene("tip_magnet_planar"), n=64),
    }


def _strip_identity(src: Path, dst: Path) -> Path:
    """A copy of a dataset as written before physics identities were recorded."""
    shutil.copy(src, dst)
    with h5py.File(dst, "r+") as f:
        for key in IDENTITY_ATTRS:
            del f.attrs[key]
    return dst


# ------------------------------------------------------------------------------------------ the hash
def test_identity_is_physics_not_a_name() -> None:
    base = small_scene()
    here = {"scene": scene_identity(Scene.from_config(base))}
    renamed = {**base, "name": "my_robot", "description": "another label"}
    assert identity_hash({"scene": scene_identity(Scene.from_config(renamed))}) == identity_hash(here)
    # the same magnet at s instead of s_rel, the same modulus written as an integer: the same physics
    same = small_scene()
    same["magnets"][2] = {**same["magnets"][2], "s": 0.05}
    del same["magnets"][2]["s_rel"]
    same["robot"]["youngs_modulus"] = 1000000
    assert identity_hash({"scene": scene_identity(Scene.from_config(same))}) == identity_hash(here)

    stiffer = {"scene": scene_identity(Scene.from_config(_stiffer()))}
    assert identity_hash(stiffer) != identity_hash(here)
    assert (
        first_difference(here, stiffer, "in the checkpoint", "here")
        == "scene.robot.youngs_modulus: 1000000 in the checkpoint, 2000000 here"
    )
    finer = {"scene": scene_identity(Scene.from_config(small_scene(n=12)))}
    assert first_difference(here, finer).startswith("scene.robot.n_joints: 8 recorded, 12 here")
    tip = {"scene": scene_identity(Scene.from_config(small_scene("tip_magnet_planar")))}
    assert first_difference(here, tip).startswith("scene.magnets (entries): 3 recorded, 1 here")
    # every load parameter and the solver settings are part of the whole identity
    bound = small_scene()
    bound["loads"][0]["max_magnitude"] = 0.05
    assert first_difference(here, {"scene": scene_identity(Scene.from_config(bound))}).startswith(
        "scene.loads[0].max_magnitude: 0.08 recorded, 0.05 here"
    )
    scene = Scene.from_config(base)
    a = physics_identity(scene, SolverOptions(method="direct"))
    b = physics_identity(scene, SolverOptions(method="direct", tol=1e-12))
    assert first_difference(a, b) == "solver.tol: 1e-10 recorded, 1e-12 here"
    assert a["labels"] == {"version": LABEL_VERSION, "tol": 1e-6, "n_directions": 1000}
    assert set(identity_attrs(a)) == set(IDENTITY_ATTRS)


def test_dataset_records_its_identity(surrogate_data) -> None:
    attrs = read_attrs(surrogate_data["train"])
    scene = Scene.from_config(small_scene())
    identity = physics_identity(scene, SolverOptions.from_mapping({"method": "direct"}))
    assert attrs["scene_hash"] == identity_hash({"scene": identity["scene"]})
    assert attrs["physics_hash"] == identity_hash(identity)
    assert attrs["identity"]["scene"]["robot"]["youngs_modulus"] == 1e6  # readable, decoded by the reader
    rec = recorded_identity(attrs)
    assert rec.how == "recorded" and rec.physics_hash == attrs["physics_hash"]
    # the identity is not part of the content hash: the test file (another seed) has the same physics
    test = read_attrs(surrogate_data["test"])
    assert test["physics_hash"] == attrs["physics_hash"] and test["config_hash"] != attrs["config_hash"]


# ------------------------------------------------------------------------------------------ training data
def _datamodule(train: Path, test: Path, **extra: Any) -> MorphDataModule:
    return MorphDataModule({"path": str(train), "test_path": str(test), "split": [0.9, 0.1], **extra})


def test_test_file_of_another_robot_is_refused(surrogate_data, other) -> None:
    dm = _datamodule(surrogate_data["train"], other["stiffer"])
    with pytest.raises(PhysicsMismatchError) as err:
        dm.load()
    msg = str(err.value)
    assert "\n" not in msg and "data.test_path" in msg and "allow_mismatch=true" in msg
    assert "scene.robot.youngs_modulus: 2000000 in data.test_path, 1000000 in data.path" in msg

    dm = _datamodule(surrogate_data["train"], other["stiffer"], allow_mismatch=True)
    data = dm.metadata()["data"]
    assert data["allow_mismatch"] is True
    (note,) = data["identity_notes"]
    assert "accepted with allow_mismatch=true" in note and "youngs_modulus" in note
    assert data["test_physics_hash"] == read_attrs(other["stiffer"])["physics_hash"]

    same = _datamodule(surrogate_data["train"], surrogate_data["test"]).metadata()
    assert same["data"]["identity_notes"] == [] and same["identity"]["labels"]["version"] == LABEL_VERSION
    assert same["physics_hash"] == read_attrs(surrogate_data["train"])["physics_hash"]


def test_files_before_the_identity_are_compared_through_their_config(surrogate_data, other, tmp_path) -> None:
    old_train = _strip_identity(surrogate_data["train"], tmp_path / "old_train.h5")
    old_stiffer = _strip_identity(other["stiffer"], tmp_path / "old_stiffer.h5")
    assert not set(IDENTITY_ATTRS) & set(read_attrs(old_train))
    rec = recorded_identity(read_attrs(old_train))
    assert rec.how == "recomputed" and rec.scene_hash == read_attrs(surrogate_data["train"])["scene_hash"]
    assert rec.identity is not None and rec.identity["labels"]["version"] == 1  # the labelling of that time
    assert rec.identity["solver"] == read_attrs(surrogate_data["train"])["identity"]["solver"]
    with pytest.raises(PhysicsMismatchError, match=r"youngs_modulus: 2000000 in data\.test_path") as err:
        _datamodule(old_train, old_stiffer).load()
    assert "recomputed from its recorded config" in str(err.value)
    # labelled before the identity, its labels are not today's ("max" changed): a new test file is refused
    with pytest.raises(PhysicsMismatchError, match=r"labels\.version: 2 in data\.test_path, 1 in data\.path"):
        _datamodule(old_train, surrogate_data["test"]).load()
    old_test = _strip_identity(surrogate_data["test"], tmp_path / "old_test.h5")
    meta = _datamodule(old_train, old_test).metadata()
    assert any("written before physics identities" in n for n in meta["data"]["identity_notes"])
    assert meta["physics_hash"] == rec.physics_hash


# ------------------------------------------------------------------------------------------ checkpoints
def test_checkpoint_records_the_identity_and_refuses_another_scene(trained_run, other) -> None:
    ckpt = trained_run["surrogate"]
    sur = Surrogate.load(ckpt, scene=small_scene())  # its own physics: accepted
    assert sur.notes == [] and sur.identity.how == "recorded"
    assert trained_run["physics_hash"] == sur.physics_hash and trained_run["identity_notes"] == []
    assert sur.calibration is not None and sur.calibration.physics_hash == sur.physics_hash
    assert Surrogate.load(trained_run["best_checkpoint"]).physics_hash == sur.physics_hash  # Lightning .ckpt

    # tip_magnet_planar has the same actuation names: refused by its physics, naming the field
    with pytest.raises(SceneMismatchError) as err:
        Surrogate.load(ckpt, scene=small_scene("tip_magnet_planar"))
    msg = str(err.value)
    assert "\n" not in msg and "scene.magnets (entries): 3 in the checkpoint, 1 here" in msg
    with pytest.raises(SceneMismatchError, match=r"scene\.robot.youngs_modulus: 1000000 in the checkpoint"):
        Surrogate.load(ckpt, scene=_stiffer())
    with pytest.raises(SceneMismatchError, match=r"scene\.robot.n_joints: 8 in the checkpoint, 20 here"):
        Surrogate.load(ckpt, scene="mag3_planar")
    allowed = Surrogate.load(ckpt, scene=Scene.from_config(_stiffer()), allow_mismatch=True)
    (note,) = allowed.notes
    assert "accepted with allow_mismatch=true" in note and "youngs_modulus" in note
    # data of other physics: refused, also the stiffer robot under the same scene name
    with pytest.raises(SceneMismatchError, match=r"youngs_modulus: 2000000 in stiffer\.h5, 1000000 in the"):
        sur.check_data(other["stiffer"])
    assert sur.check_data(read_attrs(other["tip"]), allow_mismatch=True) is not None
    # exact solves with another scene are checked the same way
    with pytest.raises(SceneMismatchError, match=r"youngs_modulus"):
        sur.exact(np.zeros((1, 2)), scene=_stiffer())


def test_calibration_records_and_checks_its_data(trained_run, other, tmp_path) -> None:
    sur = Surrogate.load(trained_run["surrogate"])
    data = read_arrays(other["stiffer"], ["actuation", *(f"labels/{s}" for s in sur.strategies)])
    labels = {s: data[f"labels/{s}"] for s in sur.strategies}
    attrs = read_attrs(other["stiffer"])
    with pytest.raises(SceneMismatchError, match=r"calibration data .*youngs_modulus: 2000000"):
        sur.calibrate(data["actuation"], labels, source="stiffer.h5", identity=attrs)
    cal = sur.calibrate(data["actuation"], labels, source="stiffer.h5", identity=attrs, allow_mismatch=True)
    assert cal.physics_hash == attrs["physics_hash"] and "youngs_modulus" in (cal.mismatch or "")
    again = Surrogate.load(sur.save(tmp_path / "transfer.pt"))
    assert again.calibration is not None and again.calibration.mismatch == cal.mismatch
    assert any(n.startswith("calibration: ") for n in again.notes)
    # a calibration of other physics that does not say it was accepted is refused on loading
    cal.mismatch = None
    with pytest.raises(CheckpointError, match=r"calibration was made on data of other physics"):
        Surrogate.load(sur.save(tmp_path / "tampered.pt"))


def test_checkpoints_before_the_identity_still_load(trained_run, tmp_path) -> None:
    sur = Surrogate.load(trained_run["surrogate"])
    for key in IDENTITY_ATTRS:
        sur.metadata.pop(key)
    assert sur.calibration is not None
    sur.calibration.physics_hash = None  # calibrations before the identity did not record it either
    old = Surrogate.load(sur.save(tmp_path / "old.pt"), scene=small_scene())
    assert old.identity.how == "recomputed"
    assert old.scene_hash == Surrogate.load(trained_run["surrogate"]).scene_hash
    assert any("recomputed from its recorded config" in n for n in old.notes)
    with pytest.raises(SceneMismatchError, match=r"youngs_modulus"):
        Surrogate.load(tmp_path / "old.pt", scene=_stiffer())
    sur.metadata.pop("scene_config")  # no scene config either: only the actuation names are compared
    older = Surrogate.load(sur.save(tmp_path / "older.pt"), scene=_stiffer())
    assert older.identity.how == "unknown"
    assert any("only its scene name and actuation" in n for n in older.notes)


# ------------------------------------------------------------------------------------------ morphnet-predict
def test_predict_refuses_other_physics(trained_run, other, capsys) -> None:
    from morphnet.cli.predict import run

    ckpt = trained_run["surrogate"]
    tip = "scene=tip_magnet_planar", "scene.robot.n_joints=8"
    with pytest.raises(SceneMismatchError, match=r"scene.magnets \(entries\): 3 in the checkpoint, 1 here"):
        run(predict_cfg([f"ckpt={ckpt}", f"input={other['tip']}", *tip]))
    with pytest.raises(SceneMismatchError, match=r"tip.h5 for the surrogate checkpoint .* scene.magnets"):
        run(predict_cfg([f"ckpt={ckpt}", f"input={other['tip']}"]))
    with pytest.raises(SceneMismatchError, match=r"youngs_modulus: 2000000 in stiffer\.h5"):
        run(predict_cfg([f"ckpt={ckpt}", f"input={other['stiffer']}"]))
    capsys.readouterr()
    summary = run(predict_cfg([f"ckpt={ckpt}", f"input={other['tip']}", *tip, "allow_mismatch=true"]))
    assert summary["n"] == 64 and len(summary["identity_notes"]) == 2
    assert all("allow_mismatch=true" in n for n in summary["identity_notes"])
    assert "warning: surrogate checkpoint" in capsys.readouterr().out
    own_scene = ["scene=mag3_planar", "scene.robot.n_joints=8", "verify=true", "verify_max=4"]
    own = run(predict_cfg([f"ckpt={ckpt}", f"input={other['stiffer']}", *own_scene, "allow_mismatch=true"]))
    assert own["verify"]["n"] == 4 and len(own["identity_notes"]) == 1  # only the input differs


# ------------------------------------------------------------------------------------------ threads
def _solve(scene: Scene, u: np.ndarray, threads: int) -> Any:
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        return scene.solve(u)
    finally:
        torch.set_num_threads(before)


@pytest.mark.parametrize("name", ["mag3_spatial", "mag3_planar"])
def test_results_do_not_depend_on_the_thread_count(name: str) -> None:
    """Rows of a batch that, before LAPACK ran on one thread, changed theta (≤ 3e-16) and residual with
    threads=2 (mag3_spatial: the eigensolver of the indefinite samples)."""
    scene = Scene.from_config(load_scene_config(name))
    lo, hi = scene.bounds
    u = np.random.default_rng(0).uniform(lo, hi, size=(600, scene.actuation_dim))[[0, 1, 3, 5]]
    one, two = _solve(scene, u, 1), _solve(scene, u, 2)
    for field in ("theta", "positions", "residual", "energy", "min_eigenvalue", "status", "iterations"):
        a, b = getattr(one, field), getattr(two, field)
        assert torch.equal(a, b) or (a.is_floating_point() and torch.equal(a.isnan(), b.isnan())), field
    assert torch.get_num_threads() >= 1


def test_json_identity_round_trip(surrogate_data) -> None:
    """The identity attribute is JSON text in the file (readable with plain h5py)."""
    with h5py.File(surrogate_data["train"], "r") as f:
        text = f.attrs["identity"]
    data = json.loads(text if isinstance(text, str) else text.decode())
    assert list(data) == ["scene", "solver", "labels"] and data["solver"]["method"] == "direct"


# ------------------------------------------------------------------------------------------ trace inputs
def test_trace_path_files_are_checked_by_physics(other, tmp_path) -> None:
    import yaml

    from morphnet.data.arrays import save_arrays
    from morphnet.tracing.output import trace_attrs
    from morphnet.tracing.paths import PathConfig, build_path, read_path

    own = small_scene()
    scene = Scene.from_config(own)
    trace_file = tmp_path / "t.h5"
    save_arrays(
        trace_file, {"path": np.zeros((1, 3, 2))}, trace_attrs(scene, ["initial"], yaml.safe_dump({}))
    )
    assert read_attrs_h5(trace_file)["scene_hash"] == identity_hash({"scene": scene_identity(scene)})
    renamed = {**own, "name": "my_robot"}  # the same physics under another name: accepted
    assert read_path(trace_file, Scene.from_config(renamed), scene_config=renamed).shape == (1, 3, 2)
    with pytest.raises(PhysicsMismatchError, match=r"scene\.robot\.youngs_modulus: 1000000 in the file"):
        read_path(trace_file, Scene.from_config(_stiffer()))
    # a dataset of a stiffer robot under the same scene name, as a path file
    with pytest.raises(ValueError, match=r"youngs_modulus"):
        read_path(other["stiffer"], scene, scene_config=own)
    notes: list[str] = []
    cfg = PathConfig(kind="file", file=str(other["stiffer"]), steps=1, back=False, allow_mismatch=True)
    p, _, _ = build_path(scene, cfg, scene_config=own, notes=notes)
    assert p.shape == (1, 200, 2)
    (note,) = notes
    assert "accepted with allow_mismatch=true" in note and "youngs_modulus: 2000000 in the file" in note


def read_attrs_h5(path: Path) -> dict[str, Any]:
    with h5py.File(path, "r") as f:
        return dict(f.attrs)
