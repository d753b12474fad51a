"""``morphnet-bench`` through Hydra's compose API: report folder, figures, sane numbers, config errors."""

from __future__ import annotations

import functools
import itertools
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException

from morphnet.cli.bench import run
from morphnet.util.hydra import conf_dir
from tests.conftest import compose_config

_compose = functools.partial(compose_config, "bench")


@pytest.fixture(scope="module")
def quick_report(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """One quick run of the prb, labeller and solver suites (sizes trimmed further for the test)."""
    out = tmp_path_factory.mktemp("bench")
    threads = torch.get_num_threads()
    cfg = _compose(
        [
            "suites=[prb,labeller,solver]",
            "quick=true",
            f"out={out}",
            "prb.cases=[tip_magnet,elastica,epm]",
            "prb.quick_overrides.n_joints=[10,20]",
            "prb.quick_overrides.repeats=1",
            "labeller.quick_overrides.equilibria.n=50",
            "solver.quick_overrides.scenes=[mag3_planar,tendon_spatial]",
            "solver.quick_overrides.n=200",
            "solver.quick_overrides.scipy_n=5",
        ],
    )
    md = run(cfg)
    torch.set_num_threads(threads)
    return {"out": out, "md": md, "data": json.loads((out / "report.json").read_text())}


def test_report_folder_and_figures(quick_report: dict[str, Any]) -> None:
    out, md = quick_report["out"], quick_report["md"]
    assert md == out / "report.md"
    text = md.read_text()
    for name in ("prb", "labeller", "solver"):
        assert f"## {name}" in text
        assert "seconds" in quick_report["data"][name]
        assert "error" not in quick_report["data"][name], quick_report["data"][name].get("traceback")
    for fig in (
        "prb_error_vs_time.png",
        "labeller_sampled_vs_exact.png",
        "solver_throughput.png",
        "solver_scaling.png",
    ):
        path = out / fig
        assert path.stat().st_size > 10_000
        assert f"]({fig})" in text
    assert (out / "config.yaml").exists()
    assert "Load average" in text


def test_prb_numbers_are_sane(quick_report: dict[str, Any]) -> None:
    rows = quick_report["data"]["prb"]["rows"]

    def err(case: str, layout: str, n: int) -> float:
        (row,) = [r for r in rows if (r["case"], r["layout"], r["n_joints"]) == (case, layout, n)]
        assert row["converged_stable"] == 1.0
        assert row["seconds_per_equilibrium"] > 0
        return row["max_tip_error_over_L"]

    for case in ("tip_magnet", "elastica", "epm"):
        hencky = math.log2(err(case, "hencky", 10) / err(case, "hencky", 20))
        uniform = math.log2(err(case, "uniform", 10) / err(case, "uniform", 20))
        assert hencky == pytest.approx(2.0, abs=0.15), case  # second order
        assert uniform == pytest.approx(1.0, abs=0.25), case  # first order
        assert err(case, "hencky", 20) < err(case, "uniform", 20)
    assert err("tip_magnet", "gauss", 20) < err("tip_magnet", "hencky", 20) / 30  # Gauss: fourth order
    magnet = [r for r in rows if r["case"] == "tip_magnet"]
    assert max(r["max_tip_angle_error_rad"] for r in magnet) < 1e-9  # the PRB tip angle is exact for any N
    assert all(r["label_agreement"] == 1.0 for r in rows if r["layout"] in ("hencky", "gauss"))


def test_labeller_sampled_never_beats_exact(quick_report: dict[str, Any]) -> None:
    data = quick_report["data"]["labeller"]
    sampled = data["sampled"]
    assert {r["source"] for r in sampled} == {"random walk", "mag3_spatial equilibria"}
    for r in sampled:
        assert r["min_deficit"] >= 0  # the sampled count never exceeds the exact maximum
        assert 0.0 <= r["error_rate"] <= 1.0 and r["us_per_curve"] > 0
    walk = sorted((r for r in sampled if r["source"] == "random walk"), key=lambda r: r["n_directions"])
    assert walk[-1]["error_rate"] <= walk[0]["error_rate"]
    assert walk[0]["error_rate"] > 0  # random walks are hard for a coarse search
    assert all(r["curves_per_s"] > 0 for r in data["throughput"])


def test_solver_scaling_sweep(quick_report: dict[str, Any]) -> None:
    sweep = quick_report["data"]["solver"]["sweep"]
    assert [(r["scene"], r["n_joints"]) for r in sweep] == [
        (scene, n) for scene in ("mag3_planar", "tendon_spatial") for n in (20, 40)
    ]
    assert all(r["converged_stable_rate"] == 1.0 and r["us_per_sample_iteration"] > 0 for r in sweep)
    assert all(r["fused_converged_stable_rate"] == 1.0 for r in sweep)  # both kernels (planar, spatial)


def test_solver_numbers_are_sane(quick_report: dict[str, Any]) -> None:
    res, tendons = quick_report["data"]["solver"]["results"]
    assert tendons["scene"] == "tendon_spatial" and tendons["field_max_T"] is None  # a scene without a field
    fu = tendons["fused"]  # the spatial kernel against the torch path in the same run
    assert fu["same_status_rate"] == 1.0 and fu["same_iterations_rate"] == 1.0
    assert fu["max_abs_dtheta_vs_torch"] <= 1e-10
    assert res["scene"] == "mag3_planar" and res["n"] == 200 and res["n_scipy"] == 5
    assert res["torch_f64"]["converged_stable_rate"] == 1.0
    assert res["scipy"]["converged_stable_rate"] == 1.0
    assert res["comparison"]["branch_agreement_rate"] == 1.0
    assert res["comparison"]["throughput_ratio_torch_over_scipy"] > 1.0
    assert res["torch_f32"]["max_tip_diff_over_L"] < 1e-4
    assert 0.0 <= res["torch_direct"]["branch_agreement_rate"] <= 1.0
    direct, cd = res["scipy_direct"], res["comparison_direct"]
    assert direct["start"] == "rest state, full actuation" and direct["gtol_final"] == 1e-8
    assert direct["converged_stable_rate"] == 1.0 and direct["mean_increments"] == 1.0
    assert res["scipy"]["mean_increments"] > 1.0  # the continuation baseline ramps
    assert cd["branch_agreement_rate"] == 1.0 and cd["branch_agreement_with_torch_direct"] == 1.0
    assert cd["throughput_ratio_torch_over_scipy_direct"] > 1.0
    text = quick_report["md"].read_text()
    assert "torch / scipy direct" in text and "torch / scipy continuation" in text


@pytest.mark.parametrize(("beta", "phi_deg"), [(0.5, 150.0), (2.0, 90.0), (3.0, 135.0)])
def test_scipy_direct_baseline_against_the_tip_magnet_reference(beta: float, phi_deg: float) -> None:
    """The direct baseline (trust-exact from rest, gtol 1e-8 EI/L) lands on an exact PRB equilibrium of a
    tip magnet: θ_L = β sin(φ − θ_L) (a root of the analytic equation, stable), for any N."""
    from morphnet.bench.prb import field_for, tip_magnet_scene
    from morphnet.bench.solver import scipy_solve
    from morphnet.physics.equilibrium import SolverOptions
    from morphnet.references import tip_magnet_is_stable, tip_magnet_tip_angles

    scene = tip_magnet_scene(10)
    phi = math.radians(phi_deg)
    res = scipy_solve(scene, field_for(beta, phi)[None], SolverOptions(), 200, continuation=False)
    theta_tip = float(res.theta[0].sum())  # planar: the tip angle is the sum of the joint angles
    roots = tip_magnet_tip_angles(beta, phi)
    assert float(np.min(np.abs(roots - theta_tip))) < 1e-7, (theta_tip, roots)
    assert bool(res.stable[0]) and tip_magnet_is_stable(theta_tip, beta, phi)
    assert res.increments[0] == 1


@pytest.mark.parametrize(
    "override", ["bogus=1", "prb.bogus=1", "solver.n_scipy=3", "labeller.equilibria.x=1"]
)
def test_unknown_keys_are_rejected(override: str) -> None:
    with pytest.raises(ConfigCompositionException):
        _compose([override])


def test_unknown_suite_is_an_error(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="unknown suite 'nope'"):
        run(_compose(["suites=[nope]", f"out={tmp_path}"]))


def test_a_failing_suite_is_reported_and_the_others_kept(tmp_path: Path) -> None:
    cfg = _compose(
        [
            "suites=[prb,labeller]",
            f"out={tmp_path}",
            "prb.cases=[nope]",
            "labeller.n_fixed=1000",
            "labeller.n_max=100",
            "labeller.n_sampled=50",
            "labeller.n_directions=[20]",
            "labeller.repeats=1",
            "labeller.equilibria.n=0",
            "labeller.robustness.n=0",
        ],
    )
    text = run(cfg).read_text()
    data = json.loads((tmp_path / "report.json").read_text())
    assert "unknown case 'nope'" in data["prb"]["error"]
    assert "The suite failed" in text and "| prb | failed: ValueError" in text
    assert "error" not in data["labeller"] and (tmp_path / "labeller_sampled_vs_exact.png").exists()


def test_surrogate_suite_quick(tmp_path: Path) -> None:
    """Run as the console script does: inside an initialised Hydra (the suite composes morphnet-train)."""
    threads = torch.get_num_threads()
    overrides = ["suites=[surrogate]", "quick=true", f"out={tmp_path}", "surrogate.quick_overrides.epochs=2"]
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        text = run(compose("bench", overrides=overrides)).read_text()
    torch.set_num_threads(threads)
    data = json.loads((tmp_path / "report.json").read_text())["surrogate"]
    assert "error" not in data, data.get("traceback")
    (row,) = data["rows"]
    assert row["n_train"] == 19_000 and row["fit_seconds"] > 0
    assert all(0.5 < v["accuracy"] <= 1.0 for k, v in row["test"].items() if k != "regression")
    assert max(row["predict_samples_per_s"].values()) > max(
        data["throughput"]["exact_samples_per_s"].values()
    )
    assert (tmp_path / "surrogate_accuracy_throughput.png").exists() and "## surrogate" in text


def test_certify_suite_quick(tmp_path: Path) -> None:
    """The certify suite at quick sizes: every scene measured, no certified label differs from its reference,
    and the tangent bound held on every link of the warm-started PRB reference."""
    text = run(_compose(["suites=[certify]", "quick=true", f"out={tmp_path}"])).read_text()
    data = json.loads((tmp_path / "report.json").read_text())["certify"]
    assert "error" not in data, data.get("traceback")
    scenes = {r["scene"]: r for r in data["scenes"]}
    assert set(scenes) == {"mag3_planar", "tdcr_2seg", "mag3_spatial"}
    for r in scenes.values():
        assert sum(r["certified_wrong"].values()) == 0, r
        assert r["certified_rate"]["initial"] > 0.8, r
    assert scenes["mag3_spatial"]["bound_ratio_max"] < 1
    assert "certified but wrong" in text


def test_datagen_suite_quick(tmp_path: Path) -> None:
    """The datagen suite at small sizes: every stage timed, the file written, two shards merged, and the
    memory runs in fresh processes."""
    overrides = [
        "suites=[datagen]",
        "quick=true",
        f"out={tmp_path}",
        "datagen.block_size=1024",
        "datagen.threads=1",
        "datagen.quick_overrides.n=2048",
        "datagen.quick_overrides.rss_n=[2048]",
        "datagen.quick_overrides.chunk_size=2048",
        "datagen.quick_overrides.rss_chunk_size=2048",
    ]
    threads = torch.get_num_threads()
    text = run(_compose(overrides)).read_text()
    assert torch.get_num_threads() == threads  # the suite's own thread count is undone
    data = json.loads((tmp_path / "report.json").read_text())["datagen"]
    assert "error" not in data, data.get("traceback")
    stages = data["stage_s_per_sample"]
    assert set(stages) == {"sample", "solve", "label_initial", "label_distal", "label_max", "certify"}
    assert all(v > 0 for v in stages.values())
    th = data["throughput"]
    assert th["n"] == 2048 and th["converged_rate"] == 1.0 and 50 < th["bytes_per_sample"] < 1000
    assert th["end_to_end_samples_per_s"] > 0 and th["compute_samples_per_s"] > 0
    assert data["parallel"]["procs"] == 2 and len(data["parallel"]["shard_wall_s"]) == 2
    floor, job = data["memory"]
    assert floor["n"] == 0 and job["n"] == 2048
    assert job["bytes_per_sample"] == pytest.approx(th["bytes_per_sample"], rel=0.01)  # the same job
    assert 0 < floor["own_peak_rss_mib"] <= job["own_peak_rss_mib"] <= job["peak_rss_mib"]
    assert "## datagen" in text and "shard processes × 1 thread" in text


def test_hybrid_suite_quick(tmp_path: Path) -> None:
    """The hybrid suite at small sizes, inside an initialised Hydra as the console script runs it (the
    suite composes morphnet-train): δ = 0 solves every sample, larger δ fall back less."""
    threads = torch.get_num_threads()
    overrides = [
        "suites=[hybrid]",
        "quick=true",
        f"out={tmp_path}",
        "hybrid.quick_overrides.data.n_train=4000",
        "hybrid.quick_overrides.data.n_test=1000",
        "hybrid.quick_overrides.data.epochs=2",
        "hybrid.quick_overrides.n_fresh=1000",
    ]
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        text = run(compose("bench", overrides=overrides)).read_text()
    assert torch.get_num_threads() == threads
    data = json.loads((tmp_path / "report.json").read_text())["hybrid"]
    assert "error" not in data, data.get("traceback")
    assert data["config"]["data"]["n_train"] == 4000 and data["config"]["data"]["models"] == [[64, 3]]
    assert data["n_calibration"] > 900 and data["surrogate_samples_per_s"] > data["exact_samples_per_s"]
    average = [r for r in data["rows"] if r["confidence"] is None]
    assert [r["error_rate"] for r in average] == [0.0, 1e-4, 1e-3, 1 / (data["n_calibration"] + 1)]
    zero = average[0]
    assert zero["fallback_rate"] == 1.0 and zero["agreement"] > 0.999
    by_rate = sorted(average, key=lambda r: r["error_rate"])
    assert all(a["fallback_rate"] >= b["fallback_rate"] for a, b in itertools.pairwise(by_rate))
    assert [r["error_rate"] for r in data["rows"] if r["confidence"] == 0.95] == [1e-4, 1e-3]
    assert all(r["samples_per_s"] > 0 for r in data["rows"]) and "## hybrid" in text


def test_dynamics_suite_quick(tmp_path: Path) -> None:
    """The dynamics suite at small sizes (PyElastica skipped): the PRB's tip error against the modal
    solution shrinks with the step, throughput rows for both chains, fixed and adaptive steps on a snap, and a
    rotation map in which some landings differ from the trace."""
    overrides = [
        "suites=[dynamics]",
        "quick=true",
        f"out={tmp_path}",
        "dynamics.quick_overrides.elastica_elements=[]",
    ]
    text = run(_compose(overrides)).read_text()
    data = json.loads((tmp_path / "report.json").read_text())["dynamics"]
    assert "error" not in data, data.get("traceback")
    acc = {(r["n"], r["steps_per_period"]): r["error"] for r in data["accuracy"]}
    assert acc[20, 40] < acc[20, 20] < 0.1
    assert {r["planar"] for r in data["throughput"]} == {True, False}
    assert {r["backend"] for r in data["throughput"]} == {"torch", "fused", "fused (full Newton)"}
    assert all(r["failed_rate"] == 0 for r in data["throughput"])
    assert data["elastica"] is None and "PyElastica rows skipped" in text
    assert (tmp_path / "dynamics_error_time.png").exists()
    snap = {r["setting"]: r for r in data["adaptive"] if r["backend"] == "auto" and r["batch"] == 1}
    assert {(r["backend"], r["batch"]) for r in data["adaptive"]} == {("auto", 1), ("torch", 1), ("auto", 4)}
    assert snap["T1/80"]["error"] < snap["T1/20"]["error"] and snap["rtol 0.0001"]["error"] < 1e-3
    assert 0 < data["map"]["changed_fraction"] < 1 and data["map"]["cells"] == 6
    assert (tmp_path / "dynamics_rotation_map.png").stat().st_size > 1000 and "Dynamic morphology map" in text
