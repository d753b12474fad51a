"""morphnet-pipeline: the whole job on the tiny preset through Hydra's compose API (report files, figures,
accuracy above the majority class, stage commands, resume), and config errors."""

from __future__ import annotations

import functools
import json
from pathlib import Path

import pytest
from hydra.errors import ConfigCompositionException

from morphnet.cli.pipeline import run, stage_overrides
from morphnet.pipeline import PipelineConfig, estimates
from morphnet.util.hydra import conf_dir
from tests.conftest import compose_config

_compose = functools.partial(compose_config, "pipeline")


def test_presets_compose() -> None:
    for preset in sorted(p.stem for p in (conf_dir() / "pipeline").glob("*.yaml")):
        cfg = _compose([f"pipeline={preset}", "out=unused"])
        pc = PipelineConfig.from_mapping(dict(cfg.pipeline))
        assert cfg.scene.name == "mag3_planar"
        assert [name for name, _ in estimates(pc)] == [
            "data",
            "training",
            "evaluation",
            "morphology",
            "inverse",
        ]
    default = _compose([])
    assert str(default.out).startswith("outputs/pipeline/mag3_planar/")


def test_pipeline_tiny(tmp_path: Path, restore_threads: None) -> None:
    out = tmp_path / "run"
    cfg = _compose(["pipeline=tiny", f"out={out}", "progress=false"])
    summary = run(cfg)

    assert Path(summary["report"]) == out / "report.md"
    md = (out / "report.md").read_text()
    report = json.loads((out / "report.json").read_text())
    assert list(report) == ["overview", "data", "training", "surrogate evaluation", "morphology", "inverse"]
    for fig in (
        "surrogate_confusion.png",
        "surrogate_margin.png",
        "class_map_initial_exact.png",
        "class_map_initial_surrogate.png",
        "shapes_initial.png",
        "shapes_max.png",
        "inverse_iterations.png",
        "inverse_target_00.png",
    ):
        path = out / "figures" / fig
        assert path.is_file() and path.stat().st_size > 1000, fig
        assert f"(figures/{fig})" in md
    for app in (
        "morphnet-generate",
        "morphnet-train",
        "morphnet-predict",
        "morphnet-classify",
        "morphnet-inverse",
    ):
        assert app in md

    test = report["surrogate evaluation"]["test"]
    assert set(test) == {"initial", "distal", "max"}
    for s, r in test.items():
        assert r["n"] == 1000
        assert r["accuracy"] > r["majority_accuracy"], s
    assert report["surrogate evaluation"]["speedup"] > 1
    hybrid = {r["error_rate"]: r for r in report["surrogate evaluation"]["hybrid"]}
    assert set(hybrid) == {0.0, 1e-4, 1e-3}
    assert hybrid[0.0]["fallback_rate"] == 1.0 and hybrid[0.0]["agreement"] == 1.0
    assert 0 <= hybrid[1e-3]["fallback_rate"] <= 1 and hybrid[1e-3]["samples_per_s"] > 0
    assert "Hybrid prediction" in md
    inv = report["inverse"]
    assert inv["n_targets"] == 2
    assert {"cold", "warm"} <= set(inv)
    assert 0 <= inv["warm"]["success_rate"] <= 1
    assert report["data"]["files"][0]["samples"] == 4000
    assert set(report["overview"]["stage_seconds"]) == {
        "data",
        "training",
        "evaluation",
        "morphology",
        "inverse",
    }

    # a second run in the same folder reuses the data files and the trained surrogate
    small = ["pipeline.n_targets=1", "pipeline.n_exact=50", "pipeline.grid_nx=6", "pipeline.grid_ny=2"]
    again = run(_compose(["pipeline=tiny", f"out={out}", "progress=false", *small]))
    report2 = json.loads((out / "report.json").read_text())
    assert report2["data"]["reused"] and report2["training"]["reused"]
    assert again["accuracy"] == summary["accuracy"]


def test_unknown_keys_rejected(tmp_path: Path) -> None:
    with pytest.raises(ConfigCompositionException):
        _compose(["pipeline.n_trian=10"])
    with pytest.raises(ConfigCompositionException):
        _compose(["bogus=1"])
    with pytest.raises(ValueError, match=r"pipeline\.bogus: unknown key"):
        run(_compose(["pipeline=tiny", "+pipeline.bogus=1", f"out={tmp_path / 'a'}"]))
    with pytest.raises(ValueError, match=r"bogus: unknown key"):
        run(_compose(["pipeline=tiny", "+bogus=1", f"out={tmp_path / 'b'}"]))
    with pytest.raises(ValueError, match="test_seed must differ"):
        run(_compose(["pipeline=tiny", "pipeline.test_seed=1", f"out={tmp_path / 'c'}"]))
    with pytest.raises(ValueError, match="target_direction"):
        run(_compose(["pipeline=tiny", "pipeline.target_direction=up", f"out={tmp_path / 'd'}"]))
    assert not any(tmp_path.iterdir())  # rejected before any work


def test_stage_overrides() -> None:
    task = [
        "pipeline=quick",
        "scene=mag3_spatial",
        "scene.robot.n_joints=10",
        "solver.method=direct",
        "threads=2",
    ]
    assert stage_overrides(task, "ignored") == [
        "scene=mag3_spatial",
        "scene.robot.n_joints=10",
        "solver.method=direct",
    ]
    assert stage_overrides([], "mag3_planar") == ["scene=mag3_planar"]


def test_console_script_rejects_unknown_key(tmp_path: Path) -> None:
    import subprocess
    import sys

    cmd = [
        sys.executable,
        "-m",
        "morphnet.cli.pipeline",
        "pipeline=tiny",
        "+pipeline.bogus=1",
        f"out={tmp_path}",
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert proc.returncode != 0
    assert "pipeline.bogus: unknown key" in proc.stderr
