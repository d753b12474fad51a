"""The ``sensing`` suite of morphnet-bench at small sizes: figures, and numbers that must hold (noise-free
points give exact fits and labels; with noise, the persistence filter beats raw sign changes)."""

from __future__ import annotations

from pathlib import Path

from morphnet.bench import sensing


def test_sensing_suite_quick(tmp_path: Path) -> None:
    cfg = {
        "scenes": ["mag3_planar"],
        "noise": [0.0, 0.01],
        "n": 16,
        "n_max": 2,
        "throughput_n": 16,
        "quick_overrides": {"n": 12},
    }
    report = sensing.run(cfg, tmp_path, quick=True, echo=lambda _: None)
    assert [p.name for p in report.figures] == ["sensing_labels_vs_noise.png", "sensing_fit_vs_noise.png"]
    assert all(p.stat().st_size > 10_000 for p in report.figures)
    clean, noisy = report.data["cases"]
    assert clean["n"] == 12 and report.data["config"]["n"] == 12
    assert clean["fit_stats"]["tip_error_median"] < 1e-10
    assert all(clean[s]["fit"] == 0.0 for s in ("initial", "distal", "max"))
    assert noisy["initial"]["raw"] > noisy["initial"]["persistence"]
    assert report.data["throughput"]["fits_per_s"] > 0 and "Throughput on mag3_planar" in report.markdown
