"""Shared pieces of the stability suite: robot and scene builders, output-contract checks, solution
statistics, table cells and the per-case result record (the builders are shared with
``tests/test_robustness.py``)."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from scipy import optimize

from morphnet.physics.equilibrium import Equilibrium, Status
from morphnet.physics.hessian import eigvalsh
from morphnet.physics.loads import UniformField
from morphnet.physics.robot import Magnet, Robot
from morphnet.physics.scene import Scene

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
    (0, φ) (docs/physics.md §7.1; :func:`morphnet.references.tip_magnet_continuation_angle` without the ramp);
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


def std_cells(dtype: str, st: Mapping[str, Any]) -> list[Any]:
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


def solve_case(scene: Scene, u: np.ndarray, dtype: str, **kw: Any) -> tuple[Equilibrium, dict[str, Any]]:
    ut = torch.as_tensor(np.asarray(u, dtype=float))
    t0 = time.perf_counter()
    eq = scene.solve(ut, dtype=DTYPES[dtype], **kw)
    seconds = time.perf_counter() - t0
    return eq, solution_stats(scene, eq, seconds)


def tip_turning(eq: Equilibrium) -> np.ndarray:
    """Total turning about +y (planar: Σθ, unwrapped; spatial: Σ θ_y, valid for in-plane loads)."""
    th = eq.theta.double()
    return (th[..., 0] if th.shape[-1] == 1 else th[..., 1]).sum(-1).numpy()


def md_cell(x: Any) -> Any:
    """Escape ``|`` in a Markdown table cell."""
    return x.replace("|", "\\|") if isinstance(x, str) else x


def fmt(x: float) -> str:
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


def record(res: CaseResult, st: Mapping[str, Any], **params: Any) -> dict[str, Any]:
    rec = {**params, **st}
    res.records.append(rec)
    return rec


def rate_check(res: CaseResult, recs: Sequence[Mapping[str, Any]], minimum: float, what: str) -> None:
    worst = min((r["converged"] for r in recs), default=1.0)
    res.checks.append(
        (
            f"{what}: converged ≥ {100 * minimum:.4g} %",
            worst >= minimum - 1e-12,
            f"lowest {100 * worst:.4g} %",
        )
    )


def error_check(res: CaseResult, errors: Sequence[float], limit: float, what: str) -> None:
    e = [x for x in errors if np.isfinite(x)]
    worst = max(e, default=0.0)
    res.checks.append((f"{what} ≤ {limit:.3g}", worst <= limit, f"largest {worst:.3g}"))
