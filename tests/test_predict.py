"""morphnet-predict: .npy/.csv/.h5 inputs, .npy/.csv/stdout outputs, verify=true against the exact solver,
refusal of a mismatched scene, the console script."""

from __future__ import annotations

import csv
import functools
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from morphnet.data import read_arrays
from tests.conftest import compose_config

predict_cfg = functools.partial(compose_config, "predict")


@pytest.fixture(scope="module")
def inputs(surrogate_data, tmp_path_factory) -> dict[str, Path]:
    base = tmp_path_factory.mktemp("predict_inputs")
    u = read_arrays(surrogate_data["test"], ["actuation"])["actuation"][:40]
    np.save(base / "u.npy", u)
    with (base / "u.csv").open("w", newline="") as fh:  # columns permuted, an extra column
        w = csv.writer(fh)
        w.writerow(["note", "B_z", "B_x"])
        for row in u:
            w.writerow(["x", repr(float(row[1])), repr(float(row[0]))])
    return {"npy": base / "u.npy", "csv": base / "u.csv", "h5": surrogate_data["test"], "u": base / "u.npy"}


def test_npy_to_stdout_and_npy(trained_run, inputs, tmp_path: Path, capsys) -> None:
    from morphnet.cli.predict import run
    from morphnet.learning.surrogate import Surrogate

    ckpt = trained_run["surrogate"]
    run(predict_cfg([f"ckpt={ckpt}", f"input={inputs['npy']}", "max_rows=5"]))
    out = capsys.readouterr().out
    assert "initial_p" in out and "35 more rows" in out and "initial: " in out
    summary = run(predict_cfg([f"ckpt={ckpt}", f"input={inputs['npy']}", f"output={tmp_path / 'p.npy'}"]))
    arr = np.load(tmp_path / "p.npy", allow_pickle=False)
    u = np.load(inputs["npy"])
    pred = Surrogate.load(ckpt).predict(u)
    assert arr.shape == (40,) and summary["n"] == 40
    np.testing.assert_array_equal(arr["B_x"], u[:, 0])
    np.testing.assert_array_equal(arr["initial"], pred.classes["initial"].numpy())
    np.testing.assert_array_equal(arr["max_name"], pred.names["max"])
    np.testing.assert_allclose(arr["distal_prob"], pred.probabilities["distal"].numpy())
    assert arr["regression"].shape == (40, 9)


def test_csv_in_csv_out_verify(trained_run, inputs, tmp_path: Path, capsys) -> None:
    from morphnet.cli.predict import run

    out_csv = tmp_path / "p.csv"
    summary = run(
        predict_cfg(
            [
                f"ckpt={trained_run['best_checkpoint']}",
                f"input={inputs['csv']}",
                f"output={out_csv}",
                "verify=true",
            ]
        )
    )
    rows = list(csv.DictReader(out_csv.open()))
    assert len(rows) == 40 and {"B_x", "B_z", "initial", "initial_name", "initial_p", "max_name"} <= set(
        rows[0]
    )
    u = np.load(inputs["u"])
    np.testing.assert_allclose([float(r["B_x"]) for r in rows], u[:, 0])
    v = summary["verify"]
    assert v["n"] == 40 and v["converged"] == 1.0
    assert v["agreement"]["initial"] >= 0.9, v
    assert "agreement" in capsys.readouterr().out


def test_h5_input_stored_labels(trained_run, inputs, capsys) -> None:
    from morphnet.cli.predict import run

    summary = run(
        predict_cfg(
            [
                f"ckpt={trained_run['surrogate']}",
                f"input={inputs['h5']}",
                "max_rows=2",
                "verify=true",
                "verify_max=25",
                "+solver.max_iter=200",
            ]
        )
    )
    assert summary["n"] == 1000
    assert summary["stored_agreement"]["initial"] >= 0.95, summary
    assert summary["verify"]["n"] == 25
    assert "stored in the input file" in capsys.readouterr().out


def test_refusals(trained_run, inputs, tmp_path: Path) -> None:
    from morphnet.cli.predict import run
    from morphnet.learning.surrogate import SceneMismatchError

    ckpt = trained_run["surrogate"]
    with pytest.raises(SceneMismatchError, match="mag3_spatial"):
        run(predict_cfg([f"ckpt={ckpt}", f"input={inputs['npy']}", "scene=mag3_spatial"]))
    bad_csv = tmp_path / "bad.csv"
    bad_csv.write_text("B_x,B_y\n0.01,0.02\n")
    with pytest.raises(ValueError, match=r"lacks the actuation columns \['B_z'\]"):
        run(predict_cfg([f"ckpt={ckpt}", f"input={bad_csv}"]))
    np.save(tmp_path / "wide.npy", np.zeros((4, 3)))
    with pytest.raises(ValueError, match=r"\(n, 2\)"):
        run(predict_cfg([f"ckpt={ckpt}", f"input={tmp_path / 'wide.npy'}"]))
    with pytest.raises(ValueError, match="missing value for ckpt"):
        run(predict_cfg([f"input={inputs['npy']}"]))
    with pytest.raises(ValueError, match="unknown file type"):
        run(predict_cfg([f"ckpt={ckpt}", f"input={inputs['npy']}", f"output={tmp_path / 'p.txt'}"]))


def test_console_script(trained_run, inputs, tmp_path: Path) -> None:
    cmd = [
        sys.executable,
        "-m",
        "morphnet.cli.predict",
        f"ckpt={trained_run['surrogate']}",
        f"input={inputs['npy']}",
        "verify=true",
        "verify_max=10",
        "scene=mag3_planar",
        "scene.robot.n_joints=8",  # the fixture checkpoint's robot: another discretisation is refused
        f"hydra.run.dir={tmp_path}",
    ]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "verify: solved and labelled 10 samples" in out.stdout


def test_non_finite_row_is_an_error_naming_the_sample(trained_run, tmp_path: Path) -> None:
    from morphnet.cli.predict import run

    bad = tmp_path / "nan.csv"
    bad.write_text("B_x,B_z\n0.01,0.02\nnan,0.01\n")
    with pytest.raises(ValueError, match=r"B_x is not finite \(sample 1\)"):
        run(predict_cfg([f"ckpt={trained_run['surrogate']}", f"input={bad}", f"output={tmp_path / 'p.csv'}"]))
    assert not (tmp_path / "p.csv").exists()


def test_out_of_domain_rows_are_flagged(trained_run, tmp_path: Path, capsys) -> None:
    """1 T for a model trained on |B| ≤ 80 mT: predicted, but flagged in every output and reported."""
    from morphnet.cli.predict import run

    u = np.array([[0.01, 0.02], [1.0, 0.0], [0.0, -0.05], [0.06, 0.06]])  # |B| = 22 mT, 1 T, 50 mT, 85 mT
    np.save(tmp_path / "u.npy", u)
    ckpt = trained_run["surrogate"]
    summary = run(
        predict_cfg([f"ckpt={ckpt}", f"input={tmp_path / 'u.npy'}", f"output={tmp_path / 'p.csv'}"])
    )
    assert summary["out_of_domain"] == 2
    out = capsys.readouterr().out
    assert "warning: 2 of 4 samples lie outside the training domain (|B| ≤ 0.08 T" in out
    rows = list(csv.DictReader((tmp_path / "p.csv").open()))
    assert [r["in_domain"] for r in rows] == ["True", "False", "True", "False"]
    run(predict_cfg([f"ckpt={ckpt}", f"input={tmp_path / 'u.npy'}", f"output={tmp_path / 'p.npy'}"]))
    assert np.load(tmp_path / "p.npy", allow_pickle=False)["in_domain"].tolist() == [True, False, True, False]
    run(predict_cfg([f"ckpt={ckpt}", f"input={tmp_path / 'u.npy'}"]))
    lines = capsys.readouterr().out.splitlines()
    head = next(i for i, line in enumerate(lines) if line.split()[:1] == ["#"])
    assert lines[head].split()[-1] == "in_domain"
    assert [line.split()[-1] for line in lines[head + 1 : head + 5]] == ["yes", "NO", "yes", "NO"]
