"""The stability suite (issue 7) at its quick sizes: no NaN/inf leaves unflagged, documented minimums hold,
the report section and its figure exist."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from morphnet.bench import stability
from morphnet.bench.report import SuiteReport
from morphnet.physics.equilibrium import Status

CONF = Path(__file__).resolve().parents[1] / "conf" / "bench" / "stability.yaml"


@pytest.fixture(scope="module")
def report(tmp_path_factory: pytest.TempPathFactory) -> tuple[SuiteReport, Path]:
    cfg = yaml.safe_load(CONF.read_text())
    out = tmp_path_factory.mktemp("stability")
    lines: list[str] = []
    rep = stability.run(cfg, out, True, lines.append)
    assert lines  # progress was echoed
    return rep, out


def test_every_case_runs_and_the_section_is_written(report: tuple[SuiteReport, Path]) -> None:
    rep, out = report
    assert rep.name == "stability"
    assert set(rep.data["cases"]) == set(stability.CASES)
    assert "Where the method stops being reliable" in rep.markdown
    for case in stability.CASES:
        assert f"(`{case}`" in rep.markdown
    assert rep.markdown.count("| dtype |") >= 5  # tables with the standard columns
    assert len(rep.figures) == 1 and rep.figures[0].parent == out
    png = rep.figures[0].read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000


def test_no_nan_or_inf_leaves_unflagged(report: tuple[SuiteReport, Path]) -> None:
    rep, _ = report
    assert rep.data["samples"] > 200
    assert rep.data["nonfinite_unflagged"] == 0
    assert rep.data["inconsistent"] == 0
    for records in rep.data["cases"].values():
        for r in records:
            assert r.get("nonfinite_unflagged", 0) == 0 and r.get("inconsistent", 0) == 0, r


def test_documented_minimums_hold(report: tuple[SuiteReport, Path]) -> None:
    rep, _ = report
    failed = [c for c in rep.data["checks"] if c[2] != "pass"]
    assert not failed, failed
    assert rep.data["passed"]
    cases = rep.data["cases"]
    # spot checks of the numbers behind the statements
    assert all(r["converged"] == 1.0 for r in cases["stiffness_spread"])
    assert max(r["cond_max"] for r in cases["stiffness_spread"]) < 1e5  # scaled Hessian stays tame …
    assert max(r["cond_raw_max"] for r in cases["stiffness_spread"]) > 1e6  # … while the raw one does not
    spatial_pi = [
        r
        for r in cases["pitchfork"]
        if r["scene"] == "tip_spatial" and r.get("beta", 0) > 1.1 and r["dtype"] == "float64"
    ]
    assert spatial_pi and all(r["statuses"][0] == Status.UNSTABLE for r in spatial_pi)
    tendon = [r for r in cases["tendon_zigzag"] if r["dtype"] == "float64" and r["routing"] == "disks"]
    assert any(r["n_above"] and r["conv_above"] < 1 for r in tendon)  # the zig-zag regime is exercised
    assert all(r["conv_below"] == 1 for r in tendon if math.isfinite(r["conv_below"]))
    parallel = [r for r in cases["tendon_zigzag"] if r["routing"] == "parallel"]
    assert parallel and all(r["conv_all"] == 1.0 for r in parallel)  # no zig-zag bound at all


def test_unknown_case_and_dtype_are_rejected(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="unknown case 'nope'"):
        stability.run({"cases": ["nope"]}, tmp_path, True, lambda _: None)
    with pytest.raises(ValueError, match="unknown dtype 'float16'"):
        stability.run(
            {"cases": ["pitchfork"], "pitchfork": {"dtypes": ["float16"]}}, tmp_path, True, lambda _: None
        )


def test_output_violations_catch_an_unflagged_nan() -> None:
    scene = stability.tip_magnet_scene(stability.rod(4))
    eq = scene.solve(np.array([stability.field_for(1.0, 1.0)]))
    assert stability.output_violations(eq) == {"nonfinite_unflagged": 0, "inconsistent": 0}
    eq.positions = eq.positions.clone()
    eq.positions[0, -1, 0] = float("nan")
    assert stability.output_violations(eq)["nonfinite_unflagged"] == 1
    eq.positions[0, -1, 0] = 0.0
    eq.residual = torch.ones_like(eq.residual)  # converged but with a large residual
    assert stability.output_violations(eq)["inconsistent"] == 1


def test_references_used_by_the_suite() -> None:
    from morphnet import references as ref

    for beta, phi in [(0.5, 0.7), (3.0, math.pi / 2), (50.0, 0.999 * math.pi), (2.0, 3.0)]:
        assert stability.tip_angle_reference(beta, phi) == pytest.approx(
            ref.tip_magnet_continuation_angle(beta, phi), abs=1e-9
        )
    assert stability.tip_angle_reference(2.0, 2 * math.pi - 1.0) == -stability.tip_angle_reference(2.0, 1.0)
    # a tip couple bends any stiffness profile by M Σ 1/k_i
    scene = stability.tip_magnet_scene(stability.rod(10, ei=stability.spread_profile(1e6)))
    assert stability.compliance(scene) == pytest.approx(
        float(np.sum(1 / scene.discretisation.stiffness[:, 0])), rel=1e-15
    )
