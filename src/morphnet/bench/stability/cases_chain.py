"""Stability cases on the discrete chain: ``joint_count`` and ``tendon_zigzag``."""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch

from morphnet import references as ref
from morphnet.bench.report import Echo, style_axes
from morphnet.bench.stability import common
from morphnet.bench.stability.common import EI, CaseResult, L
from morphnet.physics.equilibrium import Equilibrium, Status
from morphnet.physics.loads import Tendon
from morphnet.physics.scene import Scene


def case_joint_count(p: Mapping[str, Any], rng: np.random.Generator, echo: Echo) -> CaseResult:
    res = CaseResult(
        "Number of joints (and float32)",
        "Tip magnet at (β, φ) ∈ {(3, π/2), (5, 2.5), (2, 2), (10, 1)} (the PRB tip angle is exact for every "
        "N) and the three-magnet robot in random fields (N(0, 20 mT) per component). 'vs float64' is the "
        "largest tip distance / L between the float32 and float64 solutions of the same samples.",
    )
    rows = res.table(["scene", "N"], ["tip angle err (rad)", "tip Δ vs float64 (/L)"])
    cases = [(3.0, math.pi / 2), (5.0, 2.5), (2.0, 2.0), (10.0, 1.0)]
    for scene_name in p["scenes"]:
        planar, ns_list, ns = common.scene_sizes(p, scene_name, "n_joints", "n_samples")
        for n_j in map(int, ns_list):
            robot = common.rod(n_j, planar)
            expected = None
            if scene_name.startswith("tip"):
                scene = common.tip_magnet_scene(robot)
                u = np.stack([common.field_for(b, x, planar) for b, x in cases])
                expected = np.array([common.tip_angle_reference(b, x) for b, x in cases])
            else:
                scene = common.mag3_scene(robot)
                u = common.random_fields(rng, int(ns), planar)
            base: Equilibrium | None = None
            for dtype in p["dtypes"]:
                eq, st = common.solve_case(scene, u, dtype)
                err = common.tip_error(eq, expected)
                diff = float("nan")
                if dtype == "float64":
                    base = eq
                elif base is not None:
                    both = (eq.converged & base.converged).numpy()
                    if both.any():
                        d = (eq.positions.double()[:, -1] - base.positions[:, -1]).norm(dim=-1).numpy() / L
                        diff = float(d[both].max())
                res.record(st, scene=scene_name, N=n_j, dtype=dtype, error=err, vs_float64=diff)
                rows.append([scene_name, n_j, *common.std_cells(dtype, st), err, diff])
                echo(
                    f"joint_count {scene_name} N={n_j} {dtype}: conv {st['converged']:.3f} cond "
                    f"{st['cond_max']:.3g} {st['ms_per_eq']:.2f} ms/eq err {err:.2g} Δ32 {diff:.2g}"
                )
    f64, f32 = res.dtype_checks(p["expect"], "tip angle error")
    res.error_check(
        [r["vs_float64"] for r in f32], float(p["expect"]["max_float32_tip_diff"]), "float32 tip Δ/L"
    )
    mag = sorted((r for r in f64 if r["scene"] == "mag3_planar"), key=lambda r: r["N"])
    slope = float("nan")
    if len(mag) >= 2:
        slope = float(np.polyfit(np.log([r["N"] for r in mag]), np.log([r["cond_max"] for r in mag]), 1)[0])
    f32_mag = [r for r in sorted(f32, key=lambda r: r["N"]) if r["scene"] == "mag3_planar"]
    f32_mag = [f32_mag[0], f32_mag[-1]] if len(f32_mag) > 1 else f32_mag
    worst32 = max(f32, key=lambda r: r["vs_float64"] if np.isfinite(r["vs_float64"]) else -1, default=None)
    nmax = max(int(x) for x in p["n_joints"])
    res.statements.append(
        f"**Joint count**: N = 2…{nmax} planar and up to {max(int(x) for x in p['spatial_n_joints'])} "
        "spatial "
        f"converge ({100 * min(r['converged'] for r in f64):.4g} % float64, "
        f"{100 * min((r['converged'] for r in f32), default=float('nan')):.4g} % float32); cond(Ĥ) of the "
        f"three-magnet robot grows like N^{slope:.2f} (max {max(r['cond_max'] for r in mag):.3g} at N = "
        f"{mag[-1]['N']}). "
        + (
            f"float32 tip positions stay within {worst32['vs_float64']:.1g} L of float64 (worst: "
            f"{worst32['scene']}, N = {worst32['N']}); the float32 error grows with N, not with cond(Ĥ) "
            "(rounding accumulates along the chain: "
            + ", ".join(f"{r['vs_float64']:.1g} L at N = {r['N']}" for r in f32_mag)
            + "), and so does its residual floor (max "
            + ", ".join(f"{r['max_residual']:.1g} at N = {r['N']}" for r in f32_mag)
            + " EI/L). float32 is fine for shapes and for labels with margins ≳ 10⁻⁵ rad, not for "
            "sensitivities, residual tests or stability verdicts near λ_min = 0."
            if worst32
            else ""
        )
    )

    def plot(ax: Any) -> None:
        for sc in p["scenes"]:
            for dt, ls in (("float64", "-"), ("float32", "--")):
                rr = sorted(
                    (r for r in res.records if r["scene"] == sc and r["dtype"] == dt), key=lambda r: r["N"]
                )
                if rr:
                    ax.loglog(
                        [r["N"] for r in rr],
                        [r["cond_max"] for r in rr],
                        ls,
                        marker="o",
                        label=f"cond(Ĥ) {sc} {dt}",
                    )
        ax2 = ax.twinx()
        for sc in p["scenes"]:
            rr = sorted(
                (r for r in res.records if r["scene"] == sc and r["dtype"] == "float64"), key=lambda r: r["N"]
            )
            ax2.loglog(
                [r["N"] for r in rr], [r["ms_per_eq"] for r in rr], ":", marker="x", label=f"ms/eq {sc}"
            )
        ax2.set_ylabel("ms per equilibrium (float64, dotted)")
        ax2.legend(fontsize=6, loc="lower right")
        style_axes(
            ax, "number of joints N", "cond(Ĥ) at the solution", "joint count", 6, None, loc="upper left"
        )

    res.plot = plot
    return res


def case_tendon_zigzag(p: Mapping[str, Any], rng: np.random.Generator, echo: Echo) -> CaseResult:
    r_off = float(p["offset"])
    res = CaseResult(
        "Tendons across the zig-zag bound",
        f"Tendons at offset {1e3 * r_off:g} mm, terminated at the tip, in both routings: parallel to the "
        "backbone (continuum routing, the default) and straight between N equally spaced disks (one joint "
        "between neighbouring disks). Zig-zag number z = Σ_tendons T l²/(4EI) (l = L/N): the disk-routed "
        "chain has a minimum only for z < 1; the parallel routing's tendon energy is convex in the joint "
        "angles, so it has none. Planar: one tendon, T on a grid; spatial: three tendons at 120°, random "
        "tensions. Tip error against the continuum arc κ = Tr/EI (planar, converged samples, parallel "
        "routing).",
    )
    rows = res.table(
        ["scene", "routing", "N"], ["z range", "conv % (z < 1)", "conv % (z ≥ 1)", "tip err /L (max)"]
    )
    t_max = float(p["max_tension"])
    for scene_name in p["scenes"]:
        planar, ns_list = common.scene_sizes(p, scene_name, "n_joints")
        angles = (0.0,) if planar else (0.0, 2 * math.pi / 3, 4 * math.pi / 3)
        for n_j, routing in itertools.product(map(int, ns_list), ("parallel", "disks")):
            robot = common.rod(n_j, planar)
            disks = n_j if routing == "disks" else None
            scene = Scene(robot, [], [Tendon(r_off, a, routing=routing, disks=disks) for a in angles])
            if planar:
                u = np.linspace(t_max / int(p["n_tensions"]), t_max, int(p["n_tensions"]))[:, None]
            else:
                u = rng.uniform(0, t_max, size=(int(p["spatial_n_samples"]), 3))
            z = u.sum(1) * (L / n_j) ** 2 / (4 * EI)
            for dtype in p["dtypes"] if planar else p["dtypes"][:1]:
                eq, st = common.solve_case(scene, u, dtype, **dict(p.get("solver") or {}))
                conv = eq.converged.numpy()
                below, above = z < 1, z >= 1
                c_lo = float(conv[below].mean()) if below.any() else float("nan")
                c_hi = float(conv[above].mean()) if above.any() else float("nan")
                err = float("nan")
                if planar and routing == "parallel" and conv.any():
                    tips = eq.positions.double()[:, -1].numpy()
                    e = []
                    for i in np.nonzero(conv)[0]:
                        a = ref.tendon_arc(float(u[i, 0]), r_off, EI, L)
                        e.append(math.hypot(tips[i, 0] - a["x_L"], tips[i, 2] - a["z_L"]) / L)
                    err = float(max(e))
                res.record(
                    st,
                    scene=scene_name,
                    routing=routing,
                    N=n_j,
                    dtype=dtype,
                    conv_all=float(conv.mean()),
                    conv_below=c_lo,
                    conv_above=c_hi,
                    n_below=int(below.sum()),
                    n_above=int(above.sum()),
                    z_max=float(z.max()),
                    z_conv_max=float(z[conv].max()) if conv.any() else float("nan"),
                    z_fail_min=float(z[~conv].min()) if (~conv).any() else float("nan"),
                    error=err,
                    statuses_above=[int(s) for s in eq.status[torch.as_tensor(above)]],
                )
                rows.append(
                    [
                        scene_name,
                        routing,
                        n_j,
                        *common.std_cells(dtype, st),
                        f"{z.min():.2g}…{z.max():.2g}",
                        100 * c_lo,
                        100 * c_hi,
                        err,
                    ]
                )
                echo(
                    f"tendon {scene_name} {routing} N={n_j} {dtype}: conv z<1 {c_lo:.3f} z≥1 {c_hi:.3f} "
                    f"err {err:.2g}"
                )
    exp = p["expect"]
    parallel = [r for r in res.records if r["routing"] == "parallel"]
    worst_parallel = min((r["conv_all"] for r in parallel), default=1.0)
    res.check(
        "parallel routing: every sample converges, at every z",
        worst_parallel == 1.0,
        f"lowest {100 * worst_parallel:.4g} %",
    )
    err_parallel = max((r["error"] for r in parallel if np.isfinite(r["error"])), default=float("nan"))
    f64, all32 = ([r for r in recs if r["routing"] == "disks"] for recs in res.by_dtype("float64", "float32"))
    lo = [r["conv_below"] for r in f64 if np.isfinite(r["conv_below"])]
    lowest = min(lo, default=1.0)
    minimum = float(exp["min_converged_below"])
    res.check(
        f"disks, float64, z < 1: converged ≥ {100 * minimum:.4g} %",
        lowest >= minimum,
        f"lowest {100 * lowest:.4g} %",
    )
    z_flag = float(exp["z_always_flagged"])
    conv_beyond = max((r["z_conv_max"] for r in f64 if np.isfinite(r["z_conv_max"])), default=0.0)
    res.check(
        f"disks, float64: nothing converges at z ≥ {z_flag:g} (flagged instead)",
        conv_beyond < z_flag,
        f"largest converged z = {conv_beyond:.3g}",
    )
    hi = [r for r in f64 if r["n_above"]]
    lo32 = [r["conv_below"] for r in all32 if np.isfinite(r["conv_below"])]
    n_below = sum(r["n_below"] for r in f64)
    n_above = sum(r["n_above"] for r in f64)
    conv_above = sum(r["conv_above"] * r["n_above"] for r in hi)
    flags = [s for r in hi for s in r["statuses_above"]]
    fail_min = min((r["z_fail_min"] for r in f64 if np.isfinite(r["z_fail_min"])), default=float("nan"))
    slow = max((r for r in f64 if r["max_iter"]), key=lambda r: r["ms_per_eq"], default=None)
    fast = min((r for r in f64 if not r["max_iter"]), key=lambda r: r["ms_per_eq"], default=None)
    cost = (
        f" A flagged sample is expensive: the ramp halves its increment down to `min_substep` and the final "
        f"solve runs `max_iter` iterations with full line searches ({slow['ms_per_eq']:.0f} ms/eq for "
        f"{slow['scene']} N = {slow['N']} against {fast['ms_per_eq']:.1f} ms/eq when all converge)."
        if slow and fast
        else ""
    )
    res.statements.append(
        f"**Tendons**: routed parallel to the backbone (the default) every sample converges at every z "
        f"(largest tip error against the arc {err_parallel:.2g} L). Straight between disks one joint "
        "apart: below the zig-zag bound z = ΣT l²/(4EI) < 1 "
        f"{100 * min(lo, default=float('nan')):.4g} % of the float64 samples converge (n = {n_below}; "
        "float32 "
        f"{100 * min(lo32, default=float('nan')):.4g} %). The bound is that of the straight chain: bent "
        "states "
        f"still converge up to z = {conv_beyond:.3g}, but {n_above - round(conv_above)} of {n_above} "
        "samples "
        f"at z ≥ 1 (all from z = {fail_min:.3g}) are flagged "
        f"({', '.join(f'{Status(s).name} {flags.count(s)}' for s in sorted(set(flags)) if s)}) — the PRB "
        "has no "
        "minimum there: use more joints than disks (N > L·√(ΣT/(4EI))) or the parallel routing." + cost
    )

    def plot(ax: Any) -> None:
        for sc in p["scenes"]:
            rr = sorted((r for r in f64 if r["scene"] == sc), key=lambda r: r["N"])  # disk routing
            for key, marker, ls, side in (("conv_below", "o", "-", "<"), ("conv_above", "x", "--", "≥")):
                ax.plot(
                    [r["N"] for r in rr],
                    [100 * r[key] if np.isfinite(r[key]) else np.nan for r in rr],
                    marker=marker,
                    ls=ls,
                    label=f"{sc}, disks, z {side} 1",
                )
        ax.set_xscale("log")
        ax.set_ylim(-5, 105)
        style_axes(ax, "number of joints N", "% converged", "tendon zig-zag bound", 6, None)

    res.plot = plot
    return res
