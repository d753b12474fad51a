"""PRB accuracy against run time: the pseudo-rigid-body chain against continuum references.

For N joints in both layouts (``hencky``, second order, and ``uniform``, first order) each reference case
of :data:`CASES` is solved for a few load levels in one batch and compared with the continuum solution of
:mod:`morphnet.references` (PHYSICS.md §7): tip position error / L, tip angle error, and agreement of the
Morse labels (``initial`` and exact ``max`` strategies) with those of the reference curve (resampled to
``label_links`` links). The time per equilibrium is the median wall time of the batched solve divided by
the number of load levels.

The scene builders here (:func:`rod`, :func:`tip_magnet_scene`, :func:`field_for`, :func:`tip_force_scene`,
:func:`tendon_scene`, :func:`epm_scene`) are also the set-ups of ``tests/test_references_prb.py``.
"""

from __future__ import annotations

import itertools
import math
import statistics
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from morphnet import Magnet, Robot, Scene, morse
from morphnet import references as ref
from morphnet.bench.report import Echo, SuiteReport, markdown_table
from morphnet.loads import DipoleField, Tendon, TipForce, UniformField

__all__ = [
    "CASES",
    "EI",
    "EPM_CASE",
    "M_TIP",
    "TENDON_R",
    "Case",
    "D",
    "E",
    "L",
    "epm_scene",
    "field_for",
    "reference_label",
    "rod",
    "run",
    "tendon_scene",
    "tip_angle",
    "tip_force_scene",
    "tip_magnet_scene",
]

# ------------------------------------------------------------------------------------------- reference rod
L = 0.05  #: length (m)
D = 2e-3  #: diameter (m)
E = 1e6  #: Young's modulus (Pa)
EI = E * math.pi * D**4 / 64  #: bending stiffness (N·m²)
M_TIP = 1.8e-3  #: Ø1×2 mm N52 tip magnet (A·m²)
TENDON_R = 8e-4  #: tendon offset (m)
#: EPM reference: Ø2×2 mm tip magnet (A·m²), EPM position (x, z) in m and moment (x, z) in A·m²
EPM_CASE: dict[str, Any] = {"m_tip": 7.2e-3, "p_epm": (0.03, 0.12), "m_epm": (0.0, 100.0)}


def rod(n: int = 20, planar: bool = True, layout: str = "hencky", **kw: Any) -> Robot:
    """The reference rod (L 50 mm, Ø2 mm, E 1 MPa) with ``n`` joints."""
    return Robot(length=L, n_joints=n, youngs_modulus=E, outer_diameter=D, planar=planar, layout=layout, **kw)


def tip_magnet_scene(n: int = 20, planar: bool = True, layout: str = "hencky") -> Scene:
    """Axial tip magnet :data:`M_TIP` in a uniform field (actuation ``B``)."""
    return Scene(rod(n, planar, layout), [Magnet(L, (0.0, 0.0, M_TIP))], [UniformField()])


def field_for(beta: float, phi: float, planar: bool = True) -> np.ndarray:
    """Uniform field of dimensionless strength β = mBL/EI at angle φ from +z (toward +x)."""
    b = beta * EI / (M_TIP * L)
    return np.array(
        [b * math.sin(phi), b * math.cos(phi)] if planar else [b * math.sin(phi), 0.0, b * math.cos(phi)]
    )


def tip_force_scene(n: int = 20, layout: str = "hencky") -> Scene:
    """Dead tip force (actuation ``(F_x, F_z)``)."""
    return Scene(rod(n, layout=layout), [], [TipForce()])


def tendon_scene(n: int = 20, planar: bool = True, layout: str = "hencky") -> Scene:
    """Tendon(s) at offset :data:`TENDON_R` toward +x (spatial: a second one at 120°), tension actuation."""
    loads = [Tendon(TENDON_R, 0.0)] if planar else [Tendon(TENDON_R, 0.0), Tendon(TENDON_R, 2 * math.pi / 3)]
    return Scene(rod(n, planar, layout), [], loads)


def epm_scene(n: int = 20, layout: str = "hencky", m_tip: float | None = None) -> Scene:
    """Tip magnet (default ``EPM_CASE["m_tip"]``) in the field of an external permanent magnet (actuation
    ``(p_x, p_z, m_x, m_z)``)."""
    m = float(EPM_CASE["m_tip"] if m_tip is None else m_tip)
    return Scene(rod(n, layout=layout), [Magnet(L, (0.0, 0.0, m))], [DipoleField()])


def tip_angle(eq: Any) -> np.ndarray:
    """Tip tangent angle from +z toward +x (rad) of a planar batch ``(B,)``."""
    t = eq.tangents[:, -1].double()
    return torch.atan2(t[:, 0], t[:, 2]).numpy()


# ------------------------------------------------------------------------------------------- cases
@dataclass(frozen=True)
class Case:
    """A reference case: a scene builder, load levels, their actuations and continuum references.

    ``reference(level)`` returns the tip angle ``theta_L`` (rad), the tip ``x_L``, ``z_L`` in units of L and
    the profile ``s`` (units of L) and ``theta`` (rad) of the continuum solution.
    """

    name: str
    description: str
    levels: tuple[Any, ...]
    scene: Callable[[int, str], Scene]
    actuation: Callable[[Any], np.ndarray]
    reference: Callable[[Any], dict[str, Any]]
    level_name: Callable[[Any], str]


def _tip_magnet_ref(level: tuple[float, float]) -> dict[str, Any]:
    beta, phi = level
    th = ref.tip_magnet_continuation_angle(beta, phi)
    x, z = ref.arc_tip_position(th, 1.0)
    s = np.linspace(0.0, 1.0, 401)
    return {"theta_L": th, "x_L": x, "z_L": z, "s": s, "theta": th * s}


def _elastica_ref(level: tuple[float, float]) -> dict[str, Any]:
    alpha, psi = level
    r = ref.elastica_tip_force(alpha, psi, n_samples=401)
    return {k: r[k] for k in ("theta_L", "x_L", "z_L", "s", "theta")}


def _per_length(r: dict[str, Any]) -> dict[str, Any]:
    """A dimensional reference solution with its lengths divided by L."""
    scaled = {k: r[k] / L for k in ("x_L", "z_L", "s")}
    return {"theta_L": r["theta_L"], **scaled, "theta": r["theta"]}


def _tendon_ref(tension: float) -> dict[str, Any]:
    return _per_length(ref.tendon_arc(tension, TENDON_R, EI, L, n_samples=401))


def _epm_ref(m_epm: tuple[float, float]) -> dict[str, Any]:
    return _per_length(
        ref.kirchhoff_epm_planar(L, EI, EPM_CASE["m_tip"], EPM_CASE["p_epm"], m_epm, n_samples=401)
    )


CASES: dict[str, Case] = {
    c.name: c
    for c in (
        Case(
            "tip_magnet",
            "tip magnet in a uniform field: circular arc, θ_L = β sin(φ − θ_L) (PHYSICS.md §7.1)",
            ((1.0, math.pi / 2), (3.0, math.pi / 2), (8.0, 2.5)),
            lambda n, layout: tip_magnet_scene(n, layout=layout),
            lambda lv: field_for(*lv),
            _tip_magnet_ref,
            lambda lv: f"β={lv[0]:g}, φ={lv[1]:.3g}",
        ),
        Case(
            "elastica",
            "dead tip force: Bisshopp–Drucker elastica (elliptic integrals, PHYSICS.md §7.2)",
            ((1.0, math.pi / 2), (5.0, math.pi / 2), (10.0, 2.5)),
            tip_force_scene,
            lambda lv: lv[0] * EI / L**2 * np.array([math.sin(lv[1]), math.cos(lv[1])]),
            _elastica_ref,
            lambda lv: f"α={lv[0]:g}, ψ={lv[1]:.3g}",
        ),
        Case(
            "epm",
            "tip magnet and a point-dipole EPM at (30, 120) mm: planar Kirchhoff BVP (solve_bvp, §7.4)",
            ((0.0, 50.0), (0.0, 100.0)),
            epm_scene,
            lambda lv: np.array([*EPM_CASE["p_epm"], *lv]),
            _epm_ref,
            lambda lv: f"m_A=({lv[0]:g}, {lv[1]:g}) A·m²",
        ),
        Case(
            "tendon",
            f"tendon at {TENDON_R * 1e3:g} mm offset: circular arc κ = Tr/EI (§7.3)",
            (0.01, 0.02, 0.04),
            lambda n, layout: tendon_scene(n, layout=layout),
            lambda lv: np.array([lv]),
            _tendon_ref,
            lambda lv: f"T={lv:g} N",
        ),
    )
}

_STRATEGIES = ("initial", "max")


def _planar_tangents(theta: np.ndarray) -> torch.Tensor:
    th = torch.as_tensor(np.asarray(theta, dtype=np.float64))
    return torch.stack([torch.sin(th), torch.zeros_like(th), torch.cos(th)], dim=-1)


def reference_label(r: Mapping[str, Any], n_links: int) -> dict[str, int]:
    """Morse counts (``initial``, ``max``) of a reference curve resampled to ``n_links`` equal links."""
    s_mid = (np.arange(n_links) + 0.5) / n_links
    theta = np.interp(s_mid, np.asarray(r["s"]), np.asarray(r["theta"]))
    t = _planar_tangents(theta)[None]
    return {s: int(morse.describe(t, s).count[0]) for s in _STRATEGIES}


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def _measure(
    case: Case,
    refs: list[dict[str, Any]],
    labels: list[dict[str, int]],
    n: int,
    layout: str,
    repeats: int,
    dtype: torch.dtype,
) -> dict[str, Any]:
    scene = case.scene(n, layout)
    u = np.stack([case.actuation(lv) for lv in case.levels])
    eq = scene.solve(u, dtype=dtype)  # warm-up (and the measured equilibria)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        scene.solve(u, dtype=dtype)
        times.append(time.perf_counter() - t0)
    tip = eq.positions[:, -1].double().numpy() / L
    x_ref = np.array([r["x_L"] for r in refs])
    z_ref = np.array([r["z_L"] for r in refs])
    tip_err = np.hypot(tip[:, 0] - x_ref, tip[:, 2] - z_ref)
    ang_err = np.abs(_wrap(tip_angle(eq) - np.array([r["theta_L"] for r in refs])))
    prb_labels = {s: morse.describe(eq.tangents.double(), s).count.numpy() for s in _STRATEGIES}
    agree = [int(prb_labels[s][k]) == labels[k][s] for k in range(len(refs)) for s in _STRATEGIES]
    ok = (eq.converged & eq.stable).numpy()
    return {
        "case": case.name,
        "layout": layout,
        "n_joints": n,
        "tip_error_over_L": tip_err.tolist(),
        "tip_angle_error_rad": ang_err.tolist(),
        "max_tip_error_over_L": float(tip_err.max()),
        "max_tip_angle_error_rad": float(ang_err.max()),
        "label_agreement": float(np.mean(agree)),
        "prb_labels": {s: v.tolist() for s, v in prb_labels.items()},
        "converged_stable": float(ok.mean()),
        "status": [str(s) for s in eq.status.tolist()],
        "solve_seconds": times,
        "seconds_per_equilibrium": statistics.median(times) / len(case.levels),
    }


def _orders(rows: list[dict[str, Any]]) -> dict[str, dict[str, list[float]]]:
    """Observed orders log(e_i/e_{i+1}) / log(N_{i+1}/N_i) of the max tip error per case and layout."""
    out: dict[str, dict[str, list[float]]] = {}
    for r in rows:
        out.setdefault(r["case"], {}).setdefault(r["layout"], [])
    for case, layouts in out.items():
        for layout in layouts:
            sel = sorted(
                (r["n_joints"], r["max_tip_error_over_L"])
                for r in rows
                if r["case"] == case and r["layout"] == layout
            )
            layouts[layout] = [
                math.log(e0 / e1) / math.log(n1 / n0) if e0 > 0 and e1 > 0 else float("nan")
                for (n0, e0), (n1, e1) in itertools.pairwise(sel)
            ]
    return out


def _plot(rows: list[dict[str, Any]], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cases = list(dict.fromkeys(r["case"] for r in rows))
    layouts = list(dict.fromkeys(r["layout"] for r in rows))
    colours = {c: f"C{i}" for i, c in enumerate(cases)}
    styles = {"hencky": ("-", "o"), "uniform": ("--", "s")}
    fig, axes = plt.subplots(1, 2, figsize=(13, 5.2))
    for case in cases:
        for layout in layouts:
            sel = sorted(
                (r for r in rows if r["case"] == case and r["layout"] == layout), key=lambda r: r["n_joints"]
            )
            if not sel:
                continue
            ls, mk = styles.get(layout, ("-.", "^"))
            t = np.array([1e3 * r["seconds_per_equilibrium"] for r in sel])
            e = np.maximum([r["max_tip_error_over_L"] for r in sel], 1e-16)
            n = [r["n_joints"] for r in sel]
            axes[0].loglog(t, e, ls=ls, marker=mk, color=colours[case], label=f"{case}, {layout}")
            for ti, ei, ni in zip(t, e, n, strict=True):
                axes[0].annotate(
                    str(ni),
                    (ti, ei),
                    textcoords="offset points",
                    xytext=(4, 3),
                    fontsize=7,
                    color=colours[case],
                )
            axes[1].loglog(n, e, ls=ls, marker=mk, color=colours[case], label=f"{case}, {layout}")
    ns = np.array(sorted({r["n_joints"] for r in rows}), dtype=float)
    if ns.size:
        axes[1].loglog(ns, 0.5 / ns, ":", color="0.4", label="∝ 1/N")
        axes[1].loglog(ns, 0.5 / ns**2, ":", color="0.7", label="∝ 1/N²")
    axes[0].set_xlabel("time per equilibrium (ms, batched solve of the load levels)")
    axes[0].set_ylabel("max tip position error / L")
    axes[0].set_title("PRB error against run time (points: N)")
    axes[1].set_xlabel("joints N")
    axes[1].set_ylabel("max tip position error / L")
    axes[1].set_title("convergence in N")
    for ax in axes:
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _params(cfg: Mapping[str, Any], quick: bool) -> dict[str, Any]:
    p = {k: v for k, v in cfg.items() if k != "quick_overrides"}
    if quick:
        p.update(cfg.get("quick_overrides") or {})
    p.setdefault("n_joints", [5, 10, 20, 40, 80, 160])
    p.setdefault("layouts", ["hencky", "uniform"])
    p.setdefault("cases", list(CASES))
    p.setdefault("repeats", 5)
    p.setdefault("dtype", "float64")
    p.setdefault("label_links", 400)
    unknown = [c for c in p["cases"] if c not in CASES]
    if unknown:
        raise ValueError(f"prb.cases: unknown case {unknown[0]!r} (known: {', '.join(CASES)})")
    return p


def run(cfg: Mapping[str, Any], out_dir: Path, quick: bool, echo: Echo) -> SuiteReport:
    """The ``prb`` suite (see the module docstring)."""
    p = _params(cfg, quick)
    dtype = {"float64": torch.float64, "float32": torch.float32}[str(p["dtype"])]
    ns: Sequence[int] = [int(n) for n in p["n_joints"]]
    rows: list[dict[str, Any]] = []
    refs_data: dict[str, Any] = {}
    for name in p["cases"]:
        case = CASES[name]
        t0 = time.perf_counter()
        refs = [case.reference(lv) for lv in case.levels]
        labels = [reference_label(r, int(p["label_links"])) for r in refs]
        ref_s = time.perf_counter() - t0
        refs_data[name] = {
            "levels": [case.level_name(lv) for lv in case.levels],
            "theta_L": [r["theta_L"] for r in refs],
            "x_L": [r["x_L"] for r in refs],
            "z_L": [r["z_L"] for r in refs],
            "labels": labels,
            "reference_seconds": ref_s,
        }
        echo(f"{name}: references in {ref_s:.2f} s; labels {labels}")
        for layout in p["layouts"]:
            for n in ns:
                row = _measure(case, refs, labels, n, str(layout), int(p["repeats"]), dtype)
                rows.append(row)
                echo(
                    f"{name:>10} {layout:>7} N={n:<4d} tip err {row['max_tip_error_over_L']:.2e} L, "
                    f"angle err {row['max_tip_angle_error_rad']:.1e} rad, "
                    f"labels {row['label_agreement']:.0%}, "
                    f"{1e3 * row['seconds_per_equilibrium']:.2f} ms/eq"
                )
    orders = _orders(rows)
    fig = _plot(rows, out_dir / "prb_error_vs_time.png")
    table = markdown_table(
        [
            "case",
            "layout",
            "N",
            "max tip error / L",
            "max tip angle error (rad)",
            "label agreement",
            "conv.+stable",
            "ms / equilibrium",
        ],
        [
            [
                r["case"],
                r["layout"],
                r["n_joints"],
                f"{r['max_tip_error_over_L']:.2e}",
                f"{r['max_tip_angle_error_rad']:.1e}",
                f"{r['label_agreement']:.0%}",
                f"{r['converged_stable']:.0%}",
                f"{1e3 * r['seconds_per_equilibrium']:.3g}",
            ]
            for r in rows
        ],
    )
    order_rows = [
        [case, layout, ", ".join(f"{x:.2f}" for x in v)]
        for case, lay in orders.items()
        for layout, v in lay.items()
    ]
    case_lines = [
        f"* `{c}` — {CASES[c].description}; load levels: "
        + "; ".join(
            f"{lv} (θ_L = {th:.3f} rad, labels initial/max {lab['initial']}/{lab['max']})"
            for lv, th, lab in zip(
                refs_data[c]["levels"], refs_data[c]["theta_L"], refs_data[c]["labels"], strict=True
            )
        )
        for c in p["cases"]
    ]
    far = [r for r in rows if r["converged_stable"] == 1.0 and r["max_tip_error_over_L"] > 0.1]
    far_line = (
        "Converged and stable yet more than 0.1 L from the continuum: "
        + ", ".join(f"{r['case']} {r['layout']} N={r['n_joints']}" for r in far)
        + " — the coarse chain's own equilibrium, not a solver failure: first-order error of the uniform "
        "layout at small N, and for tendons routed through link centres chords that cut the arc's corners "
        "(beyond the zig-zag bound Σ T l²/(4EI) ≥ 1 the chain has no shape near the arc; see the stability "
        "suite)."
        if far
        else ""
    )
    md = "\n".join(
        [
            "Pseudo-rigid-body chain with N joints (Hencky: second order; uniform: first order) against "
            "continuum references of `morphnet.references`. Per (case, layout, N) the load levels are solved "
            f"in one batch ({p['dtype']}, continuation from rest); errors are the maxima over the levels; "
            "label agreement counts the `initial` and exact `max` Morse counts equal to those of the "
            f"reference curve (resampled to {p['label_links']} links); time per equilibrium = median of "
            f"{p['repeats']} batched solves / number of levels (one process, after a warm-up).",
            "",
            *case_lines,
            "",
            table,
            "",
            "Observed order of the tip error between consecutive N (log e_i/e_{i+1} / log N_{i+1}/N_i):",
            "",
            markdown_table(["case", "layout", "orders"], order_rows),
            *(["", far_line] if far_line else []),
        ]
    )
    return SuiteReport(
        name="prb",
        markdown=md,
        figures=[fig],
        data={"params": p, "references": refs_data, "rows": rows, "orders": orders},
    )
