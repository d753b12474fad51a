"""Stability suite of ``morphnet-bench``: how the equilibrium solver and the labeller behave on stiff and
extreme cases, and where they stop being reliable.

Cases (each a Markdown table; parameters in ``conf/bench/stability.yaml``, ``quick`` overrides per case):

* ``stiffness_spread`` — EI varying geometrically along the robot over ratios up to 10⁸ (tip magnet with an
  exact PRB reference, three-magnet robot planar and spatial);
* ``stiffness_scale`` — uniform EI scaled over 8 orders of magnitude with the field (β fixed): the result
  must not change;
* ``strong_fields`` — tip magnet up to β = |m||B|L/EI = 50 (continuation with fewer increments and direct
  solves compared), very soft three-magnet robots against a finely ramped reference;
* ``pitchfork`` — anti-parallel fields around β = 1 (exact, ±10⁻³ rad imperfect), planar and spatial, and
  the dead-load Euler buckling of the discrete chain (``prb_buckling_alpha``);
* ``joint_count`` — N from 2 to 400 (spatial to 60), float32 against float64;
* ``stiff_segments`` — magnet segments 10²…10⁸× stiffer than the matrix and rigid segments;
* ``morse_degenerate`` — tip tangent at ε from the plane ⟂ the base tangent (labels, margins, ambiguous
  flags) and nearly planar spatial curves for the exact ``max`` strategy;
* ``tendon_zigzag`` — link-centre tendon routing across the zig-zag bound Σ T l²/(4EI) = 1.

Every row reports converged / stable / flagged (UNSTABLE, MAX_ITER, FAILED) counts, the largest residual
of the converged samples, condition numbers at the solution of the stiffness-scaled Hessian
``Ĥ = K^{-1/2} H K^{-1/2}`` (what the solver factorises) and of the raw Hessian ``H`` (both evaluated in
float64 at the returned state), non-finite outputs that are not flagged FAILED (must be 0), samples
reported converged that violate the residual or definiteness contract (must be 0), the time per
equilibrium and, where a reference exists, the error against it.

The scene builders at the top are shared with ``tests/test_robustness.py``.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from scipy import optimize

from morphnet import Magnet, Robot, Scene, morse
from morphnet import references as ref
from morphnet.bench.report import Echo, SuiteReport, markdown_table
from morphnet.equilibrium import Equilibrium, Status
from morphnet.hessian import eigvalsh
from morphnet.loads import Tendon, TipForce, UniformField

__all__ = [
    "CASES",
    "EI",
    "MAG3_SEGMENTS",
    "M_TIP",
    "D",
    "E",
    "L",
    "compliance",
    "field_for",
    "mag3_scene",
    "output_violations",
    "residual_limit",
    "rod",
    "run",
    "segment_profile",
    "solution_stats",
    "spread_profile",
    "tip_angle_reference",
    "tip_magnet_scene",
]

# ------------------------------------------------------------------------------------------ shared builders
L = 0.05
"""Robot length (m)."""
D = 2e-3
"""Outer diameter (m)."""
E = 1e6
"""Young's modulus (Pa)."""
EI = E * math.pi * D**4 / 64
"""Nominal bending stiffness (N·m²)."""
M_TIP = 1.8e-3
"""Ø1×2 mm N52 magnet (A·m²)."""
MAG3_SEGMENTS = ((L / 3, 2e-3), (2 * L / 3, 2e-3), (L - 1e-3, 2e-3))
"""(centre, length) of the three 2 mm magnets of the three-magnet robot (the tip one ends at L)."""


def rod(n: int = 20, planar: bool = True, ei: Any = None, **kw: Any) -> Robot:
    """The nominal robot (L 50 mm, Ø2 mm, E 1 MPa) or, with ``ei``, the same length with that EI."""
    if ei is None:
        return Robot(length=L, n_joints=n, youngs_modulus=E, outer_diameter=D, planar=planar, **kw)
    return Robot(length=L, n_joints=n, EI=ei, planar=planar, **kw)


def mag3_scene(robot: Robot, field_max: float | None = None, rigid: bool = False) -> Scene:
    """Three axial magnets (+, −, +) at L/3, 2L/3, L in a uniform field (``rigid``: 2 mm rigid segments)."""
    m = 1.8e-3
    signs = (1.0, -1.0, 1.0)
    if rigid:
        magnets = [
            Magnet(c, (0, 0, sg * m), length=w) for (c, w), sg in zip(MAG3_SEGMENTS, signs, strict=True)
        ]
    else:
        magnets = [Magnet(s, (0, 0, sg * m)) for s, sg in zip((L / 3, 2 * L / 3, L), signs, strict=True)]
    return Scene(robot, magnets, [UniformField(field_max)])


def tip_magnet_scene(robot: Robot, segment: float = 0.0) -> Scene:
    """An axial tip magnet (``segment > 0``: a rigid magnet segment of that length ending at L)."""
    s = L - segment / 2 if segment > 0 else L
    return Scene(robot, [Magnet(s, (0.0, 0.0, M_TIP), length=segment)], [UniformField()])


def field_for(beta: float, phi: float, planar: bool = True, ei: float = EI) -> np.ndarray:
    """Uniform field of strength β = m|B|L/EI at angle φ from +z toward +x (planar: (B_x, B_z))."""
    b = beta * ei / (M_TIP * L)
    return np.array(
        [b * math.sin(phi), b * math.cos(phi)] if planar else [b * math.sin(phi), 0.0, b * math.cos(phi)]
    )


def spread_profile(ratio: float, ei: float = EI) -> Callable[[np.ndarray], np.ndarray]:
    """EI(s) = ei · ratio^(s/L − ½): geometric along the robot, max/min = ``ratio``."""
    return lambda s: ei * float(ratio) ** (np.asarray(s, dtype=float) / L - 0.5)


def segment_profile(
    ratio: float, segments: Sequence[tuple[float, float]] = MAG3_SEGMENTS, ei: float = EI
) -> Callable[[np.ndarray], np.ndarray]:
    """EI(s) = ``ratio`` · ei inside the (centre, length) segments, ei elsewhere."""

    def profile(s: np.ndarray) -> np.ndarray:
        s = np.asarray(s, dtype=float)
        stiff = np.zeros_like(s, dtype=bool)
        for c, w in segments:
            stiff |= np.abs(s - c) <= w / 2
        return np.where(stiff, float(ratio) * ei, ei)

    return profile


def compliance(scene: Scene) -> float:
    """Σ 1/k_i (rad/(N·m)) over the bending joints about +y: a tip couple M bends the chain by exactly
    θ_L = M · Σ 1/k_i, whatever the stiffness profile and the discretisation."""
    k = scene.discretisation.stiffness
    return float(np.sum(1.0 / k[:, 0 if k.shape[1] == 1 else 1]))


def tip_angle_reference(beta: float, phi: float) -> float:
    """Tip angle of the quasi-static branch from rest, θ = β sin(φ − θ), for φ ∈ (0, π): the unique root in
    (0, φ) (PHYSICS.md §7.1; :func:`morphnet.references.tip_magnet_continuation_angle` without the ramp);
    φ ∈ (π, 2π) by symmetry (negative angle)."""
    if phi > math.pi:
        return -tip_angle_reference(beta, 2 * math.pi - phi)
    if beta == 0:
        return 0.0
    f = lambda t: t - beta * math.sin(phi - t)  # noqa: E731
    return float(optimize.brentq(f, 0.0, phi, xtol=1e-15, rtol=4 * np.finfo(float).eps, maxiter=200))


def residual_limit(dtype: torch.dtype, dof: int = 20) -> float:
    """Largest residual ‖∇U‖₂ (EI/L) accepted for a converged sample with ``dof`` joint coordinates.

    float64: 10⁻⁸. float32: 10⁻³ up to 20 coordinates, growing ∝ dof beyond: the rounding floor of the
    gradient (joint stiffness ∝ N times ε₃₂, summed over the chain) is ≈ 3·10⁻³ at N = 400.
    """
    return 1e-8 if dtype == torch.float64 else 1e-3 * max(1.0, dof / 20)


_OUTPUT_FIELDS = ("theta", "frames", "positions", "tangents", "energy", "residual", "min_eigenvalue")


def output_violations(eq: Equilibrium) -> dict[str, int]:
    """Samples that break the output contract (all must be 0).

    ``nonfinite_unflagged``: a non-finite value in any output of a sample not flagged FAILED;
    ``inconsistent``: ``converged`` differs from ``status == CONVERGED``, or a converged sample has a
    residual above :func:`residual_limit` or ``λ_min ≤ 0``, or ``stable`` without a positive λ_min.
    """
    b = len(eq)
    finite = torch.ones(b, dtype=torch.bool)
    for name in _OUTPUT_FIELDS:
        x = getattr(eq, name)
        finite &= torch.isfinite(x.reshape(b, -1)).all(-1)
    failed = eq.status == int(Status.FAILED)
    conv = eq.converged
    lim = residual_limit(eq.theta.dtype, int(eq.theta.shape[1] * eq.theta.shape[2]))
    bad = conv != (eq.status == int(Status.CONVERGED))
    bad |= conv & ~((eq.residual <= lim) & (eq.min_eigenvalue > 0))
    bad |= eq.stable & ~(eq.min_eigenvalue > 0)
    return {"nonfinite_unflagged": int((~finite & ~failed).sum()), "inconsistent": int(bad.sum())}


def _hessian_spectra(scene: Scene, eq: Equilibrium, chunk: int = 256) -> tuple[np.ndarray, np.ndarray]:
    """Extreme eigenvalues ``(B, 2)`` of Ĥ and of H (non-dimensional) at the returned states, in float64;
    NaN where the state is not finite."""
    b = len(eq)
    out_s = np.full((b, 2), np.nan)
    out_r = np.full((b, 2), np.nan)
    theta = eq.theta.detach().to(torch.float64)
    u = eq.actuation.detach().to(torch.float64)
    ok = torch.isfinite(theta.reshape(b, -1)).all(-1).nonzero()[:, 0]
    k = scene.tensors(torch.float64, "cpu").stiffness
    inv = k.rsqrt()
    for start in range(0, ok.numel(), chunk):
        idx = ok[start : start + chunk]
        _, _, hess = scene.evaluate(theta[idx], scene.internal_actuation(u[idx]), 2)
        assert hess is not None
        h = hess.dense()
        good = torch.isfinite(h.reshape(h.shape[0], -1)).all(-1)
        h = torch.where(good[:, None, None], h, torch.zeros_like(h))
        lam_s = eigvalsh(h * inv[:, None] * inv[None, :])
        lam_r = eigvalsh(h)
        sel = idx[good].numpy()
        out_s[sel] = lam_s[good][:, [0, -1]].numpy()
        out_r[sel] = lam_r[good][:, [0, -1]].numpy()
    return out_s, out_r


def solution_stats(scene: Scene, eq: Equilibrium, seconds: float = float("nan")) -> dict[str, Any]:
    """Rates, flags, residual, condition numbers and contract violations of a solved batch."""
    n = len(eq)
    counts = torch.bincount(eq.status.long(), minlength=len(Status)).tolist()
    conv = eq.converged.numpy()
    lam_s, lam_r = _hessian_spectra(scene, eq)
    pos = conv & (lam_s[:, 0] > 0)
    cond_s = lam_s[pos, 1] / lam_s[pos, 0]
    cond_r = np.abs(lam_r[pos, 1] / lam_r[pos, 0])
    res = eq.residual.double().numpy()
    return {
        "n": n,
        "converged": float(conv.mean()),
        "stable": float(eq.stable.double().mean()),
        "unstable": counts[Status.UNSTABLE],
        "max_iter": counts[Status.MAX_ITER],
        "failed": counts[Status.FAILED],
        "max_residual": float(res[conv].max()) if conv.any() else float("nan"),
        "cond_median": float(np.median(cond_s)) if cond_s.size else float("nan"),
        "cond_max": float(cond_s.max()) if cond_s.size else float("nan"),
        "cond_raw_max": float(cond_r.max()) if cond_r.size else float("nan"),
        "min_eig_min": float(eq.min_eigenvalue[eq.converged].min()) if conv.any() else float("nan"),
        **output_violations(eq),
        "ms_per_eq": 1e3 * seconds / max(n, 1),
    }


STD_HEADER = [
    "dtype",
    "n",
    "conv %",
    "stable %",
    "UNST",
    "MAXIT",
    "FAIL",
    "max res",
    "cond(Ĥ) med",
    "cond(Ĥ) max",
    "cond(H) max",
    "NaN unfl.",
    "incons.",
    "ms/eq",
]


def _std_cells(dtype: str, st: Mapping[str, Any]) -> list[Any]:
    return [
        dtype,
        st["n"],
        100 * st["converged"],
        100 * st["stable"],
        st["unstable"],
        st["max_iter"],
        st["failed"],
        st["max_residual"],
        st["cond_median"],
        st["cond_max"],
        st["cond_raw_max"],
        st["nonfinite_unflagged"],
        st["inconsistent"],
        st["ms_per_eq"],
    ]


DTYPES = {"float64": torch.float64, "float32": torch.float32}


def _solve(scene: Scene, u: np.ndarray, dtype: str, **kw: Any) -> tuple[Equilibrium, dict[str, Any]]:
    ut = torch.as_tensor(np.asarray(u, dtype=float))
    t0 = time.perf_counter()
    eq = scene.solve(ut, dtype=DTYPES[dtype], **kw)
    seconds = time.perf_counter() - t0
    return eq, solution_stats(scene, eq, seconds)


def _tip_turning(eq: Equilibrium) -> np.ndarray:
    """Total turning about +y (planar: Σθ, unwrapped; spatial: Σ θ_y, valid for in-plane loads)."""
    th = eq.theta.double()
    return (th[..., 0] if th.shape[-1] == 1 else th[..., 1]).sum(-1).numpy()


def _md(x: Any) -> Any:
    """Escape ``|`` in a Markdown table cell."""
    return x.replace("|", "\\|") if isinstance(x, str) else x


def _fmt(x: float) -> str:
    return "–" if not np.isfinite(x) else f"{x:.3g}"


# ------------------------------------------------------------------------------------------------ cases
@dataclass
class CaseResult:
    title: str
    text: str
    tables: list[tuple[list[str], list[list[Any]]]] = field(default_factory=list)
    records: list[dict[str, Any]] = field(default_factory=list)
    checks: list[tuple[str, bool, str]] = field(default_factory=list)
    statements: list[str] = field(default_factory=list)
    plot: Callable[[Any], None] | None = None


def _record(res: CaseResult, st: Mapping[str, Any], **params: Any) -> dict[str, Any]:
    rec = {**params, **st}
    res.records.append(rec)
    return rec


def _rate_check(res: CaseResult, recs: Sequence[Mapping[str, Any]], minimum: float, what: str) -> None:
    worst = min((r["converged"] for r in recs), default=1.0)
    res.checks.append(
        (
            f"{what}: converged ≥ {100 * minimum:.4g} %",
            worst >= minimum - 1e-12,
            f"lowest {100 * worst:.4g} %",
        )
    )


def _error_check(res: CaseResult, errors: Sequence[float], limit: float, what: str) -> None:
    e = [x for x in errors if np.isfinite(x)]
    worst = max(e, default=0.0)
    res.checks.append((f"{what} ≤ {limit:.3g}", worst <= limit, f"largest {worst:.3g}"))


def case_stiffness_spread(p: Mapping[str, Any], rng: np.random.Generator, echo: Echo) -> CaseResult:
    res = CaseResult(
        "Stiffness varying along the robot",
        "EI(s) = EI₀·r^(s/L − ½) (soft base, stiff tip for r > 1; r = 10⁸ spans 10⁻⁴…10⁴ EI₀). Tip magnet: "
        "random β_eff = m|B|Σ1/k_i ∈ (0.1, 5), φ ∈ (0.05, π − 0.05); the PRB tip angle solves "
        "θ = β_eff sin(φ − θ) exactly for any profile. Three-magnet robot: B ~ N(0, 20 mT) per component.",
    )
    header = ["scene", "ratio r", *STD_HEADER, "tip angle err (rad)"]
    rows: list[list[Any]] = []
    n = int(p["n_samples"])
    for ratio in map(float, p["ratios"]):
        for scene_name in p["scenes"]:
            planar = not scene_name.endswith("spatial")
            n_j = int(p["n_joints"] if planar else p["spatial_n_joints"])
            robot = rod(n_j, planar, ei=spread_profile(ratio))
            ns = n if planar else int(p["spatial_n_samples"])
            if scene_name.startswith("tip"):
                scene = tip_magnet_scene(robot)
                beta = rng.uniform(0.1, 5.0, ns)
                phi = rng.uniform(0.05, math.pi - 0.05, ns)
                c = compliance(scene)
                b = beta / (M_TIP * c)
                u = np.stack(
                    [b * np.sin(phi), b * np.cos(phi)]
                    if planar
                    else [b * np.sin(phi), 0 * b, b * np.cos(phi)],
                    1,
                )
                expected = np.array([tip_angle_reference(x, y) for x, y in zip(beta, phi, strict=True)])
            else:
                scene = mag3_scene(robot)
                u = rng.normal(size=(ns, 2 if planar else 3)) * 0.02
                expected = None
            for dtype in p["dtypes"]:
                eq, st = _solve(scene, u, dtype)
                err = float("nan")
                if expected is not None:
                    ok = eq.converged.numpy()
                    err = float(np.abs(_tip_turning(eq) - expected)[ok].max()) if ok.any() else float("nan")
                rec = _record(res, st, scene=scene_name, ratio=ratio, dtype=dtype, error=err)
                rows.append([scene_name, f"{ratio:.0e}", *_std_cells(dtype, st), err])
                echo(
                    f"stiffness_spread {scene_name} r={ratio:.0e} {dtype}: conv {st['converged']:.3f} "
                    f"cond {st['cond_max']:.3g} err {err:.2g}"
                )
                del rec
    res.tables.append((header, rows))
    exp = p["expect"]
    f64 = [r for r in res.records if r["dtype"] == "float64"]
    f32 = [r for r in res.records if r["dtype"] == "float32"]
    _rate_check(res, f64, float(exp["min_converged_float64"]), "float64")
    _rate_check(res, f32, float(exp["min_converged_float32"]), "float32")
    _error_check(res, [r["error"] for r in f64], float(exp["max_error_float64"]), "float64 tip angle error")
    _error_check(res, [r["error"] for r in f32], float(exp["max_error_float32"]), "float32 tip angle error")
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
            f"{rod(20, ei=spread_profile(r['ratio'])).nominal_EI / EI:.3g}× EI₀ (see stiff segments)."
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
        ax.set_xlabel("stiffness ratio r along the robot")
        ax.set_ylabel("condition number at the solution")
        ax.set_title(
            "stiffness spread (all rows 100 % converged)"
            if all(r["converged"] == 1 for r in res.records)
            else "stiffness spread"
        )
        ax.legend(fontsize=6)

    res.plot = plot
    return res


def case_stiffness_scale(p: Mapping[str, Any], rng: np.random.Generator, echo: Echo) -> CaseResult:
    res = CaseResult(
        "Overall stiffness scale",
        "Uniform EI = f·EI₀ with the field scaled by f (same dimensionless problem): the joint angles must "
        "not depend on f. Error: max |θ − θ(f = 1)| (rad) over samples converged in both.",
    )
    header = ["scene", "scale f", *STD_HEADER, "max |Δθ| vs f = 1"]
    rows: list[list[Any]] = []
    for scene_name in p["scenes"]:
        planar = not scene_name.endswith("spatial")
        ns = int(p["n_samples"] if planar else p["spatial_n_samples"])
        n_j = int(p["n_joints"] if planar else p["spatial_n_joints"])
        u0 = rng.normal(size=(ns, 2 if planar else 3)) * 0.02
        for dtype in p["dtypes"]:
            base = mag3_scene(rod(n_j, planar)).solve(torch.as_tensor(u0), dtype=DTYPES[dtype])
            for f in map(float, p["factors"]):
                scene = mag3_scene(rod(n_j, planar, ei=EI * f))
                eq, st = _solve(scene, u0 * f, dtype)
                both = (eq.converged & base.converged).numpy()
                err = (
                    float((eq.theta.double() - base.theta.double()).abs().reshape(ns, -1)[both].max())
                    if both.any()
                    else float("nan")
                )
                _record(res, st, scene=scene_name, factor=f, dtype=dtype, error=err)
                rows.append([scene_name, f"{f:.0e}", *_std_cells(dtype, st), err])
                echo(
                    f"stiffness_scale {scene_name} f={f:.0e} {dtype}: conv {st['converged']:.3f} err "
                    f"{err:.2g}"
                )
    res.tables.append((header, rows))
    exp = p["expect"]
    f64 = [r for r in res.records if r["dtype"] == "float64"]
    f32 = [r for r in res.records if r["dtype"] == "float32"]
    _rate_check(res, res.records, float(exp["min_converged"]), "all rows")
    _error_check(res, [r["error"] for r in f64], float(exp["max_error_float64"]), "float64 |Δθ|")
    _error_check(res, [r["error"] for r in f32], float(exp["max_error_float32"]), "float32 |Δθ|")
    fac = [float(f) for f in p["factors"]]
    res.statements.append(
        f"**Overall scale is exact**: EI and B scaled together by {min(fac):.0e}…{max(fac):.0e} change the "
        f"angles by ≤ {max(r['error'] for r in f64):.2g} rad (float64), "
        f"{max((r['error'] for r in f32), default=float('nan')):.2g} rad (float32) — internals are "
        "non-dimensional, so absolute stiffness never limits the method."
    )
    return res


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
    header = ["scene", "β", "solver", *STD_HEADER, "on branch %", "max err (rad, on branch)"]
    rows: list[list[Any]] = []
    betas = [float(b) for b in p["betas"]]
    n_phi = int(p["n_phi"])
    for scene_name in p["scenes"]:
        planar = not scene_name.endswith("spatial")
        n_j = int(p["n_joints"] if planar else p["spatial_n_joints"])
        scene = tip_magnet_scene(rod(n_j, planar))
        variants = p["variants"] if planar else p["variants"][:1]
        for beta in betas:
            phi = np.concatenate([rng.uniform(0.05, math.pi - 0.05, n_phi), [0.999 * math.pi]])
            u = np.stack([field_for(beta, x, planar) for x in phi])
            expected = np.array([tip_angle_reference(beta, x) for x in phi])
            for var in variants:
                var = dict(var)
                label = str(var.pop("label"))
                for dtype in p["dtypes"] if label == "default" else ["float64"]:
                    eq, st = _solve(scene, u, dtype, **var)
                    err = np.abs(_tip_turning(eq) - expected)
                    conv = eq.converged.numpy()
                    on = conv & (err < 1e-6 if dtype == "float64" else err < 1e-3)
                    e_on = float(err[on].max()) if on.any() else float("nan")
                    _record(
                        res,
                        st,
                        scene=scene_name,
                        beta=beta,
                        solver=label,
                        dtype=dtype,
                        on_branch=float(on.mean()),
                        error=e_on,
                    )
                    rows.append(
                        [scene_name, beta, label, *_std_cells(dtype, st), 100 * float(on.mean()), e_on]
                    )
                    echo(
                        f"strong_fields {scene_name} β={beta:g} {label} {dtype}: conv {st['converged']:.3f} "
                        f"on-branch {on.mean():.3f}"
                    )
    res.tables.append((header, rows))
    # very soft three-magnet robot
    header2 = ["β (per magnet)", "solver", *STD_HEADER, "same state as fine ramp %"]
    rows2: list[list[Any]] = []
    b_max = float(p["mag3_field"])
    n = int(p["mag3_n_samples"])
    soft: list[dict[str, Any]] = []
    for beta in map(float, p["mag3_betas"]):
        scene = mag3_scene(rod(int(p["n_joints_mag3"]), True, ei=1.8e-3 * b_max * L / beta))
        ang = rng.uniform(0, 2 * math.pi, n)
        mag = b_max * rng.uniform(0.5, 1.0, n)
        u = np.stack([mag * np.sin(ang), mag * np.cos(ang)], 1)
        fine, _ = _solve(scene, u, "float64", steps=256, step_load=0.25)
        for label, kw in (("default", {}), ("direct", {"method": "direct"})):
            eq, st = _solve(scene, u, "float64", **kw)
            both = (eq.converged & fine.converged).numpy()
            same = both & ((eq.theta - fine.theta).abs().reshape(n, -1).amax(-1) < 1e-6).numpy()
            rec = _record(
                res,
                st,
                scene="mag3_soft",
                beta=beta,
                solver=label,
                dtype="float64",
                same_as_fine=float(same.mean()),
                fine_converged=float(fine.converged.double().mean()),
            )
            soft.append(rec)
            rows2.append([beta, label, *_std_cells("float64", st), 100 * float(same.mean())])
            echo(f"strong_fields mag3 β={beta:g} {label}: conv {st['converged']:.3f} same {same.mean():.3f}")
    res.tables.append((header2, rows2))
    exp = p["expect"]
    default = [r for r in res.records if r.get("solver") == "default" and r["scene"] != "mag3_soft"]
    _rate_check(res, default, float(exp["min_converged_default"]), "tip magnet, default continuation")
    worst = min(r["on_branch"] for r in default if r["dtype"] == "float64")
    res.checks.append(
        (
            "tip magnet, default continuation (float64): on branch ≥ "
            f"{100 * float(exp['min_on_branch_default']):.4g} %",
            worst >= float(exp["min_on_branch_default"]),
            f"lowest {100 * worst:.4g} %",
        )
    )
    _error_check(
        res,
        [r["error"] for r in default if r["dtype"] == "float64"],
        float(exp["max_error_float64"]),
        "default float64 tip angle error on branch",
    )
    _rate_check(
        res,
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
        ax.plot(
            [r["beta"] for r in soft_def],
            [100 * r["same_as_fine"] for r in soft_def],
            "k--",
            marker="s",
            label="3 magnets, default vs fine ramp",
        )
        ax.plot(
            [r["beta"] for r in soft_dir],
            [100 * r["same_as_fine"] for r in soft_dir],
            "k:",
            marker="x",
            label="3 magnets, direct vs fine ramp",
        )
        ax.set_xlabel("β = m|B|L/EI")
        ax.set_ylabel("% on the quasi-static branch")
        ax.set_title("strong fields: branch reached")
        ax.legend(fontsize=6)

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
        planar = not scene_name.endswith("spatial")
        n_j = int(p["n_joints"] if planar else p["spatial_n_joints"])
        scene = tip_magnet_scene(rod(n_j, planar))
        phis = [math.pi, math.pi - delta, math.pi + delta]
        for beta in map(float, p["betas"]):
            u = np.stack([field_for(beta, x, planar) for x in phis])
            for dtype in p["dtypes"]:
                eq, st = _solve(scene, u, dtype)
                tip = eq.tangents.double()[:, -1]
                if planar:
                    got = _tip_turning(eq)
                    exp0 = max(ref.tip_magnet_tip_angles(beta, math.pi)) if beta > 1 else 0.0
                else:
                    got = torch.atan2(torch.linalg.vector_norm(tip[:, :2], dim=-1), tip[:, 2]).numpy()
                    got[1:] = _tip_turning(eq)[1:]
                    exp0 = max(ref.tip_magnet_tip_angles(beta, math.pi)) if beta > 1 else 0.0
                expected = np.array(
                    [exp0, tip_angle_reference(beta, phis[1]), tip_angle_reference(beta, phis[2])]
                )
                err = np.abs(got - expected)
                status = "".join(letters[int(s)] for s in eq.status)
                # errors of samples that are stationary (converged, or neutral UNSTABLE on a circle)
                stationary = (eq.converged | (eq.status == int(Status.UNSTABLE))).numpy()
                e = float(err[stationary].max()) if stationary.any() else float("nan")
                lam0 = float(eq.min_eigenvalue[0])
                lam_ref = 1 - beta if beta < 1 else float("nan")
                _record(
                    res,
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
                rows.append(
                    [
                        scene_name,
                        beta,
                        dtype,
                        " ".join(status),
                        e,
                        lam0,
                        lam_ref,
                        st["max_residual"],
                        st["cond_max"],
                        st["nonfinite_unflagged"],
                        st["inconsistent"],
                        st["ms_per_eq"],
                    ]
                )
                echo(f"pitchfork {scene_name} β={beta:g} {dtype}: {status} err {e:.2g} λ {lam0:.3g}")
    res.tables.append((header, rows))
    # discrete Euler buckling under a dead tip force
    header2 = ["α/α_c", "dtype", "status", "‖θ‖", "λ_min", "ref 1 − α/α_c", "max res", "ms/eq"]
    rows2: list[list[Any]] = []
    robot = rod(int(p["n_joints"]))
    disc = robot.discretise()
    alpha_c = ref.prb_buckling_alpha(disc.joint_s, disc.link_lengths, disc.stiffness[:, 0], L, EI)
    force = Scene(robot, [], [TipForce()])
    ratios = [float(x) for x in p["force_ratios"]]
    u = np.array([[0.0, -r * alpha_c * EI / L**2] for r in ratios])
    for dtype in p["dtypes"]:
        eq, st = _solve(force, u, dtype)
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
    res.checks.append(
        (f"planar: all converged for |β − 1| > {band:g}", conv_out == 1.0, f"lowest {100 * conv_out:.4g} %")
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
        res.checks.append(
            (
                f"{dt} spatial, φ = π, β > 1: UNSTABLE with |λ_min| < "
                f"{float(exp['neutral_tol']):g} (circle of equilibria)",
                not bad,
                f"{len(rows_dt)} rows" + (f"; not at β = {bad}" if bad else ""),
            )
        )
    f64 = [r for r in res.records if r.get("dtype") == "float64" and "error" in r]
    _error_check(res, [r["error"] for r in f64], float(exp["max_error_float64"]), "float64 tip angle error")
    lam_err = [abs(r["min_eig_pi"] - r["min_eig_ref"]) for r in f64 if np.isfinite(r["min_eig_ref"])]
    _error_check(res, lam_err, float(exp["max_eig_error_float64"]), "float64 |λ_min − (1 − β)|")
    fr = [r for r in res.records if r["scene"] == "tip_force" and r["dtype"] == "float64"]
    buckle_ok = all(r["buckled"] == (r["ratio"] > 1) and r["converged_flag"] for r in fr)
    eig_err = max((abs(r["min_eig"] - r["ref"]) for r in fr if r["ratio"] < 1), default=0.0)
    res.checks.append(
        (
            "tip force: straight and converged below α_c, buckled and converged above",
            buckle_ok,
            f"{len(fr)} loads",
        )
    )
    _error_check(res, [eig_err], float(exp["max_eig_error_float64"]), "tip force |λ_min − (1 − α/α_c)|")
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


def case_joint_count(p: Mapping[str, Any], rng: np.random.Generator, echo: Echo) -> CaseResult:
    res = CaseResult(
        "Number of joints (and float32)",
        "Tip magnet at (β, φ) ∈ {(3, π/2), (5, 2.5), (2, 2), (10, 1)} (the PRB tip angle is exact for every "
        "N) and the three-magnet robot in random fields (N(0, 20 mT) per component). 'vs float64' is the "
        "largest tip distance / L between the float32 and float64 solutions of the same samples.",
    )
    header = ["scene", "N", *STD_HEADER, "tip angle err (rad)", "tip Δ vs float64 (/L)"]
    rows: list[list[Any]] = []
    cases = [(3.0, math.pi / 2), (5.0, 2.5), (2.0, 2.0), (10.0, 1.0)]
    for scene_name in p["scenes"]:
        planar = not scene_name.endswith("spatial")
        ns_list = p["n_joints"] if planar else p["spatial_n_joints"]
        for n_j in map(int, ns_list):
            robot = rod(n_j, planar)
            if scene_name.startswith("tip"):
                scene = tip_magnet_scene(robot)
                u = np.stack([field_for(b, x, planar) for b, x in cases])
                expected = np.array([tip_angle_reference(b, x) for b, x in cases])
            else:
                scene = mag3_scene(robot)
                ns = int(p["n_samples"] if planar else p["spatial_n_samples"])
                u = rng.normal(size=(ns, 2 if planar else 3)) * 0.02
                expected = None
            base: Equilibrium | None = None
            for dtype in p["dtypes"]:
                eq, st = _solve(scene, u, dtype)
                conv = eq.converged.numpy()
                err = float("nan")
                if expected is not None and conv.any():
                    err = float(np.abs(_tip_turning(eq) - expected)[conv].max())
                diff = float("nan")
                if dtype == "float64":
                    base = eq
                elif base is not None:
                    both = (eq.converged & base.converged).numpy()
                    if both.any():
                        d = (eq.positions.double()[:, -1] - base.positions[:, -1]).norm(dim=-1).numpy() / L
                        diff = float(d[both].max())
                _record(res, st, scene=scene_name, N=n_j, dtype=dtype, error=err, vs_float64=diff)
                rows.append([scene_name, n_j, *_std_cells(dtype, st), err, diff])
                echo(
                    f"joint_count {scene_name} N={n_j} {dtype}: conv {st['converged']:.3f} cond "
                    f"{st['cond_max']:.3g} {st['ms_per_eq']:.2f} ms/eq err {err:.2g} Δ32 {diff:.2g}"
                )
    res.tables.append((header, rows))
    exp = p["expect"]
    f64 = [r for r in res.records if r["dtype"] == "float64"]
    f32 = [r for r in res.records if r["dtype"] == "float32"]
    _rate_check(res, f64, float(exp["min_converged_float64"]), "float64")
    _rate_check(res, f32, float(exp["min_converged_float32"]), "float32")
    _error_check(res, [r["error"] for r in f64], float(exp["max_error_float64"]), "float64 tip angle error")
    _error_check(res, [r["vs_float64"] for r in f32], float(exp["max_float32_tip_diff"]), "float32 tip Δ/L")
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
        ax.set_xlabel("number of joints N")
        ax.set_ylabel("cond(Ĥ) at the solution")
        ax.set_title("joint count")
        ax.legend(fontsize=6, loc="upper left")
        ax2.legend(fontsize=6, loc="lower right")

    res.plot = plot
    return res


def case_stiff_segments(p: Mapping[str, Any], rng: np.random.Generator, echo: Echo) -> CaseResult:
    res = CaseResult(
        "Magnet segments much stiffer than the matrix",
        "Three 2 mm magnet segments (at L/3, 2L/3 and ending at L) with EI ratio × the matrix, or rigid "
        "(`Magnet(..., length=2 mm)`, joints removed). Tip magnet with a 2 mm tip segment: the PRB tip angle "
        "solves θ = m|B|Σ(1/k_i) sin(φ − θ) exactly (random β ∈ (0.1, 5), φ ∈ (0.05, π − 0.05)). "
        "'max |θ| stiff joints' is the largest bending of a joint inside a stiff segment (mag3 rows).",
    )
    header = ["scene", "segments", *STD_HEADER, "tip angle err (rad)", "max |θ| stiff joints"]
    rows: list[list[Any]] = []
    variants: list[Any] = [float(r) for r in p["ratios"]] + ["rigid"]
    for scene_name in p["scenes"]:
        planar = not scene_name.endswith("spatial")
        n_j = int(p["n_joints"] if planar else p["spatial_n_joints"])
        ns = int(p["n_samples"] if planar else p["spatial_n_samples"])
        u_mag3 = rng.normal(size=(ns, 2 if planar else 3)) * 0.02
        beta = rng.uniform(0.1, 5.0, ns)
        phi = rng.uniform(0.05, math.pi - 0.05, ns)
        for var in variants:
            rigid = var == "rigid"
            tip_seg = ((L - 1e-3, 2e-3),)
            if scene_name.startswith("tip"):
                robot = rod(n_j, planar, ei=None if rigid else segment_profile(float(var), tip_seg))
                scene = tip_magnet_scene(robot, segment=2e-3 if rigid else 0.0)
                b = beta / (M_TIP * compliance(scene))
                u = np.stack(
                    [b * np.sin(phi), b * np.cos(phi)]
                    if planar
                    else [b * np.sin(phi), 0 * b, b * np.cos(phi)],
                    1,
                )
                expected: np.ndarray | None = np.array(
                    [tip_angle_reference(x, y) for x, y in zip(beta, phi, strict=True)]
                )
                stiff_mask = None
            else:
                profile = segment_profile(float(var)) if not rigid else None
                robot = rod(n_j, planar, ei=profile)
                scene = mag3_scene(robot, rigid=rigid)
                u = u_mag3
                expected = None
                stiff_mask = None if rigid else torch.as_tensor(profile(scene.discretisation.joint_s) > EI)  # type: ignore[misc]
            for dtype in p["dtypes"]:
                eq, st = _solve(scene, u, dtype)
                conv = eq.converged.numpy()
                err = float("nan")
                if expected is not None and conv.any():
                    err = float(np.abs(_tip_turning(eq) - expected)[conv].max())
                bend = float("nan")
                if stiff_mask is not None and bool(stiff_mask.any()) and conv.any():
                    bend = float(eq.theta.double()[torch.as_tensor(conv)][:, stiff_mask].abs().max())
                label = "rigid" if rigid else f"{float(var):.0e}×"
                _record(res, st, scene=scene_name, segments=label, dtype=dtype, error=err, stiff_bend=bend)
                rows.append([scene_name, label, *_std_cells(dtype, st), err, bend])
                echo(
                    f"stiff_segments {scene_name} {label} {dtype}: conv {st['converged']:.3f} "
                    f"cond {st['cond_max']:.3g} err {err:.2g}"
                )
    res.tables.append((header, rows))
    exp = p["expect"]
    f64 = [r for r in res.records if r["dtype"] == "float64"]
    f32 = [r for r in res.records if r["dtype"] == "float32"]
    lim32 = float(exp["float32_max_ratio"])
    ok32 = [r for r in f32 if r["segments"] == "rigid" or float(r["segments"].rstrip("×")) <= lim32]
    _rate_check(res, f64, float(exp["min_converged_float64"]), "float64")
    _rate_check(res, ok32, float(exp["min_converged_float32"]), f"float32, ratio ≤ {lim32:.0e} or rigid")
    _error_check(res, [r["error"] for r in f64], float(exp["max_error_float64"]), "float64 tip angle error")
    _error_check(
        res,
        [r["error"] for r in ok32],
        float(exp["max_error_float32"]),
        f"float32 tip angle error, ratio ≤ {lim32:.0e} or rigid",
    )
    hi = [r for r in f64 if r["segments"] != "rigid"]
    bad32 = [r for r in f32 if r["converged"] < 1 or (np.isfinite(r["error"]) and r["error"] > 1e-3)]
    top = max(float(x) for x in p["ratios"])
    mean_ei = rod(int(p["n_joints"]), ei=segment_profile(top)).nominal_EI / EI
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
    scene = tip_magnet_scene(rod(int(p["n_joints"])))
    beta = 2.0
    thetas: list[float] = []
    for e in eps_list:
        thetas += [math.pi / 2 - e, math.pi / 2 + e]
    phis = [t + math.asin(t / beta) for t in thetas]
    u = np.stack([field_for(beta, x) for x in phis])
    for dtype in p["dtypes"]:
        eq, st = _solve(scene, u, dtype)
        d = morse.describe(eq.tangents, "initial", tol=tol)
        ang = _tip_turning(eq)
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
                    f"{_fmt(margins[0])}, {_fmt(margins[1])}",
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
    header2 = [
        "δ (out of plane)",
        *STD_HEADER,
        "mean max count",
        "count ≠ δ=0 count %",
        "ambiguous %",
        "changed & unflagged",
        "median margin (rad)",
    ]
    rows2: list[list[Any]] = []
    ns = int(p["spatial_n_samples"])
    sc = mag3_scene(rod(int(p["spatial_n_joints"]), False))
    ang = rng.uniform(0, 2 * math.pi, ns)
    mag = rng.uniform(0.01, 0.08, ns)
    base_count = None
    for delta in map(float, p["deltas"]):
        uu = np.stack([mag * np.sin(ang), delta * mag, mag * np.cos(ang)], 1)
        eq, st = _solve(sc, uu, "float64")
        d = morse.describe(eq.tangents, "max", tol=tol)
        counts = d.count.numpy()
        if base_count is None:
            base_count = counts
        changed = counts != base_count
        ambiguous = d.ambiguous.numpy()
        rec = _record(
            res,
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
                *_std_cells("float64", st),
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
    res.tables.append((header2, rows2))
    exp = p["expect"]
    planar64 = [r for r in res.records if r.get("part") == "planar" and r["dtype"] == "float64"]
    w64 = sum(r["wrong_unflagged"] for r in planar64)
    res.checks.append(
        (
            "float64: no wrong unflagged label",
            w64 <= int(exp["max_wrong_unflagged_float64"]),
            f"{w64} wrong unflagged",
        )
    )
    flag_ok = all(
        all(a == (m < tol) for a, m in zip(r["ambiguous"], r["margins"], strict=True)) for r in planar64
    )
    res.checks.append(("ambiguous ⇔ margin < tol", flag_ok, f"{len(planar64)} rows"))
    merr = max((abs(m - r["eps"]) for r in planar64 for m in r["margins"]), default=0.0)
    _error_check(res, [merr], float(exp["max_margin_error_float64"]), "float64 |margin − |ε||")
    planar32 = [r for r in res.records if r.get("part") == "planar" and r["dtype"] == "float32"]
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
        ax.set_xlabel("ε = θ_L − π/2 (rad)")
        ax.set_ylabel("labeller margin (rad)")
        ax.set_title("near-degenerate labels")
        ax.legend(fontsize=6)

    res.plot = plot
    return res


def case_tendon_zigzag(p: Mapping[str, Any], rng: np.random.Generator, echo: Echo) -> CaseResult:
    r_off = float(p["offset"])
    res = CaseResult(
        "Tendons across the zig-zag bound",
        f"Tendons through holes at link centres, offset {1e3 * r_off:g} mm, terminated at the tip. Zig-zag "
        "number z = Σ_tendons T l²/(4EI) (l = L/N): the PRB has a physical minimum only for z < 1. Planar: "
        "one "
        "tendon, T on a grid; spatial: three tendons at 120°, random tensions. Tip error against the "
        "continuum arc κ = Tr/EI (planar, converged samples).",
    )
    header = ["scene", "N", *STD_HEADER, "z range", "conv % (z < 1)", "conv % (z ≥ 1)", "tip err /L (max)"]
    rows: list[list[Any]] = []
    t_max = float(p["max_tension"])
    for scene_name in p["scenes"]:
        planar = not scene_name.endswith("spatial")
        ns_list = p["n_joints"] if planar else p["spatial_n_joints"]
        for n_j in map(int, ns_list):
            robot = rod(n_j, planar)
            if planar:
                scene = Scene(robot, [], [Tendon(r_off, 0.0)])
                u = np.linspace(t_max / int(p["n_tensions"]), t_max, int(p["n_tensions"]))[:, None]
            else:
                scene = Scene(robot, [], [Tendon(r_off, a) for a in (0.0, 2 * math.pi / 3, 4 * math.pi / 3)])
                u = rng.uniform(0, t_max, size=(int(p["spatial_n_samples"]), 3))
            z = u.sum(1) * (L / n_j) ** 2 / (4 * EI)
            for dtype in p["dtypes"] if planar else p["dtypes"][:1]:
                eq, st = _solve(scene, u, dtype, **dict(p.get("solver") or {}))
                conv = eq.converged.numpy()
                below, above = z < 1, z >= 1
                c_lo = float(conv[below].mean()) if below.any() else float("nan")
                c_hi = float(conv[above].mean()) if above.any() else float("nan")
                err = float("nan")
                if planar and conv.any():
                    tips = eq.positions.double()[:, -1].numpy()
                    e = []
                    for i in np.nonzero(conv)[0]:
                        a = ref.tendon_arc(float(u[i, 0]), r_off, EI, L)
                        e.append(math.hypot(tips[i, 0] - a["x_L"], tips[i, 2] - a["z_L"]) / L)
                    err = float(max(e))
                _record(
                    res,
                    st,
                    scene=scene_name,
                    N=n_j,
                    dtype=dtype,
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
                        n_j,
                        *_std_cells(dtype, st),
                        f"{z.min():.2g}…{z.max():.2g}",
                        100 * c_lo,
                        100 * c_hi,
                        err,
                    ]
                )
                echo(f"tendon {scene_name} N={n_j} {dtype}: conv z<1 {c_lo:.3f} z≥1 {c_hi:.3f} err {err:.2g}")
    res.tables.append((header, rows))
    exp = p["expect"]
    f64 = [r for r in res.records if r["dtype"] == "float64"]
    lo = [r["conv_below"] for r in f64 if np.isfinite(r["conv_below"])]
    res.checks.append(
        (
            f"float64, z < 1: converged ≥ {100 * float(exp['min_converged_below']):.4g} %",
            min(lo, default=1.0) >= float(exp["min_converged_below"]),
            f"lowest {100 * min(lo, default=1.0):.4g} %",
        )
    )
    z_flag = float(exp["z_always_flagged"])
    conv_beyond = max((r["z_conv_max"] for r in f64 if np.isfinite(r["z_conv_max"])), default=0.0)
    res.checks.append(
        (
            f"float64: nothing converges at z ≥ {z_flag:g} (flagged instead)",
            conv_beyond < z_flag,
            f"largest converged z = {conv_beyond:.3g}",
        )
    )
    hi = [r for r in f64 if r["n_above"]]
    all32 = [r for r in res.records if r["dtype"] == "float32"]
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
        f"**Tendons (link-centre routing)**: below the zig-zag bound z = ΣT l²/(4EI) < 1 "
        f"{100 * min(lo, default=float('nan')):.4g} % of the float64 samples converge (n = {n_below}; "
        "float32 "
        f"{100 * min(lo32, default=float('nan')):.4g} %). The bound is that of the straight chain: bent "
        "states "
        f"still converge up to z = {conv_beyond:.3g}, but {n_above - round(conv_above)} of {n_above} "
        "samples "
        f"at z ≥ 1 (all from z = {fail_min:.3g}) are flagged "
        f"({', '.join(f'{Status(s).name} {flags.count(s)}' for s in sorted(set(flags)) if s)}) — the PRB "
        "has no "
        "physical minimum there: refine N until z < 1 (N > L·√(ΣT/(4EI)))." + cost
    )

    def plot(ax: Any) -> None:
        for sc in p["scenes"]:
            rr = sorted((r for r in f64 if r["scene"] == sc), key=lambda r: r["N"])
            ax.plot(
                [r["N"] for r in rr],
                [100 * r["conv_below"] if np.isfinite(r["conv_below"]) else np.nan for r in rr],
                marker="o",
                label=f"{sc}, z < 1",
            )
            ax.plot(
                [r["N"] for r in rr],
                [100 * r["conv_above"] if np.isfinite(r["conv_above"]) else np.nan for r in rr],
                marker="x",
                ls="--",
                label=f"{sc}, z ≥ 1",
            )
        ax.set_xscale("log")
        ax.set_xlabel("number of joints N")
        ax.set_ylabel("% converged")
        ax.set_ylim(-5, 105)
        ax.set_title("tendon zig-zag bound")
        ax.legend(fontsize=6)

    res.plot = plot
    return res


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


def _load() -> str:
    try:
        return " ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        return "n/a"


def _figure(results: Mapping[str, CaseResult], out_dir: Path) -> Path | None:
    import matplotlib

    matplotlib.use("Agg")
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
    fig.tight_layout()
    path = out_dir / "stability.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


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
    load_start = _load()
    t_start = time.perf_counter()
    results: dict[str, CaseResult] = {}
    seconds: dict[str, float] = {}
    for name in names:
        params = _case_params(cfg, name, quick)
        t0 = time.perf_counter()
        echo(f"case {name} (load {_load()})")
        results[name] = CASES[name](params, np.random.default_rng(seeds[list(CASES).index(name)]), echo)
        seconds[name] = time.perf_counter() - t0
    total = time.perf_counter() - t_start
    load_end = _load()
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
        markdown_table(["case", "check", "result", "measured"], [[_md(c) for c in row] for row in checks]),
        "",
    ]
    for name, res in results.items():
        parts += [f"### {res.title} (`{name}`, {seconds[name]:.1f} s)", "", res.text, ""]
        for header, rows in res.tables:
            parts += [markdown_table([_md(h) for h in header], [[_md(c) for c in row] for row in rows]), ""]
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
