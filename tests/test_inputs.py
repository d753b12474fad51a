"""Inputs read by meaning, and misread inputs refused in one line: CSV columns by header name in every command
that reads rows (morphnet-measure points, morphnet-trace paths, morphnet-predict actuations), BOM, CRLF,
duplicated names, a missing header, 1-D/string/empty arrays and absurd values; measured points implausible
for the robot (other units, another frame, another column order, too few points); a trace file of another
scene; inverse targets parsed with the value named and directions normalised before the seed."""

from __future__ import annotations

import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

from morphnet import inverse, sensing
from morphnet.cli import measure as measure_app
from morphnet.cli import trace as trace_app
from morphnet.data.arrays import save_arrays
from morphnet.data.tables import read_actuations
from morphnet.morphology.measurements import reach_warnings, read_points, synthetic
from morphnet.physics.config import load_scene_config
from morphnet.physics.scene import Scene
from morphnet.tracing.output import trace_attrs
from morphnet.tracing.paths import read_path
from morphnet.util.hydra import conf_dir

SIGMA = 2.5e-4
NAMES = ["B_x", "B_z"]


def compose_config(name: str, overrides: list[str]) -> object:
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        return compose(config_name=name, overrides=overrides)


def small_scene(name: str, n: int = 8) -> dict:
    cfg = load_scene_config(name)
    cfg["robot"]["n_joints"] = n
    return cfg


@pytest.fixture(scope="module")
def scene() -> Scene:
    return Scene.from_config("mag3_planar")


@pytest.fixture(scope="module")
def points(scene: Scene) -> np.ndarray:
    """30 noisy points (m) of one mag3_planar equilibrium."""
    eq = scene.solve(np.array([[0.03, -0.05]]))
    return synthetic(eq.positions, 30, SIGMA, torch.Generator().manual_seed(0)).points.numpy()[0]


def _csv(path: Path, header: str | None, rows: np.ndarray, newline: str = "\n", bom: bool = False) -> Path:
    lines = ([header] if header is not None else []) + [",".join(repr(float(x)) for x in r) for r in rows]
    path.write_bytes((b"\xef\xbb\xbf" if bom else b"") + newline.join(lines).encode() + newline.encode())
    return path


# ------------------------------------------------------------------------------------------ tables
def test_measure_reads_columns_by_header_name(points: np.ndarray, tmp_path: Path) -> None:
    """A `z,y,x` header was read as x, y, z (and fitted as 'converged' with p = 0)."""
    xyz, _ = read_points(_csv(tmp_path / "xyz.csv", "x,y,z", points))
    zyx, _ = read_points(_csv(tmp_path / "zyx.csv", "z,y,x", points[:, ::-1]))
    np.testing.assert_array_equal(zyx, xyz)
    curves, mask = read_points(
        _csv(
            tmp_path / "c.csv",
            "y,curve,x,z",
            np.c_[points[:, 1], np.r_[[0] * 10, [1] * 20], points[:, [0, 2]]],
        )
    )
    assert curves.shape == (2, 20, 3) and mask.sum() == 30
    np.testing.assert_array_equal(curves[1, :20], points[10:])


def test_a_header_is_required_or_the_column_order(points: np.ndarray, tmp_path: Path) -> None:
    raw = _csv(tmp_path / "raw.csv", None, points[:, ::-1])
    with pytest.raises(ValueError, match=r"input: .*raw\.csv: line 1 is not a header .*columns=\[…\]"):
        read_points(raw)
    np.testing.assert_array_equal(read_points(raw, columns=["z", "y", "x"])[0][0], points)
    with pytest.raises(ValueError, match=r"line 1 is a header \(x, y, z\); columns= is the column order"):
        read_points(_csv(tmp_path / "h.csv", "x,y,z", points), columns=["x", "y", "z"])
    u = np.array([[0.01, 0.0], [0.02, 0.01]])
    with pytest.raises(ValueError, match=r"path\.file: .*line 1 is not a header .*path\.columns=\[…\]"):
        read_path(_csv(tmp_path / "p.csv", None, u), Scene.from_config("tip_magnet_planar"))
    got = read_actuations(_csv(tmp_path / "a.csv", None, u), NAMES, order=["B_z", "B_x"])[0]
    np.testing.assert_array_equal(got, u[:, ::-1])


def test_trace_reads_the_csv_header_predict_requires(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The CSV header predict needs was refused by morphnet-trace ("could not convert string 'B_x'")."""
    u = np.zeros((6, 2))
    u[:, 0] = np.linspace(0, 0.01, 6)
    f = _csv(tmp_path / "u.csv", "note,B_z,B_x", np.c_[np.zeros(6), u[:, 1], u[:, 0]])
    scene = Scene.from_config("tip_magnet_planar")
    np.testing.assert_array_equal(read_path(f, scene).numpy(), u[None])
    two = _csv(tmp_path / "two.csv", "path,B_x,B_z", np.r_[np.c_[np.zeros(6), u], np.c_[np.ones(6), u[::-1]]])
    assert read_path(two, scene).shape == (2, 6, 2)
    monkeypatch.chdir(tmp_path)
    off = ["plot=false", "hysteresis.enabled=false", "scene=tip_magnet_planar", "scene.robot.n_joints=6"]
    summary = trace_app.run(compose_config("trace", ["path=file", f"path.file={f}", *off]))
    assert summary["paths"] == 1 and summary["steps"] == 6


def test_bom_and_crlf_are_read(points: np.ndarray, tmp_path: Path) -> None:
    """A UTF-8 BOM made predict refuse its header as '\\ufeffB_x'; CRLF line ends are read alike."""
    u = np.array([[0.01, 0.02], [0.0, -0.01]])
    f = _csv(tmp_path / "u.csv", "B_x,B_z", u, newline="\r\n", bom=True)
    np.testing.assert_array_equal(read_actuations(f, NAMES)[0], u)
    np.testing.assert_array_equal(read_path(f, Scene.from_config("tip_magnet_planar")).numpy()[0], u)
    q = read_points(_csv(tmp_path / "q.csv", "x,y,z", points, newline="\r\n", bom=True))[0]
    np.testing.assert_array_equal(q[0], points)


def test_duplicated_header_names_are_refused(tmp_path: Path) -> None:
    """Predict silently used the first of two B_x columns."""
    f = _csv(tmp_path / "dup.csv", "B_x,B_z,B_x", np.array([[0.01, 0.02, 0.05]]))
    message = r"dup\.csv: column 'B_x' appears twice in the header \(columns 1 and 3\)"
    with pytest.raises(ValueError, match=message):
        read_actuations(f, NAMES)
    with pytest.raises(ValueError, match=message):
        read_path(f, Scene.from_config("tip_magnet_planar"))
    with pytest.raises(ValueError, match=r"column 'x' appears twice"):
        read_points(_csv(tmp_path / "q.csv", "x,y,z,x", np.zeros((3, 4))))


@pytest.mark.parametrize(
    ("array", "message"),
    [
        (np.zeros(4), r"expected \(T, 2\) or \(B, T, 2\) for actuation \['B_x', 'B_z'\], got shape \(4,\)"),
        (np.array(["a", "b"]), r"holds <U1 values, not numbers"),
        (np.zeros((0, 2)), r"empty array of shape \(0, 2\)"),
        (np.zeros((1, 2)), r"a path needs at least 2 samples"),
    ],
)
def test_bad_npy_paths_are_refused_naming_the_file(array: np.ndarray, message: str, tmp_path: Path) -> None:
    """A 1-D or string .npy was a traceback; an empty one traced '× -1 steps'."""
    np.save(tmp_path / "u.npy", array)
    with pytest.raises(ValueError, match=r"path\.file: .*u\.npy: " + message):
        read_path(tmp_path / "u.npy", Scene.from_config("tip_magnet_planar"))


@pytest.mark.parametrize("text", ["", "\n\n", "B_x,B_z\n", "B_x,B_z\r\n\r\n"])
def test_empty_files_are_refused(text: str, tmp_path: Path) -> None:
    f = tmp_path / "u.csv"
    f.write_text(text)
    with pytest.raises(ValueError, match=r"u\.csv: (empty file|no data rows)"):
        read_actuations(f, NAMES)
    with pytest.raises(ValueError, match=r"u\.csv: (empty file|no data rows)"):
        read_path(f, Scene.from_config("tip_magnet_planar"))


@pytest.mark.parametrize(
    ("value", "problem"), [("1e300", r"B_z = 1e\+300 is out of range"), ("inf", "B_z is not finite")]
)
def test_absurd_values_are_one_line_without_an_overflow_warning(
    value: str, problem: str, tmp_path: Path
) -> None:
    """1e300 gave NumPy's overflow warning, then "not finite"."""
    from morphnet.cli.predict import run
    from tests.test_surrogate import _surrogate

    ckpt = _surrogate().save(tmp_path / "s.pt")
    f = tmp_path / "u.csv"
    f.write_text(f"B_x,B_z\n0.01,0.02\n0.0,{value}\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(
            ValueError, match=rf"input: .*u\.csv, line 3: actuation {problem}.* \(sample 1\)$"
        ):
            run({"ckpt": str(ckpt), "input": str(f)})
        np.save(tmp_path / "u.npy", np.array([[0.0, 0.0], [0.0, float(value)]]))
        with pytest.raises(ValueError, match=rf"u\.npy: actuation {problem}.* \(sample 1\)$"):
            run({"ckpt": str(ckpt), "input": str(tmp_path / "u.npy")})
        with pytest.raises(ValueError, match=rf"path\.file: .*u\.npy: actuation {problem}.* \(step 1\)$"):
            read_path(tmp_path / "u.npy", Scene.from_config("tip_magnet_planar"))
        np.save(tmp_path / "q.npy", np.array([[0, 0, 0], [0, 0, 0.01], [0, 0, float(value)]]))
        with pytest.raises(ValueError, match=r"input: .*q\.npy: coordinate z .*\(point 2\)$"):
            read_points(tmp_path / "q.npy")


# ------------------------------------------------------------------------------------------ plausibility
def test_points_in_millimetres_are_reported(points: np.ndarray, scene: Scene) -> None:
    (line,) = reach_warnings(points[None] * 1000, None, scene.length, SIGMA)
    assert "beyond the robot's reach (L = 0.05 m)" in line and "millimetres" in line
    (line,) = reach_warnings(points[None] * 100, None, scene.length, SIGMA)
    assert "centimetres" in line
    assert reach_warnings(points[None], None, scene.length, SIGMA) == []


def test_points_in_another_frame_are_reported(points: np.ndarray, scene: Scene) -> None:
    (line,) = reach_warnings((points + np.array([0.0, 0.0, 1.0]))[None], None, scene.length, SIGMA)
    assert "check the frame" in line and "up to 1.03 m from its base" in line


def test_chi2_far_above_one_is_reported(points: np.ndarray, scene: Scene) -> None:
    """Points whose columns are in another order are within reach, but the fit cannot explain them."""
    swapped = points[:, [2, 1, 0]][None]
    assert reach_warnings(swapped, None, scene.length, SIGMA) == []
    res = sensing.measure(
        scene, swapped, SIGMA, strategies=("initial",), options=sensing.FitOptions(pool=64, max_iter=10)
    )
    (line,) = res.warnings
    assert line.startswith("curve 0: χ²/dof = ") and "≫ 1" in line and "column order (x, y, z)" in line
    good = sensing.measure(
        scene, points[None], SIGMA, strategies=("initial",), options=sensing.FitOptions(pool=64)
    )
    assert good.warnings == []


def test_measure_prints_the_warning(points: np.ndarray, tmp_path: Path, monkeypatch, capsys) -> None:
    monkeypatch.chdir(tmp_path)
    f = _csv(tmp_path / "mm.csv", "x,y,z", points * 1000)
    fast = ["fit.pool=32", "fit.max_iter=3", "strategies=[initial]", "plot=false"]
    summary = measure_app.run(compose_config("measure", [f"input={f}", f"noise={SIGMA}", *fast]))
    out = capsys.readouterr().out
    assert "warning: curve 0: points up to 45.7 m from the base" in out and "millimetres" in out
    assert any("millimetres" in w for w in summary["warnings"])


def test_too_few_points_for_the_fit_is_a_clear_error(
    points: np.ndarray, scene: Scene, tmp_path: Path, monkeypatch
) -> None:
    """Two points gave labels with ±∞ uncertainties."""
    message = r"points: curve 0 has 2 valid point\(s\); fitting 2 parameters \(B_x, B_z\) .* at least 3"
    with pytest.raises(ValueError, match=message):
        sensing.fit(scene, points[None, [0, -1]], SIGMA)
    with pytest.raises(ValueError, match=r"fitting 4 parameters \(B_x, B_z, F_x, F_z\) .* at least 5"):
        sensing.fit(scene, points[None, :4], SIGMA, tip_force=True)
    monkeypatch.chdir(tmp_path)
    f = _csv(tmp_path / "two.csv", "x,y,z", points[[0, -1]])
    with pytest.raises(ValueError, match=message):
        measure_app.run(compose_config("measure", [f"input={f}", f"noise={SIGMA}", "plot=false"]))
    assert sensing.min_points(2) == 3


# ------------------------------------------------------------------------------------------ scenes
def _trace_file(path: Path, scene_cfg: dict, u: np.ndarray) -> Path:
    import yaml

    scene = Scene.from_config(scene_cfg)
    attrs = trace_attrs(scene, ["initial"], yaml.safe_dump({"scene": scene_cfg}))
    return save_arrays(path, {"path": u}, attrs)


def test_a_trace_file_of_another_scene_is_refused(tmp_path: Path) -> None:
    """An .h5 of another scene was traced unchecked."""
    u = np.zeros((1, 4, 2))
    u[0, :, 0] = np.linspace(0, 0.01, 4)
    cfg = small_scene("mag3_planar")
    f = _trace_file(tmp_path / "t.h5", cfg, u)
    np.testing.assert_array_equal(read_path(f, Scene.from_config(cfg), scene_config=cfg).numpy(), u)
    other = small_scene("tip_magnet_planar")
    with pytest.raises(
        ValueError, match=r"t\.h5 records scene 'mag3_planar', not the scene traced \('tip_mag"
    ):
        read_path(f, Scene.from_config(other), scene_config=other)
    stiffer = small_scene("mag3_planar")
    stiffer["robot"]["youngs_modulus"] *= 2
    with pytest.raises(ValueError, match=r"another 'mag3_planar' scene: scene\.robot\.youngs_modulus is"):
        read_path(f, Scene.from_config(stiffer), scene_config=stiffer)


# ------------------------------------------------------------------------------------------ targets
@pytest.mark.parametrize(
    ("target", "message"),
    [
        ({"joint": 1.5}, r"targets\[0\]\.joint: a joint is an integer >= 1 \(or a list of them\), got 1\.5"),
        ({"joint": "abc"}, r"targets\[0\]\.joint: .*got 'abc'"),
        ({"joint": [3, "x"]}, r"targets\[0\]\.joint: .*got \[3, 'x'\]"),
        ({"joint": 3, "direction": [1e-300, 0, 0]}, r"direction .*length between 1e-150 and 1e\+150.*1e-300"),
        ({"joint": 3, "direction": [0, 0, 0]}, r"direction must be a non-zero"),
    ],
)
def test_bad_targets_are_one_line_naming_the_value(target: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        inverse.Target.from_mapping(target, "targets[0]")


def test_direction_is_normalised_before_the_seed() -> None:
    """[0.6, 0, 0.8], [0.6, 0.0, 0.8] and [3, 0, 4] gave different u* (the seed came from the text)."""
    forms = ([0.6, 0, 0.8], [0.6, 0.0, 0.8], [3, 0, 4])
    targets = [inverse.Target.from_mapping({"joint": 6, "direction": d}) for d in forms]
    assert {t.direction for t in targets} == {(0.6, 0.0, 0.8)}
    scene = Scene.from_config(small_scene("mag3_planar"))
    results = [inverse.solve(scene, t, max_iter=4, n_starts=2) for t in targets]
    for res in results[1:]:
        assert torch.equal(res.u, results[0].u)


@pytest.mark.parametrize(
    ("app", "args", "message"),
    [
        (
            "trace",
            ["path=file", "path.file={npy}", "plot=false", "hysteresis.enabled=false"],
            "got shape (4,)",
        ),
        ("inverse", ["targets=[{joint: 1.5}]", "plot=false", "save=false"], "targets[0].joint: a joint is"),
    ],
)
def test_former_tracebacks_are_one_line_and_status_1(
    app: str, args: list[str], message: str, tmp_path: Path
) -> None:
    np.save(tmp_path / "u.npy", np.zeros(4))
    cmd = [
        sys.executable,
        "-m",
        f"morphnet.cli.{app}",
        *(a.replace("{npy}", str(tmp_path / "u.npy")) for a in args),
    ]
    env = {"OMP_NUM_THREADS": "1", "PATH": "/usr/bin:/bin"}
    out = subprocess.run(
        [*cmd, f"hydra.run.dir={tmp_path / 'run'}"],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 1, out.stderr[-2000:]
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"morphnet-{app}: error: ") and message in lines[0], (
        out.stderr
    )
