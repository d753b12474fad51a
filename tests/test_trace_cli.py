"""The morphnet-trace app (path presets, file input, outputs, config errors) and the hysteresis marking of
morphnet-classify."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest

from morphnet.cli import classify
from morphnet.cli import trace as trace_app
from tests.conftest import compose_config as _cfg

SMALL = ["scene.robot.n_joints=8", "hysteresis.nx=13", "hysteresis.ny=3"]


def test_rotate_writes_the_trace_and_figures(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    cfg = _cfg("trace", ["scene=tip_magnet_planar", "path.steps=72", "path.magnitude=0.02", *SMALL])
    summary = trace_app.run(cfg)
    assert summary["jumps"] == 2 and summary["converged_rate"] == 1.0
    for name in ("trace.png", "jumps.png", "hysteresis.png"):
        assert (tmp_path / name).stat().st_size > 5000
    with h5py.File(tmp_path / "trace.h5") as f:
        assert f.attrs["format"] == "morphnet-trace" and f.attrs["scene"] == "tip_magnet_planar"
        assert json.loads(f.attrs["actuation_names"]) == ["B_x", "B_z"]
        assert f["theta"].shape == (1, 145, 8, 1) and f["labels/initial"].shape == (1, 145)
        assert f["events/kind"][:].tolist() == [1, 1] and f["jumped"][:].sum() == 2
        assert f["hysteresis/coexist/initial"].shape == (3, 13)


def test_ramp_line_and_file_paths(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    off = ["plot=false", "hysteresis.enabled=false", "scene.robot.n_joints=6"]
    ramp = trace_app.run(_cfg("trace", ["path=ramp", "path.angle=180", "path.steps=20", *off]))
    assert ramp["steps"] == 41
    trace_app.run(
        _cfg("trace", ["path=line", "path.start=[0, 0.01]", "path.stop=[0.02, -0.01]", "format=npz", *off])
    )
    with np.load(tmp_path / "trace.npz") as z:
        assert z["path"].shape == (1, 101, 2) and "events/kind" in z
        assert json.loads(bytes(z["__attrs__"]).decode())["format"] == "morphnet-trace"
    u = np.zeros((2, 5, 2))
    u[:, :, 0] = np.linspace(0, 0.02, 5)
    np.save(tmp_path / "u.npy", u)
    summary = trace_app.run(  # the ramp's trace.h5 is replaced on request
        _cfg("trace", ["path=file", f"path.file={tmp_path / 'u.npy'}", "overwrite=true", *off])
    )
    assert summary["paths"] == 2 and summary["steps"] == 5


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (["path=line", "path.stop=[0, 1]"], r"missing value for path\.start"),
        (["path.kind=spiral"], r"path\.kind must be rotate, ramp, line or file"),
        (["+trace.foo=1"], r"trace\.foo: unknown key"),
        (["path=line", "path.start=[0]", "path.stop=[0, 0.01]"], r"path\.start must have 2 entries"),
        (["scene=tendon_spatial"], "has no uniform field"),
        (["format=mat"], "format must be h5 or npz"),
        (["path.steps=x"], r"path\.steps: expected an integer"),
    ],
)
def test_bad_config_is_one_clear_error(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, overrides: list[str], message: str
) -> None:
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ValueError, match=message):
        trace_app.run(_cfg("trace", [*overrides, "plot=false", "hysteresis.enabled=false"]))


def test_non_finite_path_file_names_the_field(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    u = np.zeros((4, 2))
    u[2, 1] = np.inf
    np.savetxt(tmp_path / "u.csv", u, delimiter=",", header="B_x,B_z", comments="")
    with pytest.raises(ValueError, match=r"path\.file: .*u\.csv, line 4: actuation B_z is not finite"):
        trace_app.run(
            _cfg("trace", ["path=file", f"path.file={tmp_path / 'u.csv'}", "hysteresis.enabled=false"])
        )


def test_classify_marks_the_hysteresis_region(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    cfg = _cfg(
        "classify",
        [
            "grid.nx=13",
            "grid.ny=3",
            "n_shapes=4",
            "scene.robot.n_joints=8",
            "sphere.resolution=12",
            "strategies=[initial]",
            "hysteresis.enabled=true",
        ],
    )
    written = classify.run(cfg)
    assert Path(written["class_map_initial"]).stat().st_size > 5000


def test_bench_trace_suite_reports_throughput_and_fold_error(tmp_path: Path) -> None:
    from morphnet.bench import trace as bench

    cfg = {
        "n_paths": 4,
        "steps": 24,
        "batches": [2],
        "repeats": 1,
        "solve_subset": 20,
        "betas": [2.0],
        "fold_steps": 90,
    }
    report = bench.run(cfg, tmp_path, False, lambda _line: None)
    assert [r["paths"] for r in report.data["batches"]] == [2, 4]
    for row in report.data["batches"]:  # the compiled loop against backend=torch on the same paths
        assert row["same_status"] and row["same_events"] and row["max_theta_difference"] <= 1e-10
        assert row["torch_us_per_path_step"] > 0 and row["speedup"] > 0
    assert report.data["folds"][0]["folds"] == 2 and report.data["folds"][0]["max_error_steps"] < 1e-6
    assert report.figures[0].stat().st_size > 5000 and "fold location" in report.markdown.lower()
