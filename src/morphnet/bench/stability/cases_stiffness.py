"""Stability cases on the stiffness profile: ``stiffness_spread``, ``stiffness_scale`` and
``stiff_segments``."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import torch

from morphnet.bench.report import Echo, style_axes
from morphnet.bench.stability import common
from morphnet.bench.stability.common import DTYPES, EI, CaseResult, L


def case_stiffness_spread(p: Mapping[str, Any], rng: np.random.Generator, echo: Echo) -> CaseResult:
    res = CaseResult(
        "Stiffness varying along the robot",
        "EI(s) = EI₀·r^(s/L − ½) (soft base, stiff tip for r > 1; r = 10⁸ spans 10⁻⁴…10⁴ EI₀). Tip magnet: "
        "random β_eff = m|B|Σ1/k_i ∈ (0.1, 5), φ ∈ (0.05, π − 0.05); the PRB tip angle solves "
        "θ = β_eff sin(φ − θ) exactly for any profile. Three-magnet robot: B ~ N(0, 20 mT) per component.",
    )
    rows = res.table(["scene", "ratio r"], ["tip angle err (rad)"])
    for ratio in map(float, p["ratios"]):
        for scene_name in p["scenes"]:
            planar, n_j, ns = common.scene_sizes(p, scene_name, "n_joints", "n_samples")
            robot = common.rod(int(n_j), planar, ei=common.spread_profile(ratio))
            expected = None
            if scene_name.startswith("tip"):
                scene = common.tip_magnet_scene(robot)
                u, expected = common.tip_magnet_fields(scene, *common.random_tip_loads(rng, int(ns)), planar)
            else:
                scene = common.mag3_scene(robot)
                u = common.random_fields(rng, int(ns), planar)
            for dtype in p["dtypes"]:
                eq, st = common.solve_case(scene, u, dtype)
                err = common.tip_error(eq, expected)
                res.record(st, scene=scene_name, ratio=ratio, dtype=dtype, error=err)
                rows.append([scene_name, f"{ratio:.0e}", *common.std_cells(dtype, st), err])
                echo(
                    f"stiffness_spread {scene_name} r={ratio:.0e} {dtype}: conv {st['converged']:.3f} "
                    f"cond {st['cond_max']:.3g} err {err:.2g}"
                )
    f64, f32 = res.dtype_checks(p["expect"], "tip angle error")
    top = max(float(r) for r in p["ratios"])
    hi = [r for r in res.records if r["ratio"] == top]
    res.statements.append(
        f"**Stiffness contrast along the robot is harmless in float64 up to {top:.0e}**: converged "
        f"{100 * min(r['converged'] for r in f64):.4g} % (float64) / "
        f"{100 * min((r['converged'] for r in f32), default=float('nan')):.4g} % (float32) in the lowest "
        "row; the "
        f"solver's Jacobi-scaled Hessian keeps cond(Ĥ) ≤ {max(r['cond_max'] for r in hi):.3g} at r = "
        f"{top:.0e} "
        f"while the raw Hessian reaches cond(H) = {max(r['cond_raw_max'] for r in hi):.3g}; the tip-magnet "
        f"angle is exact to {max(r['error'] for r in f64 if np.isfinite(r['error'])):.2g} rad (float64)."
        + "".join(
            f" float32 {r['scene']} at r = {r['ratio']:.0e}: {r['max_iter']} MAX_ITER of {r['n']} "
            f"({r['ms_per_eq']:.0f} ms/eq) — the arithmetic-mean EI used for scaling is "
            f"{common.rod(20, ei=common.spread_profile(r['ratio'])).nominal_EI / EI:.3g}× EI₀ "
            "(see stiff segments)."
            for r in f32
            if r["converged"] < 1
        )
    )

    def plot(ax: Any) -> None:
        for sc in p["scenes"]:
            for dt, ls in (("float64", "-"), ("float32", "--")):
                rr = [r for r in res.records if r["scene"] == sc and r["dtype"] == dt]
                if rr:
                    x = [r["ratio"] for r in rr]
                    ax.loglog(x, [r["cond_max"] for r in rr], ls, marker="o", label=f"cond(Ĥ) {sc} {dt}")
        rr = [r for r in res.records if r["dtype"] == "float64" and r["scene"] == p["scenes"][0]]
        ax.loglog(
            [r["ratio"] for r in rr],
            [r["cond_raw_max"] for r in rr],
            "k:",
            marker="x",
            label=f"cond(H) raw {p['scenes'][0]}",
        )
        converged = all(r["converged"] == 1 for r in res.records)
        title = "stiffness spread (all rows 100 % converged)" if converged else "stiffness spread"
        style_axes(
            ax, "stiffness ratio r along the robot", "condition number at the solution", title, 6, None
        )

    res.plot = plot
    return res


def case_stiffness_scale(p: Mapping[str, Any], rng: np.random.Generator, echo: Echo) -> CaseResult:
    res = CaseResult(
        "Overall stiffness scale",
        "Uniform EI = f·EI₀ with the field scaled by f (same dimensionless problem): the joint angles must "
        "not depend on f. Error: max |θ − θ(f = 1)| (rad) over samples converged in both.",
    )
    rows = res.table(["scene", "scale f"], ["max |Δθ| vs f = 1"])
    for scene_name in p["scenes"]:
        planar, n_j, ns = common.scene_sizes(p, scene_name, "n_joints", "n_samples")
        u0 = common.random_fields(rng, int(ns), planar)
        for dtype in p["dtypes"]:
            base = common.mag3_scene(common.rod(int(n_j), planar)).solve(
                torch.as_tensor(u0), dtype=DTYPES[dtype]
            )
            for f in map(float, p["factors"]):
                scene = common.mag3_scene(common.rod(int(n_j), planar, ei=EI * f))
                eq, st = common.solve_case(scene, u0 * f, dtype)
                both = (eq.converged & base.converged).numpy()
                delta = (eq.theta.double() - base.theta.double()).abs().reshape(len(u0), -1)
                err = float(delta[both].max()) if both.any() else float("nan")
                res.record(st, scene=scene_name, factor=f, dtype=dtype, error=err)
                rows.append([scene_name, f"{f:.0e}", *common.std_cells(dtype, st), err])
                echo(
                    f"stiffness_scale {scene_name} f={f:.0e} {dtype}: conv {st['converged']:.3f} "
                    f"err {err:.2g}"
                )
    res.rate_check(res.records, float(p["expect"]["min_converged"]), "all rows")
    f64, f32 = res.dtype_checks(p["expect"], "|Δθ|")
    fac = [float(f) for f in p["factors"]]
    res.statements.append(
        f"**Overall scale is exact**: EI and B scaled together by {min(fac):.0e}…{max(fac):.0e} change the "
        f"angles by ≤ {max(r['error'] for r in f64):.2g} rad (float64), "
        f"{max((r['error'] for r in f32), default=float('nan')):.2g} rad (float32) — internals are "
        "non-dimensional, so absolute stiffness never limits the method."
    )
    return res


def case_stiff_segments(p: Mapping[str, Any], rng: np.random.Generator, echo: Echo) -> CaseResult:
    res = CaseResult(
        "Magnet segments much stiffer than the matrix",
        "Three 2 mm magnet segments (at L/3, 2L/3 and ending at L) with EI ratio × the matrix, or rigid "
        "(`Magnet(..., length=2 mm)`, joints removed). Tip magnet with a 2 mm tip segment: the PRB tip angle "
        "solves θ = m|B|Σ(1/k_i) sin(φ − θ) exactly (random β ∈ (0.1, 5), φ ∈ (0.05, π − 0.05)). "
        "'max |θ| stiff joints' is the largest bending of a joint inside a stiff segment (mag3 rows).",
    )
    rows = res.table(["scene", "segments"], ["tip angle err (rad)", "max |θ| stiff joints"])
    variants: list[Any] = [float(r) for r in p["ratios"]] + ["rigid"]
    for scene_name in p["scenes"]:
        planar, n_j, ns = common.scene_sizes(p, scene_name, "n_joints", "n_samples")
        u_mag3 = common.random_fields(rng, int(ns), planar)
        beta, phi = common.random_tip_loads(rng, int(ns))
        for var in variants:
            rigid = var == "rigid"
            expected, stiff_mask = None, None
            if scene_name.startswith("tip"):
                tip_seg = ((L - 1e-3, 2e-3),)
                robot = common.rod(
                    int(n_j), planar, ei=None if rigid else common.segment_profile(float(var), tip_seg)
                )
                scene = common.tip_magnet_scene(robot, segment=2e-3 if rigid else 0.0)
                u, expected = common.tip_magnet_fields(scene, beta, phi, planar)
            else:
                profile = common.segment_profile(float(var)) if not rigid else None
                scene = common.mag3_scene(common.rod(int(n_j), planar, ei=profile), rigid=rigid)
                u = u_mag3
                if profile is not None:
                    stiff_mask = torch.as_tensor(profile(scene.discretisation.joint_s) > EI)
            for dtype in p["dtypes"]:
                eq, st = common.solve_case(scene, u, dtype)
                conv = eq.converged.numpy()
                err = common.tip_error(eq, expected)
                bend = float("nan")
                if stiff_mask is not None and bool(stiff_mask.any()) and conv.any():
                    bend = float(eq.theta.double()[torch.as_tensor(conv)][:, stiff_mask].abs().max())
                label = "rigid" if rigid else f"{float(var):.0e}×"
                res.record(st, scene=scene_name, segments=label, dtype=dtype, error=err, stiff_bend=bend)
                rows.append([scene_name, label, *common.std_cells(dtype, st), err, bend])
                echo(
                    f"stiff_segments {scene_name} {label} {dtype}: conv {st['converged']:.3f} "
                    f"cond {st['cond_max']:.3g} err {err:.2g}"
                )
    exp = p["expect"]
    f64, f32 = res.by_dtype("float64", "float32")
    lim32 = float(exp["float32_max_ratio"])
    ok32 = [r for r in f32 if r["segments"] == "rigid" or float(r["segments"].rstrip("×")) <= lim32]
    res.rate_check(f64, float(exp["min_converged_float64"]), "float64")
    res.rate_check(ok32, float(exp["min_converged_float32"]), f"float32, ratio ≤ {lim32:.0e} or rigid")
    res.error_check([r["error"] for r in f64], float(exp["max_error_float64"]), "float64 tip angle error")
    res.error_check(
        [r["error"] for r in ok32],
        float(exp["max_error_float32"]),
        f"float32 tip angle error, ratio ≤ {lim32:.0e} or rigid",
    )
    hi = [r for r in f64 if r["segments"] != "rigid"]
    bad32 = [r for r in f32 if r["converged"] < 1 or (np.isfinite(r["error"]) and r["error"] > 1e-3)]
    top = max(float(x) for x in p["ratios"])
    mean_ei = common.rod(int(p["n_joints"]), ei=common.segment_profile(top)).nominal_EI / EI
    res.statements.append(
        "**Stiff magnet segments**: in float64, ratios "
        f"{min(float(x) for x in p['ratios']):.0e}…{top:.0e} and rigid segments all converge "
        f"({100 * min(r['converged'] for r in f64):.4g} %), the exact tip angle to "
        f"{max(r['error'] for r in f64 if np.isfinite(r['error'])):.2g} rad; cond(Ĥ) ≤ "
        f"{max(r['cond_max'] for r in hi):.3g} while cond(H) reaches "
        f"{max(r['cond_raw_max'] for r in hi):.3g}. "
        + (
            "**float32 breaks down for stiff segments beyond ~10⁴×**: "
            + ", ".join(
                f"{r['scene']} {r['segments']}: {100 * r['converged']:.3g} % converged"
                + (
                    f", tip angle off by {r['error']:.2g} rad"
                    if np.isfinite(r["error"]) and r["error"] > 1e-3
                    else ""
                )
                for r in bad32
            )
            + ". The load levels that size the continuation use the harmonic-mean EI "
            "(`Robot.compliant_EI`), so the ramp is sized by the compliant matrix; the energy, however, is "
            f"scaled by the arithmetic-mean EI (`Robot.nominal_EI`, {mean_ei:.3g}× the matrix EI at "
            f"{top:.0e}), "
            "and the matrix's energy differences fall below the line search's absolute round-off floor "
            "10³·ε·(1 + |U|) (≈10⁻⁴ in float32; the likely source of the MAX_ITER). "
            "Use rigid segments (exact, well conditioned) or float64 there. "
            if bad32
            else ""
        )
        + "Rigid segments are the better model once the ratio exceeds ~10²: fewer joints, cond(Ĥ) ≈ cond(H)."
    )
    return res
