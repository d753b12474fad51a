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

from morphnet.bench.prb import EI, M_TIP, L
from morphnet.bench.prb import rod as reference_rod
from morphnet.physics.equilibrium import Equilibrium, Status
from morphnet.physics.hessian import eigvalsh
from morphnet.physics.loads import UniformField
from morphnet.physics.robot import Magnet, Robot
from morphnet.physics.scene import Scene

# ------------------------------------------------------------------------------------------ shared builders
# the reference rod of the PRB suite (L 50 mm, Ø2 mm, E 1 MPa) and its Ø1×2 mm N52 tip magnet
MAG3_SEGMENTS = ((L / 3, 2e-3), (2 * L / 3, 2e-3), (L - 1e-3, 2e-3))
"""(centre, length) of the three 2 mm magnets of the three-magnet robot (the tip one ends at L)."""


def rod(n: int = 20, planar: bool = True, ei: Any = None, **kw: Any) -> Robot:
    """The nominal robot (L 50 mm, Ø2 mm, E 1 MPa) or, with ``ei``, the same length with that EI."""
    if ei is None:
        return reference_rod(n, planar, **kw)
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


def tip_error(eq: Equilibrium, expected: np.ndarray | None) -> float:
    """Largest |tip turning − ``expected``| (rad) over the converged samples; NaN without a reference or
    without a converged sample."""
    conv = eq.converged.numpy()
    if expected is None or not conv.any():
        return float("nan")
    return float(np.abs(tip_turning(eq) - expected)[conv].max())


def scene_sizes(p: Mapping[str, Any], scene_name: str, *keys: str) -> tuple[Any, ...]:
    """Whether the case's scene ``scene_name`` is planar (its name does not end in ``spatial``), then
    ``p[key]`` for each key (``p["spatial_" + key]`` for a spatial scene)."""
    planar = not scene_name.endswith("spatial")
    return (planar, *(p[key if planar else f"spatial_{key}"] for key in keys))


def random_fields(rng: np.random.Generator, n: int, planar: bool) -> np.ndarray:
    """``n`` uniform fields with N(0, 20 mT) components (planar: (B_x, B_z))."""
    return rng.normal(size=(n, 2 if planar else 3)) * 0.02


def random_tip_loads(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``n`` tip-magnet loads: β uniform in (0.1, 5) and φ uniform in (0.05, π − 0.05)."""
    return rng.uniform(0.1, 5.0, n), rng.uniform(0.05, math.pi - 0.05, n)


def tip_magnet_fields(
    scene: Scene, beta: np.ndarray, phi: np.ndarray, planar: bool
) -> tuple[np.ndarray, np.ndarray]:
    """Fields of strength β_eff = m|B|Σ1/k_i at angles φ on the tip-magnet ``scene`` and the PRB tip angles
    they give, θ = β_eff sin(φ − θ) (exact for any stiffness profile and discretisation)."""
    b = beta / (M_TIP * compliance(scene))
    u = np.stack(
        [b * np.sin(phi), b * np.cos(phi)] if planar else [b * np.sin(phi), 0 * b, b * np.cos(phi)], 1
    )
    return u, np.array([tip_angle_reference(x, y) for x, y in zip(beta, phi, strict=True)])


def md_cell(x: Any) -> Any:
    """Escape ``|`` in a Markdown table cell."""
    return x.replace("|", "\\|") if isinstance(x, str) else x


def fmt(x: float) -> str:
    return "–" if not np.isfinite(x) else f"{x:.3g}"


# ------------------------------------------------------------------------------------------------ cases
@dataclass
class CaseResult:
    """What a case reports: its section's title and text, tables, one record per measured row, checks
    ``(what, passed, measured)``, statements for the summary and a plot of one panel."""

    title: str
    text: str
    tables: list[tuple[list[str], list[list[Any]]]] = field(default_factory=list)
    records: list[dict[str, Any]] = field(default_factory=list)
    checks: list[tuple[str, bool, str]] = field(default_factory=list)
    statements: list[str] = field(default_factory=list)
    plot: Callable[[Any], None] | None = None

    def table(self, before: Sequence[str], after: Sequence[str] = ()) -> list[list[Any]]:
        """A new table with the :data:`STD_HEADER` columns between ``before`` and ``after``; its rows, to
        be filled."""
        rows: list[list[Any]] = []
        self.tables.append(([*before, *STD_HEADER, *after], rows))
        return rows

    def record(self, st: Mapping[str, Any], **params: Any) -> dict[str, Any]:
        """Record the statistics ``st`` of a solved batch with the row's parameters."""
        rec = {**params, **st}
        self.records.append(rec)
        return rec

    def by_dtype(self, *dtypes: str) -> list[list[dict[str, Any]]]:
        """The records of each dtype."""
        return [[r for r in self.records if r.get("dtype") == dt] for dt in dtypes]

    def check(self, what: str, passed: bool, measured: str) -> None:
        self.checks.append((what, passed, measured))

    def rate_check(self, recs: Sequence[Mapping[str, Any]], minimum: float, what: str) -> None:
        """Every record in ``recs`` converged at least at the rate ``minimum``."""
        worst = min((r["converged"] for r in recs), default=1.0)
        self.check(
            f"{what}: converged ≥ {100 * minimum:.4g} %",
            worst >= minimum - 1e-12,
            f"lowest {100 * worst:.4g} %",
        )

    def error_check(self, errors: Sequence[float], limit: float, what: str) -> None:
        """Every finite error is at most ``limit``."""
        worst = max([x for x in errors if np.isfinite(x)], default=0.0)
        self.check(f"{what} ≤ {limit:.3g}", worst <= limit, f"largest {worst:.3g}")

    def dtype_checks(self, expect: Mapping[str, Any], what: str) -> list[list[dict[str, Any]]]:
        """The documented minimums per dtype that ``expect`` holds, rates first: converged ≥
        ``min_converged_<dtype>``, then ``error`` ≤ ``max_error_<dtype>``; the float64 and float32 records."""
        groups = dict(zip(DTYPES, self.by_dtype(*DTYPES), strict=True))
        for dt, recs in groups.items():
            if f"min_converged_{dt}" in expect:
                self.rate_check(recs, float(expect[f"min_converged_{dt}"]), dt)
        for dt, recs in groups.items():
            if f"max_error_{dt}" in expect:
                self.error_check([r["error"] for r in recs], float(expect[f"max_error_{dt}"]), f"{dt} {what}")
        return list(groups.values())
