"""The morphnet-measure app: csv/npy/h5 input, the written labels, fitted actuation and figure, and one
clear error for bad input or configuration."""

from __future__ import annotations

import functools
import json
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from morphnet.cli import measure
from morphnet.morphology import morse
from morphnet.morphology.measurements import synthetic
from morphnet.physics.scene import Scene
from tests.conftest import compose_config

SIGMA = 2.5e-4
FAST = ["fit.pool=64", "strategies=[initial,distal]"]


_cfg = functools.partial(compose_config, "measure")


@pytest.fixture(scope="module")
def measured(tmp_path_factory: pytest.TempPathFactory) -> dict[str, object]:
    """Three measured mag3_planar shapes (the last two cover fewer points) in every input format."""
    base = tmp_path_factory.mktemp("measure")
    scene = Scene.from_config("mag3_planar")
    u = np.array([[0.03, -0.05], [0.06, 0.02], [-0.04, -0.06]])
    eq = scene.solve(u)
    points = synthetic(eq.positions, 30, SIGMA, torch.Generator().manual_seed(0)).points.numpy()
    np.save(base / "one.npy", points[0])
    rows = [f"{b},{x},{y},{z}" for b in range(3) for x, y, z in points[b, : 30 - 5 * b]]
    (base / "many.csv").write_text("curve,x,y,z\n" + "\n".join(rows) + "\n")
    mask = np.ones((3, 30), dtype=bool)
    mask[1, ::4] = False
    holes = points.copy()
    holes[~mask] = np.nan
    with h5py.File(base / "scan.h5", "w") as f:
        f["points"], f["mask"] = holes, mask
    return {"dir": base, "u": u, "points": points, "mask": mask, "tangents": eq.tangents}


def test_csv_input_writes_labels_fit_and_figure(measured, tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    summary = measure.run(_cfg([f"input={measured['dir'] / 'many.csv'}", f"noise={SIGMA}", *FAST]))
    assert summary["curves"] == 3 and summary["converged_rate"] == 1.0
    assert (tmp_path / "measure.png").stat().st_size > 10_000
    out = json.loads((tmp_path / "measure.json").read_text())
    assert out["format"] == "morphnet-measure" and out["scene"] == "mag3_planar"
    exact = morse.describe(measured["tangents"], "initial").count
    for b, rec in enumerate(out["curves"]):
        fit = rec["fit"]
        u, std = np.array(list(fit["params"].values())), np.array(list(fit["std"].values()))
        assert np.all(np.abs(u - measured["u"][b]) < 5 * std)  # within 5 σ of the truth
        assert rec["labels"]["initial"]["fitted"]["count"] == int(exact[b])
        assert set(rec["labels"]) == {"initial", "distal"} and fit["status"] == "converged"
    with h5py.File(tmp_path / "measure.h5") as f:
        assert f.attrs["format"] == "morphnet-measure" and json.loads(f.attrs["names"]) == ["B_x", "B_z"]
        assert f["positions"].shape == (3, 22, 3) and f["points/critical/initial"].shape == (3, 30)
        assert not f["points/critical/initial"][2, 20:].any()  # the padding of the shorter curve


def test_npy_and_h5_inputs(measured, tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    one = measure.run(_cfg([f"input={measured['dir'] / 'one.npy'}", f"noise={SIGMA}", "plot=false", *FAST]))
    assert one["curves"] == 1
    h5 = measure.run(
        _cfg([f"input={measured['dir'] / 'scan.h5'}", f"noise={SIGMA}", "plot_index=1", "out=scan", *FAST])
    )
    assert h5["curves"] == 3 and (tmp_path / "scan.png").is_file()
    points, mask = measure.read_points(str(measured["dir"] / "scan.h5"))
    assert np.array_equal(mask, measured["mask"]) and np.isnan(points[~mask]).all()


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ([], r"missing value for input, noise"),
        (["input=x.npy"], r"missing value for noise"),
        (["input=nowhere.npy", "noise=1e-4"], r"input: nowhere.npy does not exist"),
        (["input={dir}/many.csv", "noise=-1"], r"noise must be a positive"),
        (["input={dir}/many.csv", "noise=1e-4", "+fit.bogus=1"], r"fit\.bogus: unknown key"),
        (["input={dir}/many.csv", "noise=1e-4", "strategies=[sampled]"], r"unknown strategy 'sampled'"),
        (["input={dir}/many.csv", "noise=1e-4", "plot_index=7"], r"plot_index must lie in \[0, 3\)"),
        (["input={dir}/bad.csv", "noise=1e-4"], r"input: .*bad\.csv, line 3: coordinate x is not finite"),
        (["input={dir}/bad.txt", "noise=1e-4"], r"input: unknown suffix '.txt'"),
    ],
)
def test_bad_input_is_one_clear_error(measured, tmp_path: Path, monkeypatch, overrides, message) -> None:
    monkeypatch.chdir(tmp_path)
    d = measured["dir"]
    (d / "bad.csv").write_text("x,y,z\n0,0,0\nnan,0,0.01\n0,0,0.02\n")
    (d / "bad.txt").write_text("0,0,0\n")
    with pytest.raises(ValueError, match=message):
        measure.run(_cfg([o.replace("{dir}", str(d)) for o in overrides]))
