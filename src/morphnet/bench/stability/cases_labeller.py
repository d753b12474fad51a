"""Stability case of the labeller: ``morse_degenerate``."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from morphnet.bench.report import Echo, style_axes
from morphnet.bench.stability import common
from morphnet.bench.stability.common import CaseResult
from morphnet.morphology import morse


def case_morse_degenerate(p: Mapping[str, Any], rng: np.random.Generator, echo: Echo) -> CaseResult:
    tol = float(p["label_tol"])
    res = CaseResult(
        "Near-degenerate Morse labels",
        "Tip magnet (planar, β = 2) with the field chosen so that the tip angle is θ_L = π/2 ± ε: the tip "
        "tangent is ε from the plane ⟂ the base tangent, so the `initial` label is 1 (C) for +ε and 0 (J) "
        "for "
        f"−ε and the margin is |ε|. A label is ambiguous when its margin < tol = {tol:g}. 'wrong unflagged' "
        "counts labels that differ from the exact one without the ambiguous flag (must be 0 where "
        "|ε| > solver error). Second table: the three-magnet spatial robot in in-plane fields plus an "
        "out-of-plane component δ·|B|, labelled with the exact `max` strategy: nearly planar curves have "
        "their maximal count in tiny cells near the plane normal.",
    )
    header = [
        "dtype",
        "|ε|",
        "labels (−ε, +ε)",
        "exact",
        "margins (−ε, +ε)",
        "ambiguous",
        "wrong unflagged",
        "solver status",
        "max |θ_L − ref|",
    ]
    rows: list[list[Any]] = []
    eps_list = [float(e) for e in p["eps"]]
    scene = common.tip_magnet_scene(common.rod(int(p["n_joints"])))
    beta = 2.0
    thetas: list[float] = []
    for e in eps_list:
        thetas += [math.pi / 2 - e, math.pi / 2 + e]
    phis = [t + math.asin(t / beta) for t in thetas]
    u = np.stack([common.field_for(beta, x) for x in phis])
    for dtype in p["dtypes"]:
        eq, st = common.solve_case(scene, u, dtype)
        d = morse.describe(eq.tangents, "initial", tol=tol)
        ang = common.tip_turning(eq)
        for i, e in enumerate(eps_list):
            sl = slice(2 * i, 2 * i + 2)
            cnt = d.count[sl].tolist()
            exact = [0, 1] if e > 0 else [0, 0]  # ε = 0: v·t_tip = 0 exactly, no sign change → 0
            amb = d.ambiguous[sl].tolist()
            wrong = sum(int(c != x and not a) for c, x, a in zip(cnt, exact, amb, strict=True))
            margins = d.margin[sl].double().tolist()
            status = " ".join("CUMF"[int(s)] for s in eq.status[sl])
            err = float(np.abs(ang[sl] - np.array(thetas[2 * i : 2 * i + 2])).max())
            res.records.append(
                {
                    "part": "planar",
                    "dtype": dtype,
                    "eps": e,
                    "labels": cnt,
                    "exact": exact,
                    "margins": margins,
                    "ambiguous": amb,
                    "wrong_unflagged": wrong,
                    "status": status,
                    "error": err,
                }
            )
            rows.append(
                [
                    dtype,
                    f"{e:.0e}",
                    f"{cnt[0]}, {cnt[1]}",
                    f"{exact[0]}, {exact[1]}",
                    f"{common.fmt(margins[0])}, {common.fmt(margins[1])}",
                    f"{int(amb[0])}, {int(amb[1])}",
                    wrong,
                    status,
                    err,
                ]
            )
        res.records.append({"part": "planar_batch", "dtype": dtype, **st})
        echo(
            f"morse_degenerate planar {dtype}: wrong unflagged "
            f"{sum(r['wrong_unflagged'] for r in res.records if r.get('dtype') == dtype and 'eps' in r)}"
        )
    res.tables.append((header, rows))
    # nearly planar spatial curves
    rows2 = res.table(
        ["δ (out of plane)"],
        [
            "mean max count",
            "count ≠ δ=0 count %",
            "ambiguous %",
            "changed & unflagged",
            "median margin (rad)",
        ],
    )
    ns = int(p["spatial_n_samples"])
    sc = common.mag3_scene(common.rod(int(p["spatial_n_joints"]), False))
    ang = rng.uniform(0, 2 * math.pi, ns)
    mag = rng.uniform(0.01, 0.08, ns)
    base_count = None
    for delta in map(float, p["deltas"]):
        uu = np.stack([mag * np.sin(ang), delta * mag, mag * np.cos(ang)], 1)
        eq, st = common.solve_case(sc, uu, "float64")
        d = morse.describe(eq.tangents, "max", tol=tol)
        counts = d.count.numpy()
        if base_count is None:
            base_count = counts
        changed = counts != base_count
        ambiguous = d.ambiguous.numpy()
        rec = res.record(
            st,
            part="spatial",
            delta=delta,
            dtype="float64",
            mean_count=float(counts.mean()),
            changed=float(changed.mean()),
            ambiguous=float(ambiguous.mean()),
            changed_unflagged=int((changed & ~ambiguous).sum()),
            median_margin=float(d.margin.median()),
        )
        rows2.append(
            [
                f"{delta:.0e}",
                *common.std_cells("float64", st),
                rec["mean_count"],
                100 * rec["changed"],
                100 * rec["ambiguous"],
                rec["changed_unflagged"],
                rec["median_margin"],
            ]
        )
        echo(
            f"morse_degenerate spatial δ={delta:g}: "
            f"changed {changed.mean():.3f} ambiguous {ambiguous.mean():.3f}"
        )
    exp = p["expect"]
    planar64, planar32 = (
        [r for r in recs if r.get("part") == "planar"] for recs in res.by_dtype("float64", "float32")
    )
    w64 = sum(r["wrong_unflagged"] for r in planar64)
    res.check(
        "float64: no wrong unflagged label",
        w64 <= int(exp["max_wrong_unflagged_float64"]),
        f"{w64} wrong unflagged",
    )
    flag_ok = all(
        all(a == (m < tol) for a, m in zip(r["ambiguous"], r["margins"], strict=True)) for r in planar64
    )
    res.check("ambiguous ⇔ margin < tol", flag_ok, f"{len(planar64)} rows")
    merr = max((abs(m - r["eps"]) for r in planar64 for m in r["margins"]), default=0.0)
    res.error_check([merr], float(exp["max_margin_error_float64"]), "float64 |margin − |ε||")
    bad32 = sorted({r["eps"] for r in planar32 if r["wrong_unflagged"]})
    err32 = max((r["error"] for r in planar32), default=float("nan"))
    ok32 = sorted({r["eps"] for r in planar32 if not r["wrong_unflagged"]})
    spatial = [r for r in res.records if r.get("part") == "spatial"]
    res.statements.append(
        f"**Morse labels**: in float64 the labeller's margin equals |ε| to {merr:.1g} rad and every label "
        "with "
        f"margin < {tol:g} is flagged ambiguous; no wrong label is left unflagged ({w64} of "
        f"{2 * len(planar64)}). "
        + (
            f"In float32 the solved tip angle is off by up to {err32:.2g} rad (solver tol 10⁻⁴ on the Newton "
            f"correction), more than tol = {tol:g}: labels at |ε| ∈ "
            f"{{{', '.join(f'{e:.0e}' for e in bad32)}}} are "
            f"wrong and not flagged (their margin is the solver's error, not ε); |ε| ∈ "
            f"{{{', '.join(f'{e:.0e}' for e in ok32)}}} are right or flagged. Label float32 solutions with "
            "`tol` ≥ 10⁻⁵ (above the float32 solution error) or re-solve near-degenerate ones in float64. "
            if planar32
            else ""
        )
        + (
            "Nearly planar spatial curves (exact `max`, out-of-plane field δ = "
            f"{min(r['delta'] for r in spatial):.0e}…{max(r['delta'] for r in spatial):.0e}·|B|): "
            + (
                f"the maximal count never changed and nothing was flagged ambiguous (median margin "
                f"{np.median([r['median_margin'] for r in spatial]):.2g} rad) — the tiny-cell case of the "
                "README's known limits did not occur for these shapes."
                if all(r["changed"] == 0 and r["ambiguous"] == 0 for r in spatial)
                else ", ".join(
                    f"δ = {r['delta']:.0e}: {100 * r['changed']:.0f} % change count, "
                    f"{100 * r['ambiguous']:.0f} % ambiguous, {r['changed_unflagged']} changed unflagged"
                    for r in spatial
                )
                + "."
            )
            if spatial
            else ""
        )
    )

    def plot(ax: Any) -> None:
        for dt, mk in (("float64", "o"), ("float32", "s")):
            rr = [r for r in res.records if r.get("part") == "planar" and r["dtype"] == dt and r["eps"] > 0]
            if not rr:
                continue
            eps = [r["eps"] for r in rr]
            ax.loglog(eps, [max(r["margins"][1], 1e-18) for r in rr], marker=mk, label=f"margin (+ε) {dt}")
            bad = [r["eps"] for r in rr if r["wrong_unflagged"]]
            if bad:
                ax.loglog(bad, bad, "rx", ms=10, label=f"wrong unflagged {dt}")
        lim = [min([*eps_list, 1e-12]), max(eps_list)]
        ax.loglog(lim, lim, "k:", label="margin = ε")
        ax.axhline(tol, color="grey", ls="--", label="ambiguity tol")
        style_axes(ax, "ε = θ_L − π/2 (rad)", "labeller margin (rad)", "near-degenerate labels", 6, None)

    res.plot = plot
    return res
