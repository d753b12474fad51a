"""The stability suite: the case registry, per-case parameters, the figure and ``run`` (report and
statement assembly)."""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from morphnet.bench.report import Echo, SuiteReport, load_average, markdown_table, save_figure
from morphnet.bench.stability.cases_chain import case_joint_count, case_tendon_zigzag
from morphnet.bench.stability.cases_fields import case_pitchfork, case_strong_fields
from morphnet.bench.stability.cases_labeller import case_morse_degenerate
from morphnet.bench.stability.cases_stiffness import (
    case_stiff_segments,
    case_stiffness_scale,
    case_stiffness_spread,
)
from morphnet.bench.stability.common import (
    DTYPES,
    CaseResult,
    md_cell,
)

CASES: dict[str, Callable[[Mapping[str, Any], np.random.Generator, Echo], CaseResult]] = {
    "stiffness_spread": case_stiffness_spread,
    "stiffness_scale": case_stiffness_scale,
    "strong_fields": case_strong_fields,
    "pitchfork": case_pitchfork,
    "joint_count": case_joint_count,
    "stiff_segments": case_stiff_segments,
    "morse_degenerate": case_morse_degenerate,
    "tendon_zigzag": case_tendon_zigzag,
}
"""Case name → function ``(params, rng, echo) -> CaseResult``."""


# ------------------------------------------------------------------------------------------------- suite
def _case_params(cfg: Mapping[str, Any], name: str, quick: bool) -> dict[str, Any]:
    node = dict(cfg.get(name) or {})
    q = dict(node.pop("quick", None) or {})
    params = {**node, **(q if quick else {})}
    params.setdefault("dtypes", list(cfg.get("dtypes", ["float64", "float32"])))
    for dt in params["dtypes"]:
        if dt not in DTYPES:
            raise ValueError(f"stability.{name}.dtypes: unknown dtype {dt!r} (known: {', '.join(DTYPES)})")
    return params


def _figure(results: Mapping[str, CaseResult], out_dir: Path) -> Path | None:

    import matplotlib.pyplot as plt

    panels = [r for r in results.values() if r.plot is not None]
    if not panels:
        return None
    cols = 3
    rows = -(-len(panels) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(5.2 * cols, 4.2 * rows), squeeze=False)
    for ax, r in zip(axes.flat, panels, strict=False):
        assert r.plot is not None
        r.plot(ax)
        ax.grid(True, which="both", alpha=0.3)
    for ax in list(axes.flat)[len(panels) :]:
        ax.set_visible(False)
    return save_figure(fig, out_dir / "stability.png", dpi=110)


def run(cfg: Mapping[str, Any], out_dir: Path, quick: bool, echo: Echo = print) -> SuiteReport:
    """Run the stability cases named in ``cfg["cases"]`` and return the report section.

    Args:
        cfg: the ``stability`` section (``conf/bench/stability.yaml``): ``cases``, ``seed``, ``dtypes`` and
            one mapping per case (its ``quick`` sub-mapping overrides entries when ``quick``).
        out_dir: report folder; ``stability.png`` is written into it.
        quick: small sizes (tests, ``pipeline=quick``).
        echo: progress printer.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    names = [str(c) for c in cfg.get("cases", list(CASES))]
    unknown = [c for c in names if c not in CASES]
    if unknown:
        raise ValueError(f"stability.cases: unknown case {unknown[0]!r} (known: {', '.join(CASES)})")
    seeds = np.random.SeedSequence(int(cfg.get("seed", 0))).spawn(len(CASES))
    load_start = load_average()
    t_start = time.perf_counter()
    results: dict[str, CaseResult] = {}
    seconds: dict[str, float] = {}
    for name in names:
        params = _case_params(cfg, name, quick)
        t0 = time.perf_counter()
        echo(f"case {name} (load {load_average()})")
        results[name] = CASES[name](params, np.random.default_rng(seeds[list(CASES).index(name)]), echo)
        seconds[name] = time.perf_counter() - t0
    total = time.perf_counter() - t_start
    load_end = load_average()
    figure = _figure(results, out_dir)

    n_samples = sum(int(r.get("n", 0)) for res in results.values() for r in res.records if "n" in r)
    nan_total = sum(int(r.get("nonfinite_unflagged", 0)) for res in results.values() for r in res.records)
    inc_total = sum(int(r.get("inconsistent", 0)) for res in results.values() for r in res.records)
    checks: list[list[Any]] = [
        [
            "all",
            "no non-finite output left unflagged",
            "pass" if nan_total == 0 else "FAIL",
            f"{nan_total} of {n_samples} samples",
        ],
        [
            "all",
            "converged ⇒ residual ≤ limit and λ_min > 0",
            "pass" if inc_total == 0 else "FAIL",
            f"{inc_total} of {n_samples} samples",
        ],
    ]
    for name, res in results.items():
        checks += [[name, what, "pass" if ok else "FAIL", detail] for what, ok, detail in res.checks]
    passed = all(c[2] == "pass" for c in checks)

    parts = [
        "How the batched solver and the labeller behave on stiff and extreme cases. Every row: samples, "
        "converged / stable rates, flagged counts (UNSTABLE, MAX_ITER, FAILED), the largest residual ‖∇U‖ "
        "(EI/L) of the converged samples, condition numbers at the solution of the stiffness-scaled Hessian "
        "Ĥ = K^-½ H K^-½ (median and max over converged samples) and of the raw non-dimensional H, "
        "non-finite outputs not flagged FAILED ('NaN unfl.', must be 0), converged samples that break the "
        "residual/definiteness contract ('incons.', must be 0), milliseconds per equilibrium (batch wall "
        "time "
        "/ samples, 1 torch thread unless set otherwise) and the error against a reference.",
        "",
        f"quick={quick}; {n_samples} equilibria in {total:.1f} s; torch {torch.__version__}, "
        f"{torch.get_num_threads()} thread(s); load average (1, 5, 15 min) {load_start} at the start, "
        f"{load_end} at the end (shared machine: times are upper bounds of a quiet one).",
        "",
        "### Where the method stops being reliable",
        "",
    ]
    for res in results.values():
        parts += [f"* {s}" for s in res.statements]
    parts += [
        f"* **No NaN or inf ever left unflagged**: {nan_total} of {n_samples} samples (every non-finite "
        "state "
        f"is FAILED), and {inc_total} converged samples violate the residual or definiteness contract.",
        "",
        "### Checks (documented minimums, `conf/bench/stability.yaml` → `expect`)",
        "",
        markdown_table(
            ["case", "check", "result", "measured"], [[md_cell(c) for c in row] for row in checks]
        ),
        "",
    ]
    for name, res in results.items():
        parts += [f"### {res.title} (`{name}`, {seconds[name]:.1f} s)", "", res.text, ""]
        for header, rows in res.tables:
            parts += [
                markdown_table([md_cell(h) for h in header], [[md_cell(c) for c in row] for row in rows]),
                "",
            ]
    data = {
        "quick": quick,
        "seconds": total,
        "case_seconds": seconds,
        "load_start": load_start,
        "load_end": load_end,
        "samples": n_samples,
        "nonfinite_unflagged": nan_total,
        "inconsistent": inc_total,
        "passed": passed,
        "checks": checks,
        "statements": [s for res in results.values() for s in res.statements],
        "cases": {name: res.records for name, res in results.items()},
    }
    echo(f"stability: {n_samples} equilibria in {total:.1f} s, checks {'pass' if passed else 'FAIL'}")
    return SuiteReport(
        name="stability", markdown="\n".join(parts), figures=[figure] if figure else [], data=data
    )
