"""Console scripts: a user error (bad input or configuration) prints one line naming the problem to stderr
and exits with status 1; the traceback only with ``HYDRA_FULL_ERROR=1``."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest


@pytest.fixture(scope="module")
def bad_csv_and_ckpt(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A small (untrained) mag3_planar surrogate and a CSV whose second row is not finite."""
    from tests.test_surrogate import _surrogate

    base = tmp_path_factory.mktemp("cli_errors")
    ckpt = _surrogate().save(base / "surrogate.pt")
    csv = base / "u.csv"
    csv.write_text("B_x,B_z\n0.01,0.02\nnan,0.01\n")
    return ckpt, csv


def run_script(app: str, args: list[str], cwd: Path, full_error: bool = False) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "HYDRA_FULL_ERROR"}
    env["OMP_NUM_THREADS"] = "1"
    if full_error:
        env["HYDRA_FULL_ERROR"] = "1"
    cmd = [sys.executable, "-m", f"morphnet.cli.{app}", *args, f"hydra.run.dir={cwd / 'run'}"]
    return subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=300)


CASES = {
    "solve": (["n_samples=0"], "n_samples must be >= 1"),
    "classify": (["scene.robot.youngs_modulus=-1"], "Robot.youngs_modulus must be a positive"),
    "inverse": (["targets=[{joint: 99}]"], "joint 99 > N = 20"),
    "generate": ([], "missing value for out"),
    "merge": (["out=nowhere/x.h5"], "no shards of nowhere/x.h5 found"),
    "train": (["data.path=missing.h5"], "missing.h5: no such file"),
    "pipeline": (["scene.robot.outer_diameter=0", "out=pipe"], "Robot.outer_diameter must be a positive"),
    "bench": (["suites=[nope]", "out=bench"], "unknown suite 'nope'"),
    "predict": (["ckpt={ckpt}", "input={csv}"], r"actuation B_x is not finite (sample 1)"),
    "measure": (["input=nowhere.csv", "noise=1e-4"], "input: nowhere.csv does not exist"),
    "simulate": (["time.dt=0.003", "time.duration=0.01"], "not a whole number of time steps"),
}


@pytest.mark.parametrize("app", sorted(CASES))
def test_user_error_is_one_line_and_status_1(app: str, tmp_path: Path, bad_csv_and_ckpt) -> None:
    ckpt, csv = bad_csv_and_ckpt
    args, message = CASES[app]
    out = run_script(app, [a.replace("{ckpt}", str(ckpt)).replace("{csv}", str(csv)) for a in args], tmp_path)
    assert out.returncode == 1, out.stdout[-2000:] + out.stderr[-2000:]
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1, out.stderr
    assert lines[0].startswith(f"morphnet-{app}: error: ") and message in lines[0], lines[0]
    assert "HYDRA_FULL_ERROR=1" in lines[0] and "Traceback" not in out.stderr


def test_full_error_shows_the_traceback(tmp_path: Path) -> None:
    out = run_script("solve", ["n_samples=0"], tmp_path, full_error=True)
    assert out.returncode != 0
    assert "Traceback" in out.stderr and "ValueError: n_samples must be >= 1" in out.stderr


def test_user_errors_are_told_from_bugs() -> None:
    from morphnet.cli.common import is_user_error
    from morphnet.datagen import DatasetExistsError, MergeError

    for exc in (ValueError("x"), FileNotFoundError("x"), MergeError("x"), DatasetExistsError("x")):
        assert is_user_error(exc)
    for exc in (RuntimeError("internal error"), TypeError("x"), KeyError("x"), AssertionError()):
        assert not is_user_error(exc)
