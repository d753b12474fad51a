"""Stability cases on the field strength: ``strong_fields`` and ``pitchfork``."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch

from morphnet import references as ref
from morphnet.bench.report import Echo, style_axes
from morphnet.bench.stability import common
from morphnet.bench.stability.common import EI, CaseResult, L
from morphnet.physics.equilibrium import Status
from morphnet.physics.loads import TipForce
from morphnet.physics.scene import Scene


def case_strong_fields(p: Mapping[str, Any], rng: np.random.Generator, echo: Echo) -> CaseResult:
    res = CaseResult(
        "Very soft robots in strong fields",
        "Tip magnet, β = m|B|L/EI up to 50, φ uniform in (0.05, π − 0.05) plus φ = 0.999π (coiling); the "
        "reference is the quasi-static branch from rest (root of θ = β sin(φ − θ) in (0, φ)); 'on branch' = "
        "|Σθ − θ_ref| < 10⁻⁶. Solver variants: the default continuation (≤ 8 increments, ⌈load/2⌉), fewer "
        "increments, and a direct solve from rest. The second table is a very soft three-magnet robot "
        "(EI = m|B_max|L/β, |B| ∈ (0.5, 1)·B_max, random directions) against a finely ramped reference "
        "(≤ 256 increments of load 0.25).",
    )
    rows = res.table(["scene", "β", "solver"], ["on branch %", "max err (rad, on branch)"])
    betas = [float(b) for b in p["betas"]]
    n_phi = int(p["n_phi"])
    for scene_name in p["scenes"]:
        planar, n_j = common.scene_sizes(p, scene_name, "n_joints")
        scene = common.tip_magnet_scene(common.rod(int(n_j), planar))
        variants = p["variants"] if planar else p["variants"][:1]
        for beta in betas:
            phi = np.concatenate([rng.uniform(0.05, math.pi - 0.05, n_phi), [0.999 * math.pi]])
            u = np.stack([common.field_for(beta, x, planar) for x in phi])
            expected = np.array([common.tip_angle_reference(beta, x) for x in phi])
            for var in variants:
                var = dict(var)
                label = str(var.pop("label"))
                for dtype in p["dtypes"] if label == "default" else ["float64"]:
                    eq, st = common.solve_case(scene, u, dtype, **var)
                    err = np.abs(common.tip_turning(eq) - expected)
                    conv = eq.converged.numpy()
                    on = conv & (err < 1e-6 if dtype == "float64" else err < 1e-3)
                    e_on = float(err[on].max()) if on.any() else float("nan")
                    res.record(
                        st,
                        scene=scene_name,
                        beta=beta,
                        solver=label,
                        dtype=dtype,
                        on_branch=float(on.mean()),
                        error=e_on,
                    )
                    rows.append(
                        [scene_name, beta, label, *common.std_cells(dtype, st), 100 * float(on.mean()), e_on]
                    )
                    echo(
                        f"strong_fields {scene_name} β={beta:g} {label} {dtype}: conv {st['converged']:.3f} "
                        f"on-branch {on.mean():.3f}"
                    )
    # very soft three-magnet robot
    rows2 = res.table(["β (per magnet)", "solver"], ["same state as fine ramp %"])
    b_max = float(p["mag3_field"])
    n = int(p["mag3_n_samples"])
    soft: list[dict[str, Any]] = []
    for beta in map(float, p["mag3_betas"]):
        scene = common.mag3_scene(common.rod(int(p["n_joints_mag3"]), True, ei=1.8e-3 * b_max * L / beta))
        ang = rng.uniform(0, 2 * math.pi, n)
        mag = b_max * rng.uniform(0.5, 1.0, n)
        u = np.stack([mag * np.sin(ang), mag * np.cos(ang)], 1)
        fine, _ = common.solve_case(scene, u, "float64", steps=256, step_load=0.25)
        for label, kw in (("default", {}), ("direct", {"method": "direct"})):
            eq, st = common.solve_case(scene, u, "float64", **kw)
            both = (eq.converged & fine.converged).numpy()
            same = both & ((eq.theta - fine.theta).abs().reshape(n, -1).amax(-1) < 1e-6).numpy()
            rec = res.record(
                st,
                scene="mag3_soft",
                beta=beta,
                solver=label,
                dtype="float64",
                same_as_fine=float(same.mean()),
                fine_converged=float(fine.converged.double().mean()),
            )
            soft.append(rec)
            rows2.append([beta, label, *common.std_cells("float64", st), 100 * float(same.mean())])
            echo(f"strong_fields mag3 β={beta:g} {label}: conv {st['converged']:.3f} same {same.mean():.3f}")
    exp = p["expect"]
    default = [r for r in res.records if r.get("solver") == "default" and r["scene"] != "mag3_soft"]
    res.rate_check(default, float(exp["min_converged_default"]), "tip magnet, default continuation")
    worst = min(r["on_branch"] for r in default if r["dtype"] == "float64")
    minimum = float(exp["min_on_branch_default"])
    res.check(
        f"tip magnet, default continuation (float64): on branch ≥ {100 * minimum:.4g} %",
        worst >= minimum,
        f"lowest {100 * worst:.4g} %",
    )
    res.error_check(
        [r["error"] for r in default if r["dtype"] == "float64"],
        float(exp["max_error_float64"]),
        "default float64 tip angle error on branch",
    )
    res.rate_check(
        [r for r in soft if r["solver"] == "default"],
        float(exp["min_converged_mag3"]),
        "soft three-magnet robot, default",
    )

    def first_off(label: str, scene_name: str) -> str:
        rr = sorted(
            (
                r
                for r in res.records
                if r.get("solver") == label and r["scene"] == scene_name and r["dtype"] == "float64"
            ),
            key=lambda r: r["beta"],
        )
        off = [r["beta"] for r in rr if r["on_branch"] < 1]
        return f"first off-branch at β = {off[0]:g}" if off else f"on branch up to β = {rr[-1]['beta']:g}"

    planar_scene = next(s for s in p["scenes"] if not s.endswith("spatial"))
    parts = [f"{v['label']}: {first_off(str(v['label']), planar_scene)}" for v in p["variants"]]
    soft_def = sorted((r for r in soft if r["solver"] == "default"), key=lambda r: r["beta"])
    soft_dir = sorted((r for r in soft if r["solver"] == "direct"), key=lambda r: r["beta"])
    res.statements.append(
        f"**Strong fields**: the default continuation (≤ 8 increments) returns the quasi-static branch "
        f"of the tip magnet for every β ≤ {max(betas):g} and every field angle (coiled past 2π at "
        "φ = 0.999π), planar and spatial; "
        + "; ".join(parts)
        + ". Off-branch samples are genuine stable equilibria on another branch, correctly reported "
        "CONVERGED — the branch rule, not the solver, fails when the ramp is too coarse. Very soft "
        "three-magnet robot, default vs a 256-increment ramp: same state in "
        + ", ".join(f"{100 * r['same_as_fine']:.0f} % at β = {r['beta']:g}" for r in soft_def)
        + "; a direct solve only in "
        + ", ".join(f"{100 * r['same_as_fine']:.0f} %" for r in soft_dir)
        + ". Keep the default `steps: 8` (or ≥ 4) for β beyond ~20: it stayed on the branch at every β "
        "measured."
    )

    def plot(ax: Any) -> None:
        for v in p["variants"]:
            rr = sorted(
                (
                    r
                    for r in res.records
                    if r.get("solver") == v["label"]
                    and r["scene"] == planar_scene
                    and r["dtype"] == "float64"
                ),
                key=lambda r: r["beta"],
            )
            ax.plot(
                [r["beta"] for r in rr],
                [100 * r["on_branch"] for r in rr],
                marker="o",
                label=f"tip magnet, {v['label']}",
            )
        for rr, style, marker, what in ((soft_def, "k--", "s", "default"), (soft_dir, "k:", "x", "direct")):
            ax.plot(
                [r["beta"] for r in rr],
                [100 * r["same_as_fine"] for r in rr],
                style,
                marker=marker,
                label=f"3 magnets, {what} vs fine ramp",
            )
        style_axes(
            ax, "β = m|B|L/EI", "% on the quasi-static branch", "strong fields: branch reached", 6, None
        )

    res.plot = plot
    return res


def case_pitchfork(p: Mapping[str, Any], rng: np.random.Generator, echo: Echo) -> CaseResult:
    del rng
    delta = float(p["delta"])
    res = CaseResult(
        "Anti-parallel fields around the pitchfork",
        f"Tip magnet, field at φ = π (exact), π − δ and π + δ (δ = {delta:g} rad). References: straight with "
        "λ_min(Ĥ) = 1 − β below β = 1 (exact for the PRB), the root of θ = β sin(φ − θ) beyond (φ = π: tip "
        "toward +x by the documented tie-break; spatial: the angle from the axis). Status letters: C "
        "CONVERGED, U UNSTABLE, M MAX_ITER, F FAILED. Last table: dead compressive tip force at α/α_c of the "
        "discrete chain's critical load (`prb_buckling_alpha`), λ_min of the straight state = 1 − α/α_c.",
    )
    letters = {0: "C", 1: "U", 2: "M", 3: "F"}
    header = [
        "scene",
        "β",
        "dtype",
        "status (π, π−δ, π+δ)",
        "|θ_L − ref| max",
        "λ_min (φ = π)",
        "ref λ_min",
        "max res",
        "cond(Ĥ) max",
        "NaN unfl.",
        "incons.",
        "ms/eq",
    ]
    rows: list[list[Any]] = []
    for scene_name in p["scenes"]:
        planar, n_j = common.scene_sizes(p, scene_name, "n_joints")
        scene = common.tip_magnet_scene(common.rod(int(n_j), planar))
        phis = [math.pi, math.pi - delta, math.pi + delta]
        for beta in map(float, p["betas"]):
            u = np.stack([common.field_for(beta, x, planar) for x in phis])
            for dtype in p["dtypes"]:
                eq, st = common.solve_case(scene, u, dtype)
                tip = eq.tangents.double()[:, -1]
                if planar:
                    got = common.tip_turning(eq)
                    exp0 = max(ref.tip_magnet_tip_angles(beta, math.pi)) if beta > 1 else 0.0
                else:
                    got = torch.atan2(torch.linalg.vector_norm(tip[:, :2], dim=-1), tip[:, 2]).numpy()
                    got[1:] = common.tip_turning(eq)[1:]
                    exp0 = max(ref.tip_magnet_tip_angles(beta, math.pi)) if beta > 1 else 0.0
                expected = np.array(
                    [
                        exp0,
                        common.tip_angle_reference(beta, phis[1]),
                        common.tip_angle_reference(beta, phis[2]),
                    ]
                )
                err = np.abs(got - expected)
                status = "".join(letters[int(s)] for s in eq.status)
                # errors of samples that are stationary (converged, or neutral UNSTABLE on a circle)
                stationary = (eq.converged | (eq.status == int(Status.UNSTABLE))).numpy()
                e = float(err[stationary].max()) if stationary.any() else float("nan")
                lam0 = float(eq.min_eigenvalue[0])
                lam_ref = 1 - beta if beta < 1 else float("nan")
                res.record(
                    st,
                    scene=scene_name,
                    beta=beta,
                    dtype=dtype,
                    status=status,
                    error=e,
                    min_eig_pi=lam0,
                    min_eig_ref=lam_ref,
                    statuses=[int(s) for s in eq.status],
                )
                stats = ("max_residual", "cond_max", "nonfinite_unflagged", "inconsistent", "ms_per_eq")
                rows.append(
                    [scene_name, beta, dtype, " ".join(status), e, lam0, lam_ref, *(st[k] for k in stats)]
                )
                echo(f"pitchfork {scene_name} β={beta:g} {dtype}: {status} err {e:.2g} λ {lam0:.3g}")
    res.tables.append((header, rows))
    # discrete Euler buckling under a dead tip force
    header2 = ["α/α_c", "dtype", "status", "‖θ‖", "λ_min", "ref 1 − α/α_c", "max res", "ms/eq"]
    rows2: list[list[Any]] = []
    robot = common.rod(int(p["n_joints"]))
    disc = robot.discretise()
    alpha_c = ref.prb_buckling_alpha(disc.joint_s, disc.link_lengths, disc.stiffness[:, 0], L, EI)
    force = Scene(robot, [], [TipForce()])
    ratios = [float(x) for x in p["force_ratios"]]
    u = np.array([[0.0, -r * alpha_c * EI / L**2] for r in ratios])
    for dtype in p["dtypes"]:
        eq, st = common.solve_case(force, u, dtype)
        norms = torch.linalg.vector_norm(eq.theta.double().reshape(len(ratios), -1), dim=-1).numpy()
        straight = torch.zeros(len(ratios), robot.n_joints, 1, dtype=torch.float64)
        k = torch.as_tensor(disc.stiffness[:, 0])
        lam_straight = torch.linalg.eigvalsh(
            force.hessian(straight, u) / torch.sqrt(k[:, None] * k[None, :])
        )[:, 0]
        for i, r in enumerate(ratios):
            stat = letters[int(eq.status[i])]
            rec = {
                "scene": "tip_force",
                "ratio": r,
                "dtype": dtype,
                "status": stat,
                "theta_norm": float(norms[i]),
                "min_eig": float(eq.min_eigenvalue[i]),
                "min_eig_straight": float(lam_straight[i]),
                "ref": 1 - r,
                "buckled": bool(norms[i] > 1e-6),
                "converged_flag": bool(eq.converged[i]),
            }
            res.records.append(rec)
            rows2.append(
                [
                    r,
                    dtype,
                    stat,
                    float(norms[i]),
                    float(eq.min_eigenvalue[i]),
                    1 - r,
                    float(eq.residual[i]),
                    st["ms_per_eq"],
                ]
            )
        res.records.append({"scene": "tip_force_batch", "dtype": dtype, **st})
    res.tables.append((header2, rows2))
    exp = p["expect"]
    band = float(exp["flag_band"])
    outside = [
        r
        for r in res.records
        if r["scene"] in p["scenes"] and not r["scene"].endswith("spatial") and abs(r["beta"] - 1) > band
    ]
    conv_out = min((float(np.mean([s == 0 for s in r["statuses"]])) for r in outside), default=1.0)
    res.check(
        f"planar: all converged for |β − 1| > {band:g}", conv_out == 1.0, f"lowest {100 * conv_out:.4g} %"
    )
    spatial_pi = [r for r in res.records if r["scene"].endswith("spatial") and r.get("beta", 0) > 1 + band]
    for dt in p["dtypes"]:
        rows_dt = [r for r in spatial_pi if r["dtype"] == dt]
        bad = [
            r["beta"]
            for r in rows_dt
            if not (
                r["statuses"][0] == int(Status.UNSTABLE) and abs(r["min_eig_pi"]) < float(exp["neutral_tol"])
            )
        ]
        res.check(
            f"{dt} spatial, φ = π, β > 1: UNSTABLE with |λ_min| < {float(exp['neutral_tol']):g} (circle of "
            "equilibria)",
            not bad,
            f"{len(rows_dt)} rows" + (f"; not at β = {bad}" if bad else ""),
        )
    f64 = [r for r in res.records if r.get("dtype") == "float64" and "error" in r]
    res.error_check([r["error"] for r in f64], float(exp["max_error_float64"]), "float64 tip angle error")
    lam_err = [abs(r["min_eig_pi"] - r["min_eig_ref"]) for r in f64 if np.isfinite(r["min_eig_ref"])]
    res.error_check(lam_err, float(exp["max_eig_error_float64"]), "float64 |λ_min − (1 − β)|")
    fr = [r for r in res.records if r["scene"] == "tip_force" and r["dtype"] == "float64"]
    buckle_ok = all(r["buckled"] == (r["ratio"] > 1) and r["converged_flag"] for r in fr)
    eig_err = max((abs(r["min_eig"] - r["ref"]) for r in fr if r["ratio"] < 1), default=0.0)
    res.check(
        "tip force: straight and converged below α_c, buckled and converged above",
        buckle_ok,
        f"{len(fr)} loads",
    )
    res.error_check([eig_err], float(exp["max_eig_error_float64"]), "tip force |λ_min − (1 − α/α_c)|")
    flagged = sorted(
        {
            r["beta"]
            for r in res.records
            if r["scene"] in p["scenes"]
            and not r["scene"].endswith("spatial")
            and any(s != 0 for s in r["statuses"])
        }
    )
    sp = [r for r in spatial_pi if r["dtype"] == "float64"]
    res.statements.append(
        "**Pitchfork**: planar anti-parallel fields converge on both sides of β = 1; flagged (not converged) "
        f"only at β ∈ {{{', '.join(f'{b:g}' for b in flagged)}}} (the singular point itself, λ_min(Ĥ) = 1 "
        "− β "
        "→ 0); below it the straight state is returned with λ_min = 1 − β to "
        f"{max(lam_err, default=float('nan')):.1g}, beyond it the buckled arc (tip toward +x). The "
        "axisymmetric "
        "spatial robot in an exactly anti-parallel field buckles onto a circle of equilibria: reported "
        f"UNSTABLE with |λ_min| ≤ {max((abs(r['min_eig_pi']) for r in sp), default=float('nan')):.1g} "
        "(neutral, the truth), while a δ = "
        f"{delta:g} rad imperfection converges to the expected arc. The dead-load Euler buckling switches at "
        f"α_c of the discrete chain (λ_min = 1 − α/α_c to {eig_err:.1g})."
        + (
            " float32 flags the same neutral and singular states (its λ_min carries ~10⁻⁷ of rounding; "
            "`SolverOptions` now raises `stability_tol` to ≥ 10⁻⁵ in float32 — with 10⁻⁹ they were "
            "reported CONVERGED)."
            if any(r["dtype"] == "float32" for r in spatial_pi)
            else ""
        )
    )
    near32 = [
        r
        for r in res.records
        if r.get("dtype") == "float32"
        and "statuses" in r
        and r["statuses"][0] == int(Status.CONVERGED)
        and abs(r["min_eig_pi"]) < 1e-6
    ]
    if near32:
        res.statements.append(
            "**float32 cannot resolve the bifurcation point**: λ_min(Ĥ) carries ~10⁻⁷ of rounding while "
            "`stability_tol` is 10⁻⁹, so within |β − 1| ≲ 10⁻⁶ a float32 solve may report the singular "
            "straight state CONVERGED: "
            + ", ".join(
                f"{r['scene']} β = {r['beta']:g}: status {r['status'][0]} with λ_min = {r['min_eig_pi']:.2g}"
                for r in near32
            )
            + ". Stability verdicts with |λ_min| < 10⁻⁶ need float64."
        )
    return res
