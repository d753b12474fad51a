"""PRB accuracy against run time: the pseudo-rigid-body chain against continuum references.

For N joints in each layout (``hencky``: second order, with the elastic sections split at point loads;
``gauss``: links on Gauss nodes, fourth order under point torques; ``uniform``: first order; ``grid``:
Hencky with loads inside the robot on whichever link holds them, for the cases with such loads) each
reference case of :data:`CASES` is solved for a few load levels in one batch and compared with the
continuum solution of :mod:`morphnet.references` (docs/physics.md §7): tip position error / L, tip angle
error,
and agreement of the Morse labels (``initial`` and ``distal``) with those of the reference curve. The time
per equilibrium is the median wall time of the batched solve divided by the number of load levels.
:func:`scene_fidelity` measures a shipped scene on random actuations against its continuum (or converged)
reference.

The scene builders here (:func:`rod`, :func:`tip_magnet_scene`, :func:`field_for`, :func:`tip_force_scene`,
:func:`tendon_scene`, :func:`epm_scene`, …) are also the set-ups of ``tests/test_references_prb.py``.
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

from morphnet import references as ref
from morphnet.bench.report import Echo, SuiteReport, markdown_table, save_figure
from morphnet.morphology import morse
from morphnet.physics.loads import DipoleField, Tendon, TipForce, UniformField
from morphnet.physics.robot import Magnet, Robot
from morphnet.physics.scene import Scene

__all__ = [
    "CASES",
    "EI",
    "EPM_CASE",
    "M_TIP",
    "STRATEGIES",
    "TENDON_R",
    "Case",
    "D",
    "E",
    "L",
    "disk_tendon_scene",
    "epm_inside_scene",
    "epm_scene",
    "field_for",
    "magnets_scene",
    "reference_label",
    "rod",
    "rod_tendons",
    "run",
    "scene_fidelity",
    "scene_reference",
    "tdcr_scene",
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

    ``reference(level)`` returns the tip ``tip (3,)`` in units of L, its tangent ``tip_tangent (3,)`` and
    tangent samples ``tangents (n, 3)`` of the continuum curve (with the points where its curvature jumps),
    from which its Morse labels are computed. ``interior``: loads act inside the robot, so the layout
    ``grid`` (Hencky without the sections split at the loads) is measured too.
    """

    name: str
    description: str
    levels: tuple[Any, ...]
    scene: Callable[[int, str], Scene]
    actuation: Callable[[Any], np.ndarray]
    reference: Callable[[Any], dict[str, Any]]
    level_name: Callable[[Any], str]
    interior: bool = False


def _planar_reference(theta: np.ndarray, x_l: float, z_l: float) -> dict[str, Any]:
    """Reference dict of a planar curve from tangent-angle samples and its tip (units of L)."""
    t = np.stack([np.sin(theta), np.zeros_like(theta), np.cos(theta)], axis=-1)
    return {"tip": np.array([x_l, 0.0, z_l]), "tip_tangent": t[-1], "tangents": t}


def _tip_magnet_ref(level: tuple[float, float]) -> dict[str, Any]:
    beta, phi = level
    th = ref.tip_magnet_continuation_angle(beta, phi)
    x, z = ref.arc_tip_position(th, 1.0)
    return _planar_reference(th * np.linspace(0.0, 1.0, 401), x, z)


def _elastica_ref(level: tuple[float, float]) -> dict[str, Any]:
    alpha, psi = level
    r = ref.elastica_tip_force(alpha, psi, n_samples=401)
    return _planar_reference(np.asarray(r["theta"]), r["x_L"], r["z_L"])


def _epm_ref(m_epm: tuple[float, float]) -> dict[str, Any]:
    r = ref.kirchhoff_epm_planar(L, EI, EPM_CASE["m_tip"], EPM_CASE["p_epm"], m_epm, n_samples=401)
    return _planar_reference(np.asarray(r["theta"]), r["x_L"] / L, r["z_L"] / L)


def _rod_reference(r: dict[str, Any], length: float = L) -> dict[str, Any]:
    """Reference dict of a :func:`~morphnet.references.kirchhoff_rod` solution."""
    return {"tip": r["tip"] / length, "tip_tangent": r["tangents"][-1], "tangents": r["tangents"]}


#: Three Ø1×2 mm magnets at L/3, 2L/3, L: axial (+, −, +) in the plane, the middle one transverse in space
MAG3 = (L / 3, 2 * L / 3, L)
MAG3_PLANAR = ((0.0, 0.0, M_TIP), (0.0, 0.0, -M_TIP), (0.0, 0.0, M_TIP))
MAG3_SPATIAL = ((0.0, 0.0, M_TIP), (M_TIP, 0.0, 0.0), (0.0, 0.0, M_TIP))
#: EPM on magnets inside the robot: (s, body moment) of two magnets, EPM position and moment (x, z)
EPM_INSIDE: dict[str, Any] = {
    "magnets": ((L / 2, (0.0, 0.0, -3.6e-3)), (L, (0.0, 0.0, 7.2e-3))),
    "p_epm": (0.03, 0.11),
}
#: Two-segment TDCR (the tdcr_2seg scene) and a tendon routed through 5 disks (the reference rod)
TDCR = "tdcr_2seg"
DISKS = 5


def magnets_scene(n: int = 20, layout: str = "hencky", planar: bool = True) -> Scene:
    """Three point magnets inside the reference rod (:data:`MAG3`), uniform field (layout ``grid``: Hencky
    with the magnets on the link grid)."""
    moments = MAG3_PLANAR if planar else MAG3_SPATIAL
    return Scene(
        _rod_layout(n, layout, planar),
        [Magnet(s, m) for s, m in zip(MAG3, moments, strict=True)],
        [UniformField()],
    )


def _rod_layout(n: int, layout: str, planar: bool = True) -> Robot:
    if layout == "grid":
        return rod(n, planar, "hencky", split_at_loads=False)
    return rod(n, planar, layout)


def _field(b_mt: Sequence[float], planar: bool) -> np.ndarray:
    b = np.asarray(b_mt, dtype=float) * 1e-3
    return b[[0, 2]] if planar else b


def _magnets_ref(planar: bool) -> Callable[[Any], dict[str, Any]]:
    moments = MAG3_PLANAR if planar else MAG3_SPATIAL

    def reference(b_mt: tuple[float, float, float]) -> dict[str, Any]:
        field = np.asarray(b_mt) * 1e-3
        if planar:
            r = ref.point_magnets_planar(L, EI, MAG3, moments, field[[0, 2]][None])
            s = np.union1d(np.linspace(0.0, L, 401), r["node_s"])
            theta = ref.arcs_theta(r["node_s"], r["node_angle"], s)[0]
            return _planar_reference(theta, r["x_L"][0] / L, r["z_L"][0] / L)
        magnets = [ref.RodMagnet(s, m) for s, m in zip(MAG3, moments, strict=True)]
        return _rod_reference(ref.kirchhoff_rod(L, EI, EI / 1.5, magnets=magnets, field=field))

    return reference


def epm_inside_scene(n: int = 20, layout: str = "hencky") -> Scene:
    """Two magnets inside the reference rod (:data:`EPM_INSIDE`) in an EPM's field (actuation
    ``(p_x, p_z, m_x, m_z)``)."""
    magnets = [Magnet(s, m) for s, m in EPM_INSIDE["magnets"]]
    return Scene(_rod_layout(n, layout), magnets, [DipoleField()])


def _epm_inside_ref(m_epm: tuple[float, float]) -> dict[str, Any]:
    px, pz = EPM_INSIDE["p_epm"]
    magnets = [ref.RodMagnet(s, m) for s, m in EPM_INSIDE["magnets"]]
    source = ((px, 0.0, pz), (m_epm[0], 0.0, m_epm[1]))
    return _rod_reference(ref.kirchhoff_rod(L, EI, EI / 1.5, magnets=magnets, source=source, steps=2))


def tdcr_scene(n: int = 20, layout: str = "hencky", tip_force: bool = False) -> Scene:
    """The shipped two-segment TDCR (``n`` joints) (``tip_force``: actuation ``(T1…T6, F_x, F_y, F_z)``)."""
    from morphnet.physics.config import load_scene_config

    cfg = load_scene_config(TDCR)
    robot = {**cfg["robot"], "n_joints": n, "layout": "hencky" if layout == "grid" else layout}
    loads = cfg["loads"] + ([{"type": "tip_force"}] if tip_force else [])
    return Scene.from_config({**cfg, "robot": {**robot, "split_at_loads": layout != "grid"}, "loads": loads})


def rod_tendons(scene: Scene, tensions: Sequence[float]) -> list[ref.RodTendon]:
    """The scene's tendons (in order) as :class:`~morphnet.references.RodTendon` s with these tensions."""
    out = []
    for load, tension in zip((ld for ld in scene.loads if isinstance(ld, Tendon)), tensions, strict=False):
        disks = tuple(load.disk_positions(scene.length)) if load.routing == "disks" else None
        out.append(ref.RodTendon(float(tension), load.offset, load.psi, load.end(scene.length), disks))
    return out


def _tdcr_ref(u: tuple[float, ...]) -> dict[str, Any]:
    scene = tdcr_scene(4, tip_force=len(u) > 6)
    ei, length = scene.ei_ref, scene.length
    r = ref.kirchhoff_rod(
        length,
        ei,
        ei / (1 + scene.robot.poisson),
        tendons=rod_tendons(scene, u[:6]),
        tip_force=u[6:] if len(u) > 6 else (0.0, 0.0, 0.0),
        steps=2,
    )
    return _rod_reference(r, length)


def disk_tendon_scene(n: int = 20, layout: str = "hencky") -> Scene:
    """A tendon at :data:`TENDON_R` through :data:`DISKS` equally spaced disks (planar)."""
    return Scene(_rod_layout(n, layout), [], [Tendon(TENDON_R, routing="disks", disks=DISKS)])


def _disk_tendon_ref(tension: float) -> dict[str, Any]:
    disks = tuple(L * np.arange(1, DISKS + 1) / DISKS)
    tendon = ref.RodTendon(tension, TENDON_R, 0.0, L, disks)
    return _rod_reference(ref.kirchhoff_rod(L, EI, EI / 1.5, tendons=[tendon], steps=2))


def _tendon_ref(tension: float) -> dict[str, Any]:
    r = ref.tendon_arc(tension, TENDON_R, EI, L, n_samples=401)
    return _planar_reference(np.asarray(r["theta"]), r["x_L"] / L, r["z_L"] / L)


def _mt(b: Sequence[float]) -> str:
    return "B=(" + ", ".join(f"{x:g}" for x in b) + ") mT"


def _epm_case(
    name: str,
    description: str,
    moments: tuple[tuple[float, float], ...],
    scene: Callable[[int, str], Scene],
    pose: Sequence[float],
    reference: Callable[[Any], dict[str, Any]],
    interior: bool = False,
) -> Case:
    """A case whose levels are the moments of an EPM at ``pose``."""
    return Case(
        name,
        description,
        moments,
        scene,
        lambda lv: np.array([*pose, *lv]),
        reference,
        lambda lv: f"m_A=({lv[0]:g}, {lv[1]:g}) A·m²",
        interior,
    )


CASES: dict[str, Case] = {
    c.name: c
    for c in (
        Case(
            "tip_magnet",
            "tip magnet in a uniform field: circular arc, θ_L = β sin(φ − θ_L) (docs/physics.md §7.1)",
            ((1.0, math.pi / 2), (3.0, math.pi / 2), (8.0, 2.5)),
            lambda n, layout: tip_magnet_scene(n, layout=layout),
            lambda lv: field_for(*lv),
            _tip_magnet_ref,
            lambda lv: f"β={lv[0]:g}, φ={lv[1]:.3g}",
        ),
        Case(
            "elastica",
            "dead tip force: Bisshopp–Drucker elastica (elliptic integrals, docs/physics.md §7.2)",
            ((1.0, math.pi / 2), (5.0, math.pi / 2), (10.0, 2.5)),
            tip_force_scene,
            lambda lv: lv[0] * EI / L**2 * np.array([math.sin(lv[1]), math.cos(lv[1])]),
            _elastica_ref,
            lambda lv: f"α={lv[0]:g}, ψ={lv[1]:.3g}",
        ),
        _epm_case(
            "epm",
            "tip magnet and a point-dipole EPM at (30, 120) mm: planar Kirchhoff BVP (solve_bvp, §7.4)",
            ((0.0, 50.0), (0.0, 100.0)),
            epm_scene,
            EPM_CASE["p_epm"],
            _epm_ref,
        ),
        Case(
            "magnets_planar",
            "three point magnets (+, −, +) at L/3, 2L/3, L in a uniform field: exact chain of arcs",
            ((40.0, 0.0, 0.0), (56.6, 0.0, -56.6), (-20.5, 0.0, -56.4)),
            lambda n, layout: magnets_scene(n, layout),
            lambda lv: _field(lv, True),
            _magnets_ref(True),
            _mt,
            interior=True,
        ),
        Case(
            "magnets_spatial",
            "three point magnets, the middle one transverse, in a uniform field: spatial Kirchhoff rod "
            "(shooting)",
            ((20.0, 30.0, -10.0), (-30.0, 10.0, 35.0)),
            lambda n, layout: magnets_scene(n, layout, planar=False),
            lambda lv: _field(lv, False),
            _magnets_ref(False),
            _mt,
            interior=True,
        ),
        _epm_case(
            "epm_inside",
            "magnets at L/2 (−) and L (+) in the field of an EPM at (30, 110) mm: Kirchhoff rod with "
            "field-gradient forces (shooting)",
            ((20.0, 90.0), (0.0, 120.0)),
            epm_inside_scene,
            EPM_INSIDE["p_epm"],
            _epm_inside_ref,
            interior=True,
        ),
        Case(
            "tendon",
            f"tendon at {TENDON_R * 1e3:g} mm offset parallel to the backbone: circular arc κ = Tr/EI (§7.3)",
            (0.01, 0.02, 0.04),
            lambda n, layout: tendon_scene(n, layout=layout),
            lambda lv: np.array([lv]),
            _tendon_ref,
            lambda lv: f"T={lv:g} N",
        ),
        Case(
            "tdcr",
            "two-segment TDCR (tdcr_2seg, Rao et al. 2021), segment-1 tendons end at 0.2 m: Kirchhoff rod "
            "(constant curvature per segment)",
            ((2.0, 0.0, 0.0, 0.0, 0.0, 3.0), (4.0, 1.0, 0.0, 0.0, 2.5, 0.0), (0.0, 0.0, 3.5, 4.0, 0.0, 0.0)),
            lambda n, layout: tdcr_scene(n, layout),
            lambda lv: np.array(lv),
            _tdcr_ref,
            lambda lv: "T=(" + ", ".join(f"{x:g}" for x in lv) + ") N",
            interior=True,
        ),
        Case(
            "tdcr_force",
            "the TDCR with a tip force: Kirchhoff rod (shooting)",
            ((3.0, 0.0, 0.5, 0.0, 2.0, 0.0, 0.1, -0.05, 0.0), (0.0, 2.5, 0.0, 1.5, 0.0, 1.0, 0.0, 0.1, -0.2)),
            lambda n, layout: tdcr_scene(n, layout, tip_force=True),
            lambda lv: np.array(lv),
            _tdcr_ref,
            lambda lv: (
                "T=(" + ", ".join(f"{x:g}" for x in lv[:6]) + f") N, F=({lv[6]:g}, {lv[7]:g}, {lv[8]:g}) N"
            ),
            interior=True,
        ),
        Case(
            "tendon_disks",
            f"tendon at {TENDON_R * 1e3:g} mm offset straight between {DISKS} disks: Kirchhoff rod with "
            "point loads at the disk holes (shooting)",
            (0.01, 0.02),
            disk_tendon_scene,
            lambda lv: np.array([lv]),
            _disk_tendon_ref,
            lambda lv: f"T={lv:g} N",
            interior=True,
        ),
    )
}

STRATEGIES = ("initial", "distal")


def reference_label(tangents: Any) -> dict[str, int]:
    """Morse counts (:data:`STRATEGIES`) of a reference curve from its tangent samples ``(n, 3)``."""
    t = torch.as_tensor(np.asarray(tangents, dtype=np.float64))[None]
    return {s: int(morse.describe(t, s).count[0]) for s in STRATEGIES}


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
    tip = eq.positions[:, -1].double().numpy() / scene.length
    tip_err = np.linalg.norm(tip - np.stack([r["tip"] for r in refs]), axis=-1)
    t_tip, t_ref = eq.tangents[:, -1].double().numpy(), np.stack([r["tip_tangent"] for r in refs])
    # the angle between the tangents as atan2(|a × b|, a·b): arccos of the dot loses half the digits near 0
    ang_err = np.arctan2(np.linalg.norm(np.cross(t_tip, t_ref), axis=-1), (t_tip * t_ref).sum(-1))
    prb_labels = {s: morse.describe(eq.tangents.double(), s).count.numpy() for s in STRATEGIES}
    agree = [int(prb_labels[s][k]) == labels[k][s] for k in range(len(refs)) for s in STRATEGIES]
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

    import matplotlib.pyplot as plt

    cases = list(dict.fromkeys(r["case"] for r in rows))
    layouts = list(dict.fromkeys(r["layout"] for r in rows))
    colours = {c: f"C{i}" for i, c in enumerate(cases)}
    styles = {"hencky": ("-", "o"), "gauss": ("-.", "^"), "uniform": ("--", "s"), "grid": (":", "x")}
    fig, axes = plt.subplots(1, 2, figsize=(13, 7.2))
    for case in cases:
        for layout in layouts:
            sel = sorted(
                (r for r in rows if r["case"] == case and r["layout"] == layout), key=lambda r: r["n_joints"]
            )
            if not sel:
                continue
            ls, mk = styles[layout]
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
        axes[1].loglog(ns, 0.5 / ns**4, ":", color="0.85", label="∝ 1/N⁴")
    axes[0].set_xlabel("time per equilibrium (ms, batched solve of the load levels)")
    axes[0].set_ylabel("max tip position error / L")
    axes[0].set_title("PRB error against run time (points: N)")
    axes[1].set_xlabel("joints N")
    axes[1].set_ylabel("max tip position error / L")
    axes[1].set_title("convergence in N")
    for ax in axes:
        ax.grid(True, which="both", alpha=0.3)
    handles, labels = axes[1].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=6, fontsize=7)
    return save_figure(fig, path, rect=(0, 0.22, 1, 1))


# ------------------------------------------------------------------------------------------- scenes
def scene_reference(
    scene: Scene, u: np.ndarray, converged_n: int, samples: int = 401
) -> tuple[str, np.ndarray, torch.Tensor, np.ndarray]:
    """Continuum (or converged) reference of a shipped scene for actuations ``u``: a description, the tips
    ``(B, 3)`` in units of L, tangent samples ``(B, n, 3)`` (labels; ``samples`` evenly spaced points of a
    continuum curve, plus the points where its curvature jumps) and whether each reference converged to a
    stable state ``(B,)``.

    Exact where the physics allows (a tip magnet or point magnets in a uniform field: arcs; tendons routed
    parallel to the backbone without other loads: helices), otherwise the same PRB with ``converged_n``
    joints, its tip Richardson-extrapolated from ``converged_n / 2`` (second order)."""
    magnets = scene.magnets
    kinds = {type(ld).__name__ for ld in scene.loads}
    if kinds == {"UniformField"} and scene.planar and all(m.length == 0 for m in magnets):
        r = ref.point_magnets_planar(
            scene.length, scene.ei_ref, [m.s for m in magnets], [m.moment for m in magnets], u
        )
        s = np.union1d(np.linspace(0.0, scene.length, samples), r["node_s"])
        th = torch.as_tensor(ref.arcs_theta(r["node_s"], r["node_angle"], s))
        tips = np.stack([r["x_L"], np.zeros(len(u)), r["z_L"]], axis=1) / scene.length
        ok = np.asarray(r["converged"]) & (np.asarray(r["min_eigenvalue"]) > 0)
        return "exact arcs", tips, torch.stack((th.sin(), torch.zeros_like(th), th.cos()), dim=-1), ok
    if kinds == {"Tendon"} and scene.convex:
        gj = scene.ei_ref / (1 + scene.robot.poisson)
        rods = [
            ref.kirchhoff_rod(
                scene.length, scene.ei_ref, gj, tendons=rod_tendons(scene, x), n_samples=samples
            )
            for x in u
        ]
        tips = np.stack([r["tip"] for r in rods]) / scene.length
        ok = np.array([bool(r["converged"]) for r in rods])
        return "Kirchhoff rod (helices)", tips, torch.as_tensor(np.stack([r["tangents"] for r in rods])), ok
    fine, half = (scene.with_robot(n_joints=n) for n in (converged_n, converged_n // 2))
    eq, eq_half = fine.solve(u), half.solve(u)
    tips = (4 * eq.positions[:, -1] - eq_half.positions[:, -1]).double().numpy() / (3 * scene.length)
    return f"PRB N = {converged_n} (Richardson)", tips, eq.tangents, (eq.converged & eq.stable).numpy()


def scene_fidelity(
    name: str, n_samples: int, converged_n: int, seed: int = 0, layout: str | None = None
) -> dict[str, Any]:
    """Tip error and Morse-label agreement of a shipped scene (its own N; its own layout unless ``layout``
    is given) on random actuations from the dataset sampler (``sampler=field``: uniform in the field ball,
    other columns uniform in the bounds)."""
    from morphnet.datagen.config import FieldSampler
    from morphnet.datagen.sampling import make_sampler

    scene = Scene.from_config(name)
    if layout is not None:
        scene = scene.with_robot(layout=layout)
    u = make_sampler(FieldSampler(), scene, seed).sample(0, n_samples)
    t0 = time.perf_counter()
    eq = scene.solve(u)
    seconds = time.perf_counter() - t0
    t0 = time.perf_counter()
    kind, tips, t_ref, _ = scene_reference(scene, u, converged_n if scene.planar else converged_n // 2)
    ref_seconds = time.perf_counter() - t0
    err = np.linalg.norm(eq.positions[:, -1].numpy() / scene.length - tips, axis=-1)
    agree = {
        s: float((morse.describe(eq.tangents, s).count == morse.describe(t_ref, s).count).double().mean())
        for s in STRATEGIES
    }
    return {
        "scene": name,
        "layout": scene.robot.layout,
        "n_joints": scene.n_joints,
        "reference": kind,
        "samples": n_samples,
        "converged_stable": float((eq.converged & eq.stable).double().mean()),
        "median_tip_error_over_L": float(np.median(err)),
        "p95_tip_error_over_L": float(np.percentile(err, 95)),
        "max_tip_error_over_L": float(err.max()),
        "label_agreement": agree,
        "ms_per_equilibrium": 1e3 * seconds / n_samples,
        "reference_seconds": ref_seconds,
    }


def _params(cfg: Mapping[str, Any], quick: bool) -> dict[str, Any]:
    p = {k: v for k, v in cfg.items() if k != "quick_overrides"}
    if quick:
        p.update(cfg.get("quick_overrides") or {})
    p.setdefault("n_joints", [5, 10, 20, 40, 80, 160])
    p.setdefault("layouts", ["hencky", "uniform", "grid"])
    p.setdefault("cases", list(CASES))
    p.setdefault("repeats", 5)
    p.setdefault("dtype", "float64")
    p.setdefault("scenes", [])
    p.setdefault("scene_layouts", ["own"])
    p.setdefault("scene_samples", 1000)
    p.setdefault("converged_n", 160)
    p.setdefault("expect", {"max_median_tip_error": 2e-3, "min_label_agreement": 0.997})
    unknown = [c for c in p["cases"] if c not in CASES]
    if unknown:
        raise ValueError(f"prb.cases: unknown case {unknown[0]!r} (known: {', '.join(CASES)})")
    return p


def _scenes_section(p: Mapping[str, Any], echo: Echo) -> tuple[list[dict[str, Any]], list[str]]:
    rows = []
    for name, layout in itertools.product(p["scenes"], p["scene_layouts"]):
        own = layout == "own"
        r = scene_fidelity(
            str(name), int(p["scene_samples"]), int(p["converged_n"]), layout=None if own else layout
        )
        rows.append(r)
        echo(
            f"scene {name} ({r['layout']}): median tip err {r['median_tip_error_over_L']:.2e} L, labels "
            + ", ".join(f"{s} {a:.2%}" for s, a in r["label_agreement"].items())
            + f" ({r['reference']})"
        )
    if not rows:
        return rows, []
    exp = p["expect"]
    table = markdown_table(
        [
            "scene",
            "layout",
            "N",
            "reference",
            "samples",
            "conv.+stable",
            "tip error / L: median",
            "p95",
            "max",
            *(f"labels {s}" for s in STRATEGIES),
            "ms / eq",
            "meets the targets",
        ],
        [
            [
                r["scene"],
                r["layout"],
                r["n_joints"],
                r["reference"],
                r["samples"],
                f"{r['converged_stable']:.1%}",
                f"{r['median_tip_error_over_L']:.2e}",
                f"{r['p95_tip_error_over_L']:.2e}",
                f"{r['max_tip_error_over_L']:.2e}",
                *(f"{r['label_agreement'][s]:.2%}" for s in STRATEGIES),
                f"{r['ms_per_equilibrium']:.3g}",
                "yes"
                if r["median_tip_error_over_L"] <= float(exp["max_median_tip_error"])
                and min(r["label_agreement"].values()) >= float(exp["min_label_agreement"])
                else "**no**",
            ]
            for r in rows
        ],
    )
    lines = [
        "",
        f"**Every shipped scene** at its own N against a continuum or converged reference, "
        f"{p['scene_samples']} random actuations each (the dataset sampler `field`: uniform in the field "
        "ball, other columns uniform in the scene's bounds; default branch rule). Targets: median tip error "
        f"≤ {float(exp['max_median_tip_error']):.0e} L and labels (initial, distal) equal to the reference "
        f"curve's on ≥ {100 * float(exp['min_label_agreement']):.4g} %. Converged references are the same "
        f"PRB at N = {p['converged_n']} (spatial: {int(p['converged_n']) // 2}) with the tip "
        "Richardson-extrapolated.",
        "",
        table,
    ]
    return rows, lines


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
        labels = [reference_label(r["tangents"]) for r in refs]
        ref_s = time.perf_counter() - t0
        refs_data[name] = {
            "levels": [case.level_name(lv) for lv in case.levels],
            "tip": [r["tip"].tolist() for r in refs],
            "labels": labels,
            "reference_seconds": ref_s,
        }
        echo(f"{name}: references in {ref_s:.2f} s; labels {labels}")
        layouts = [str(x) for x in p["layouts"] if x != "grid" or case.interior]
        for layout in layouts:
            fewest = case.scene(max(64, *ns), layout).fewest_joints  # Gauss: two per elastic section
            for n in ns:
                if n < fewest:
                    continue
                row = _measure(case, refs, labels, n, layout, int(p["repeats"]), dtype)
                rows.append(row)
                echo(
                    f"{name:>14} {layout:>7} N={n:<4d} tip err {row['max_tip_error_over_L']:.2e} L, "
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
            f"{lv} (labels initial/distal {lab['initial']}/{lab['distal']})"
            for lv, lab in zip(refs_data[c]["levels"], refs_data[c]["labels"], strict=True)
        )
        for c in p["cases"]
    ]
    far = [r for r in rows if r["converged_stable"] == 1.0 and r["max_tip_error_over_L"] > 0.1]
    far_line = (
        "Converged and stable yet more than 0.1 L from the continuum: "
        + ", ".join(f"{r['case']} {r['layout']} N={r['n_joints']}" for r in far)
        + " — the coarse chain's own equilibrium, not a solver failure (first-order error of the uniform "
        "and grid layouts at small N)."
        if far
        else ""
    )
    scene_rows, scene_lines = _scenes_section(p, echo)
    md = "\n".join(
        [
            "Pseudo-rigid-body chain with N joints against continuum references of `morphnet.references`: "
            "Hencky layout with the elastic sections split at point loads (second order), Gauss layout "
            "(links on Gauss–Legendre nodes: fourth order under point torques; N below two joints per "
            "section skipped), uniform layout (first order) and, where loads act inside the robot, `grid` — "
            "Hencky with the loads on whichever link holds them. Per (case, layout, N) the load levels are "
            f"solved in one batch ({p['dtype']}, default branch rule); errors are the maxima over the "
            "levels; label agreement counts the `initial` and `distal` Morse counts equal to those of the "
            "reference curve (sampled densely and where its curvature jumps); time per equilibrium = median "
            f"of {p['repeats']} batched solves / number of levels (one process, after a warm-up).",
            "",
            *case_lines,
            "",
            table,
            "",
            "Observed order of the tip error between consecutive N (log e_i/e_{i+1} / log N_{i+1}/N_i):",
            "",
            markdown_table(["case", "layout", "orders"], order_rows),
            *(["", far_line] if far_line else []),
            *scene_lines,
        ]
    )
    return SuiteReport(
        name="prb",
        markdown=md,
        figures=[fig],
        data={"params": p, "references": refs_data, "rows": rows, "orders": orders, "scenes": scene_rows},
    )
