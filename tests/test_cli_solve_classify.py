"""The solve and classify entry points: config composition, a small run each, config errors."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from morphnet.cli import classify, solve
from tests.conftest import compose_config as _cfg


def test_solve_runs_and_reports(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys) -> None:
    monkeypatch.chdir(tmp_path)
    cfg = _cfg("solve", ["n_samples=40", "scene.robot.n_joints=8"])
    summary = solve.run(cfg)
    out = capsys.readouterr().out
    assert summary["converged_rate"] == 1.0 and summary["samples"] == 40
    assert "initial: J=" in out and (tmp_path / "shapes.png").stat().st_size > 1000


@pytest.mark.parametrize("scene", ["mag3_planar", "epm_planar"])
def test_classify_writes_figures(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, scene: str) -> None:
    monkeypatch.chdir(tmp_path)
    cfg = _cfg(
        "classify",
        [
            f"scene={scene}",
            "grid.nx=9",
            "grid.ny=4",
            "n_shapes=6",
            "scene.robot.n_joints=8",
            "sphere.resolution=20",
        ],
    )
    written = classify.run(cfg)
    assert {"class_map_initial", "class_map_max", "shapes_distal", "sphere_map"} <= set(written)
    assert all(Path(p).stat().st_size > 1000 for p in written.values())


def test_unknown_solver_key_is_rejected(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    cfg = _cfg("solve", ["n_samples=4", "+solver.tolerance=1e-3"])
    with pytest.raises(ValueError, match=r"solver\.tolerance: unknown key"):
        solve.run(cfg)


def test_console_script_end_to_end(tmp_path: Path) -> None:
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "morphnet.cli.solve",
            "n_samples=20",
            "scene=tip_magnet_planar",
            "plot=false",
            f"hydra.run.dir={tmp_path}",
        ],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert result.returncode == 0, result.stderr
    assert "converged 100.0000%" in result.stdout
