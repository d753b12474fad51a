"""The morphnet-simulate app: the file and its attributes, the figures, profile kinds, config errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import h5py
import pytest
import yaml

from morphnet.cli import simulate as simulate_app
from morphnet.util.files import OutputExistsError
from tests.conftest import compose_config as _cfg

SMALL = [
    "scene.robot.n_joints=8",
    "time.dt=0.004",
    "time.duration=0.4",
    "time.save_every=10",
    "progress=false",
]


def test_rotate_writes_the_motion_and_figures(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    summary = simulate_app.run(_cfg("simulate", [*SMALL, "strategies=[initial,distal]", "frames=4"]))
    assert summary["failed_rate"] == 0 and summary["steps"] == 100
    for name in (
        "motion_frames.png",
        "motion_counts.png",
        "motion_energy.png",
        "motion_tip.png",
        "motion.gif",
    ):
        assert (tmp_path / name).stat().st_size > 3000
    with h5py.File(tmp_path / "motion.h5") as f:
        assert f.attrs["format"] == "morphnet-simulate" and f.attrs["scene"] == "tip_magnet_planar"
        assert json.loads(f.attrs["actuation_names"]) == ["B_x", "B_z"]
        config = yaml.safe_load(f.attrs["config"])
        assert config["profile"]["frequency"] == 1.0 and config["time"]["dt"] == 0.004
        assert f["theta"].shape == (1, 11, 8, 1) and f["times"].shape == (11,)
        assert f["counts/initial"].shape == (1, 11) and f["changed/distal"].shape == (1, 11)
        assert f["status"][:].max() == 0


def test_step_and_path_profiles(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    off = [*SMALL, "plot=false", "format=npz"]
    step = simulate_app.run(_cfg("simulate", [*off, "profile.kind=step", "profile.after=[0.02, 0.0]"]))
    with pytest.raises(OutputExistsError, match=r"holds another run's results \(motion\.npz\)"):
        simulate_app.run(_cfg("simulate", [*off, "profile.kind=rotate"]))  # an earlier run's motion file
    path = simulate_app.run(
        _cfg(
            "simulate",
            [*off, "profile.kind=path", "path=ramp", "path.angle=150", "profile.time=0.2", "overwrite=true"],
        )
    )
    assert step["failed_rate"] == 0 and path["failed_rate"] == 0


def test_adaptive_steps(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """``time.adaptive=true``: the kept times of the fixed step, the step counts per kept time in the file."""
    monkeypatch.chdir(tmp_path)
    over = [*SMALL, "plot=false", "profile.kind=step", "profile.after=[0.02, 0.0]", "time.adaptive=true"]
    summary = simulate_app.run(_cfg("simulate", [*over, "time.rtol=1e-4"]))
    assert summary["failed_rate"] == 0 and summary["mean_steps"] > 0
    with h5py.File(tmp_path / "motion.h5") as f:
        assert f["times"].shape == (11,) and f["accepted"].shape == (1, 11) and f["accepted"][0, 0] == 0
        assert f["accepted"][0].sum() == summary["mean_steps"]


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (["time.dt=0"], "dt must be a positive"),
        (["time.adaptive=true", "time.rtol=0"], "rtol must be a positive"),
        (["time.h_min=1e-3", "time.h_max=1e-4"], "h_min"),
        (["damping.retardation=-1"], r"damping\.retardation must be finite and non-negative"),
        (["damping.fluid=honey"], r"damping\.fluid must be one of"),
        (["profile.kind=step"], r"profile\.after: missing value"),
        (["profile.kind=spin"], r"profile\.kind must be path, rotate or step"),
        (["+time.foo=1"], r"time\.foo: unknown key"),
        (["inertia.density=-5"], r"inertia\.density must be finite"),
        (["steps.n=2", "steps.random_before=true", "steps.before=[0.01,0]"], r"steps\.before must be null"),
        (["steps.n=2", "format=npz"], r"format: the step dataset is a morphnet HDF5 dataset"),
    ],
)
def test_config_errors_name_the_field(
    overrides: list[str], message: str, tmp_path: Path, monkeypatch
) -> None:
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ValueError, match=message):
        simulate_app.run(_cfg("simulate", [*SMALL, "plot=false", *overrides]))


def test_cfg_job_prints_the_config(tmp_path: Path) -> None:
    out = subprocess.run(
        [sys.executable, "-m", "morphnet.cli.simulate", "--cfg", "job", "profile.frequency=3"],
        cwd=tmp_path, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    cfg = yaml.safe_load(out.stdout)
    assert cfg["profile"]["frequency"] == 3 and cfg["scene"]["name"] == "tip_magnet_planar"


def test_step_dataset_mode(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """``steps.n > 0``: random field steps from rest, one row per step: the class after the motion, the
    transient classes, the settling time and the quasi-static class."""
    monkeypatch.chdir(tmp_path)
    summary = simulate_app.run(_cfg("simulate", [*SMALL, "steps.n=3", "steps.seed=1", "time.duration=0.2"]))
    assert summary["samples"] == 3 and summary["failed_rate"] == 0
    assert summary["settled_rate"] == 0  # the default steps.hold (0.25 s) is longer than the run
    with h5py.File(tmp_path / "steps.h5") as f:
        assert f.attrs["format"] == "morphnet-dataset" and f.attrs["kind"] == "steps" and f.attrs["seed"] == 1
        for key in (
            "labels/initial",
            "quasi_static/initial",
            "transient/initial",
            "settling_time",
            "actuation",
        ):
            assert f[key].shape[0] == 3
        assert (abs(f["actuation"][:]).max(axis=1) > 0).all()
