"""Batched ``Scene.solve`` (torch) against per-sample ``scipy.optimize`` baselines (a direct solve and the
same continuation) on the same scenes; float32 against float64; continuation against direct branch
agreement.

Scenes: every shipped scene (``conf/bench/solver.yaml``). Actuations come from the dataset sampler
``field``: uniform fields uniformly in the ball ``|B| ≤ scene.field_max``, other columns (tensions, EPM
poses) uniform in the scene's bounds, seeded per scene
(``numpy.random.default_rng([seed, scene_index])``); the scipy subset is the first ``scipy_n`` of the
torch batch.

Baselines (per sample, sequential): ``scipy.optimize.minimize(method="trust-exact")`` on the SAME
non-dimensional analytic energy, gradient and Hessian the batched solver uses (:meth:`Scene.evaluate`
called on a batch of one, numpy ↔ torch). ``fun`` evaluates the energy only (order 0, as at a trial
point); ``jac``/``hess`` evaluate order 2 once per point and share the result. Two baselines, timed in
the same run:

* **direct** (the headline baseline: what a user writes first): one minimisation per sample from the rest
  state at the full actuation, ``gtol = 1e-8`` (``‖∇U‖₂`` in EI/L, :data:`SCIPY_DIRECT_GTOL`). It may
  land on another stable branch than the default rule; the share on the same branch is reported.
* **continuation**: to follow the same branch rule as ``Scene.solve(method="continuation")`` this
  baseline uses the same quasi-static ramp from the rest state: fixed loads first (if any), then the
  actuation, with ``n_steps = clamp(ceil(intensity / step_load), 1, steps)`` increments
  (``SolverOptions`` defaults, ``Scene.intensity``); for each ``λ = k / n_steps`` it minimises at
  ``ramp(u, λ)`` starting from the previous solution. Intermediate increments stop at
  ``gtol_step = step_tol · min K`` and the final one at ``gtol = tol · min K`` (``‖∇U‖₂`` in units of
  ``EI/L``; ``K`` = non-dimensional joint stiffness, ``tol``/``step_tol`` the torch solver's
  tolerances), so that both stop at a comparable Newton correction. Unlike the torch solver it does not
  halve failed ramp increments (trust-exact handles indefinite Hessians itself).

The achieved accuracy is reported (max ``|H⁻¹∇U|`` at the returned states and max
``|θ_scipy − θ_torch|`` over samples on the same branch). Both baselines are judged alike: a sample counts as
converged+stable when it is stationary — scipy reports success, or it stopped with "A bad
approximation caused failure to predict improvement" with a Newton correction ``max|H⁻¹∇U| ≤ 1e-8`` rad
(trust-exact compares energies, so it cannot resolve decrements below the energy's round-off ``≈ ε|U|``
and often stalls at ``‖∇U‖ ≈ 1e-8`` just short of ``gtol``; a stricter gtol does not change its
iterations) — and ``λ_min(K^-1/2 H K^-1/2) > stability_tol`` (the torch solver's criterion); scipy's own
success rate is reported too. scipy iterations (``nit``, all increments) and function/gradient/Hessian
evaluations are counted, and the share of its time spent inside ``Scene.evaluate``.

Measured (median over ``repeats`` runs, interleaved torch-f64, scipy direct, scipy continuation,
torch-f32, torch-direct, … in one process): equilibria per second, throughput ratios torch/scipy direct
(the headline) and torch/scipy continuation (both one process; the per-sample baseline
would parallelise trivially over cores, torch uses the process's intra-op threads), converged+stable
rates, branch agreement (``max_i |θ_scipy − θ_torch| < 1e-6``), float32 vs float64 (rate,
converged+stable rate, tip-position difference in units of L over samples where both converged),
``method="direct"`` vs continuation (rate, converged+stable rate, share of both-converged samples on the
same branch) and, optionally, peak memory: ``resource.getrusage(...).ru_maxrss`` of the whole process
after each scene, and a fresh subprocess that solves one batch of the scene in float64 (``VmRSS`` before
→ ``VmHWM`` after, from ``/proc/self/status``: an exec'd child inherits the parent's ``ru_maxrss``).

On two cores shared with other jobs two intra-op threads made the solver 3-15x slower than one (the
OpenMP barriers of its many small batched ops wait for a descheduled thread): use one thread there.
"""

from __future__ import annotations

import json
import math
import platform
import statistics
import subprocess
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import scipy
import torch
from scipy.optimize import minimize

from morphnet.bench import report
from morphnet.bench.report import (
    Echo,
    SuiteReport,
    git_revision,
    markdown_table,
    maxrss_mib,
    python_json,
    rss_mib,
    save_figure,
    style_axes,
    suite_report,
)
from morphnet.physics import fused, fused_spatial
from morphnet.physics.equilibrium import Equilibrium, SolverOptions
from morphnet.physics.scene import Scene

__all__ = [
    "SCENES",
    "ScipyResult",
    "SolverBenchConfig",
    "bench_scene",
    "markdown",
    "memory_probe_child",
    "newton_correction",
    "plot_throughput",
    "random_fields",
    "run",
    "scipy_solve",
]

SCENES = ("mag3_planar", "mag3_spatial")
DEFAULT_N_SCIPY = {"mag3_planar": 200, "mag3_spatial": 100}
BRANCH_TOL = 1e-6  # rad: same branch when max |θ_a − θ_b| is below this
SCIPY_ACCEPT = 1e-8  # rad: largest Newton correction of a scipy stop at the energy round-off floor
SCIPY_DIRECT_GTOL = 1e-8  # ‖∇U‖₂ in EI/L: stopping tolerance of the direct scipy baseline


@dataclass
class SolverBenchConfig:
    """Sizes of the solver benchmark (``conf/bench/solver.yaml``).

    ``n`` and ``scipy_n`` are an int for every scene or a mapping scene → int (``scipy_n`` default:
    :data:`DEFAULT_N_SCIPY`, else 100).
    """

    scenes: list[str] = field(default_factory=lambda: list(SCENES))
    n: int | dict[str, int] = 10_000
    scipy_n: int | dict[str, int] | None = None
    repeats: int = 3
    seed: int = 0
    chunk_size: int | None = None
    scipy_maxiter: int = 200
    direct: bool = True
    mem_probe: bool = True
    sweep_n_joints: list[int] = field(default_factory=lambda: [20, 40, 80, 160])
    sweep_n: int | dict[str, int] = 512

    def __post_init__(self) -> None:
        self.scenes = [str(s) for s in self.scenes]
        if self.repeats < 1:
            raise ValueError(f"repeats must be >= 1, got {self.repeats}")
        for name in self.scenes:
            if self.n_for(name) < 1 or self.scipy_n_for(name) < 1:
                raise ValueError(f"n and scipy_n must be >= 1 (scene {name!r})")

    @staticmethod
    def _pick(value: Any, name: str, default: int) -> int:
        if value is None:
            return default
        if isinstance(value, Mapping):
            return int(value.get(name, default))
        return int(value)

    def n_for(self, name: str) -> int:
        return self._pick(self.n, name, 10_000)

    def scipy_n_for(self, name: str) -> int:
        return min(self._pick(self.scipy_n, name, DEFAULT_N_SCIPY.get(name, 100)), self.n_for(name))

    def sweep_n_for(self, name: str) -> int:
        return self._pick(self.sweep_n, name, 512)


def fused_covers(scene: Scene) -> bool:
    """Whether a fused kernel (:mod:`~morphnet.physics.fused` planar, :mod:`~morphnet.physics.fused_spatial`
    spatial) covers ``scene`` and numba is importable."""
    return (fused if scene.planar else fused_spatial).supports(scene) is None and fused.available()


# ---------------------------------------------------------------------------------------------- inputs
def random_fields(scene: Scene, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` random actuations ``(n, actuation_dim)``: uniform fields uniformly distributed in the ball
    ``|B| ≤ field_max`` (direction uniform on the circle/sphere), the other columns (tensions, EPM poses)
    uniform in the scene's bounds — the dataset sampler ``field``."""
    from morphnet.datagen.config import FieldSampler
    from morphnet.datagen.sampling import make_sampler

    return make_sampler(FieldSampler(), scene, int(rng.integers(2**31))).sample(0, n)


def chunk_size_used(scene: Scene, requested: int | None) -> int | None:
    if requested is not None:
        return requested
    from morphnet.physics.equilibrium import auto_chunk

    return int(auto_chunk(scene))


# ---------------------------------------------------------------------------------------------- scipy
class _Problem:
    """Energy/gradient/Hessian of one sample at a fixed internal actuation, numpy in and out."""

    def __init__(self, scene: Scene, u_int: torch.Tensor) -> None:
        self.scene = scene
        self.u_int = u_int  # (1, n_internal) float64
        self.shape = (1, scene.n_joints, scene.dof)
        self._key: bytes | None = None
        self._g: np.ndarray | None = None
        self._h: np.ndarray | None = None
        self.eval_time = 0.0
        self.nfev = self.njev = self.nhev = 0

    def _theta(self, x: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(x, dtype=np.float64)).reshape(self.shape)

    def fun(self, x: np.ndarray) -> float:
        self.nfev += 1
        t = time.perf_counter()
        e = float(self.scene.evaluate(self._theta(x), self.u_int, 0)[0][0])
        self.eval_time += time.perf_counter() - t
        return e

    def _order2(self, x: np.ndarray) -> None:
        key = x.tobytes()
        if key != self._key:
            t = time.perf_counter()
            _, g, h = self.scene.evaluate(self._theta(x), self.u_int, 2)
            assert g is not None and h is not None
            self._g = g[0].numpy()
            self._h = h.dense()[0].numpy()
            self._key = key
            self.eval_time += time.perf_counter() - t

    def jac(self, x: np.ndarray) -> np.ndarray:
        self.njev += 1
        self._order2(x)
        assert self._g is not None
        return self._g

    def hess(self, x: np.ndarray) -> np.ndarray:
        self.nhev += 1
        self._order2(x)
        assert self._h is not None
        return self._h


def ramp_plan(scene: Scene, u: torch.Tensor, opts: SolverOptions) -> list[tuple[str, np.ndarray]]:
    """Stages of the continuation and the number of increments per sample, as ``Scene.solve`` plans them."""
    stages = (["fixed"] if scene.has_fixed_loads else []) + ["actuation"]
    out = []
    for stage in stages:
        level = scene.intensity(u, fixed=stage == "fixed")
        n_steps = torch.clamp(torch.ceil(level / opts.step_load), 1, opts.steps).long()
        out.append((stage, n_steps.numpy()))
    return out


@dataclass
class ScipyResult:
    theta: np.ndarray  # (n, N*d)
    success: np.ndarray  # (n,) bool: final minimise reported success
    stable: np.ndarray  # (n,) bool
    nit: np.ndarray  # (n,) iterations over all increments
    increments: np.ndarray  # (n,)
    nfev: int = 0
    njev: int = 0
    nhev: int = 0
    eval_time: float = 0.0
    messages: dict[str, int] = field(default_factory=dict)


def scipy_gtols(scene: Scene, opts: SolverOptions, continuation: bool = True) -> tuple[float, float]:
    """``(final, intermediate)`` gtol (‖∇U‖₂ in EI/L) of the continuation or the direct baseline."""
    assert opts.tol is not None
    k_min = float(scene.tensors(torch.float64, "cpu").stiffness.min())
    if not continuation:
        return SCIPY_DIRECT_GTOL, SCIPY_DIRECT_GTOL
    return opts.tol * k_min, opts.step_tol * k_min


def scipy_solve(
    scene: Scene, u_np: np.ndarray, opts: SolverOptions, maxiter: int, continuation: bool = True
) -> ScipyResult:
    """Per-sample trust-exact with the torch solver's continuation ramp, or (``continuation=False``) one
    minimisation from the rest state at the full actuation (see the module docstring)."""
    c = scene.tensors(torch.float64, "cpu")
    inv_sk = 1.0 / np.sqrt(c.stiffness.numpy())
    gtol_final, gtol_step = scipy_gtols(scene, opts, continuation)
    u = scene.check_actuation(u_np)
    plan = ramp_plan(scene, u, opts) if continuation else []
    n = u.shape[0]
    dim = scene.n_joints * scene.dof
    res = ScipyResult(
        theta=np.zeros((n, dim)),
        success=np.zeros(n, dtype=bool),
        stable=np.zeros(n, dtype=bool),
        nit=np.zeros(n, dtype=np.int64),
        increments=np.zeros(n, dtype=np.int64),
    )
    rest = c.rest.numpy()
    for i in range(n):
        ui = u[i : i + 1]
        x = rest.copy()
        schedule = [] if continuation else [(scene.internal_actuation(ui, lam=1.0, fixed=1.0), True)]
        for stage, n_steps in plan:
            m = int(n_steps[i])
            for j in range(1, m + 1):
                lam = j / m
                final = stage == "actuation" and j == m
                if stage == "fixed":
                    u_int = scene.internal_actuation(ui, lam=0.0, fixed=lam)
                else:
                    u_int = scene.internal_actuation(ui, lam=lam, fixed=1.0)
                schedule.append((u_int, final))
        ok = False
        for u_int, final in schedule:
            prob = _Problem(scene, u_int)
            r = minimize(
                prob.fun,
                x,
                jac=prob.jac,
                hess=prob.hess,
                method="trust-exact",
                options={"gtol": gtol_final if final else gtol_step, "maxiter": maxiter},
            )
            x = r.x
            res.nit[i] += int(r.nit)
            res.increments[i] += 1
            res.nfev += prob.nfev
            res.njev += prob.njev
            res.nhev += prob.nhev
            res.eval_time += prob.eval_time
            if final:
                ok = bool(r.success)
                msg = str(r.message)
                res.messages[msg] = res.messages.get(msg, 0) + 1
                # stability verdict with the torch solver's criterion (same work as its final eigvalsh)
                t = time.perf_counter()
                h = prob.hess(x) if prob._key == x.tobytes() else None
                if h is None:
                    th = torch.from_numpy(x).reshape(1, scene.n_joints, scene.dof)
                    _, _, hop = scene.evaluate(th, u_int, 2)
                    assert hop is not None
                    h = hop.dense()[0].numpy()
                res.eval_time += time.perf_counter() - t
                lam_min = np.linalg.eigvalsh(h * inv_sk[:, None] * inv_sk[None, :])[0]
                res.stable[i] = bool(np.isfinite(lam_min) and lam_min > opts.stability_tol)
        res.theta[i] = x
        res.success[i] = ok
    return res


# ------------------------------------------------------------------------------------ scipy on a numpy energy
def numpy_planar_energy(
    scene: Scene, u_int: np.ndarray
) -> tuple[Callable[[np.ndarray], float], Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]]:
    """Energy and (gradient, Hessian) of one planar sample with dead loads (uniform field, tip force,
    gravity) at internal actuation ``u_int``, in numpy: what a user writes for a per-sample solver. The
    chain's arrays come from the scene (:func:`morphnet.physics.fused` reads them once)."""
    ll, k, rest, pl, po, vl, vb, fc, hc = fused._model(scene).geo[:9]
    f = fc @ u_int  # (n_p, 2) constant element forces
    h = hc @ u_int
    n = k.size

    def kinematics(x: np.ndarray) -> tuple[np.ndarray, ...]:
        phi = np.concatenate(([0.0], np.cumsum(x)))
        c, s = np.cos(phi), np.sin(phi)
        px = np.concatenate(([0.0], np.cumsum(s * ll)))
        pz = np.concatenate(([0.0], np.cumsum(c * ll)))
        y = np.stack(
            (px[pl] + po[:, 0] * c[pl] + po[:, 1] * s[pl], pz[pl] + po[:, 1] * c[pl] - po[:, 0] * s[pl]), -1
        )
        m = np.stack((vb[:, 0] * c[vl] + vb[:, 1] * s[vl], vb[:, 1] * c[vl] - vb[:, 0] * s[vl]), -1)
        return px, pz, y, m

    def energy(x: np.ndarray) -> float:
        _, _, y, m = kinematics(x)
        return float(0.5 * (k * (x - rest) ** 2).sum() + (f * y).sum() + (h * m).sum())

    def derivatives(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        px, pz, y, m = kinematics(x)

        def per_link(idx: np.ndarray, w: np.ndarray) -> np.ndarray:
            return np.bincount(idx, w, n + 1).astype(float)

        moment = per_link(pl, y[:, 1] * f[:, 0] - y[:, 0] * f[:, 1])
        moment += per_link(vl, m[:, 1] * h[:, 0] - m[:, 0] * h[:, 1])
        fx, fz = per_link(pl, f[:, 0]), per_link(pl, f[:, 1])
        dot = per_link(pl, (y * f).sum(-1)) + per_link(vl, (m * h).sum(-1))
        d0, d1, d2, d3 = (np.cumsum(a[::-1])[::-1][1:] for a in (moment, fx, fz, dot))
        qx, qz = px[1:-1], pz[1:-1]
        grad = k * (x - rest) + d0 - (qz * d1 - qx * d2)
        s = -(d3 - (qx * d1 + qz * d2))
        idx = np.arange(n)
        return grad, s[np.maximum(idx[:, None], idx[None, :])] + np.diag(k)

    return energy, derivatives


def scipy_numpy_solve(scene: Scene, u_np: np.ndarray, stability_tol: float = 1e-9) -> dict[str, np.ndarray]:
    """Per-sample ``trust-exact`` from the rest state at the full actuation (gtol
    :data:`SCIPY_DIRECT_GTOL`) on :func:`numpy_planar_energy`; converged+stable as for the other scipy
    baselines (success, or a stop at the round-off floor with a Newton correction ≤ :data:`SCIPY_ACCEPT`,
    and ``λ_min(K^-1/2 H K^-1/2)`` above ``stability_tol``)."""
    u_int = scene.internal_actuation(scene.check_actuation(u_np)).numpy()
    geo = fused._model(scene).geo
    rest, inv_sk = geo[2], 1.0 / np.sqrt(geo[1])
    n = u_int.shape[0]
    theta, ok, nit = np.zeros((n, rest.size)), np.zeros(n, dtype=bool), np.zeros(n, dtype=np.int64)
    for i in range(n):
        energy, derivatives = numpy_planar_energy(scene, u_int[i])
        cache: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}

        def both(
            x: np.ndarray, cache: dict[bytes, tuple[np.ndarray, np.ndarray]] = cache, d: Any = derivatives
        ) -> Any:
            key = x.tobytes()
            if key not in cache:
                cache.clear()
                cache[key] = d(x)
            return cache[key]

        r = minimize(
            energy,
            rest.copy(),
            jac=lambda x, both=both: both(x)[0],
            hess=lambda x, both=both: both(x)[1],
            method="trust-exact",
            options={"gtol": SCIPY_DIRECT_GTOL, "maxiter": 200},
        )
        g, hess = derivatives(r.x)
        correction = np.abs(np.linalg.solve(hess, g)).max()
        lam = np.linalg.eigvalsh(hess * inv_sk[:, None] * inv_sk[None, :])[0]
        theta[i], nit[i] = r.x, r.nit
        ok[i] = (bool(r.success) or correction <= SCIPY_ACCEPT) and lam > stability_tol
    return {"theta": theta, "converged_stable": ok, "nit": nit}


def fused_report(
    scene: Scene,
    u: np.ndarray,
    eq64: Equilibrium,
    eqf: Equilibrium,
    times: list[float],
    med64: float,
    first_call: float,
    cfg: SolverBenchConfig,
) -> dict[str, Any]:
    """The fused kernel against today's torch path in the same run: rate, speed-up, agreement, latency."""
    n = len(u)
    med = statistics.median(times)
    dth = (eqf.theta - eq64.theta).reshape(n, -1).abs().amax(-1)
    lat: dict[str, float] = {}
    for backend, count in (("fused", 50), ("torch", 5)):
        ts = []
        for i in range(min(count, n)):
            ts.append(timed_solve(scene, u[i : i + 1], backend=backend)[1])
        lat[backend] = 1e3 * statistics.median(ts)
    return {
        "times_s": times,
        "median_s": med,
        "eq_per_s": n / med,
        "speedup_over_torch": med64 / med,
        "max_abs_dtheta_vs_torch": float(dth.max()),
        "same_status_rate": float((eqf.status == eq64.status).double().mean()),
        "same_iterations_rate": float((eqf.iterations == eq64.iterations).double().mean()),
        "converged_stable_rate": float((eqf.converged & eqf.stable).double().mean()),
        "mean_iterations": float(eqf.iterations.double().mean()),
        "us_per_sample_iteration": 1e6 * med / float(eqf.iterations.sum()),
        "first_call_s": first_call,
        "latency_ms": lat["fused"],
        "torch_latency_ms": lat["torch"],
        "latency_ratio": lat["torch"] / lat["fused"],
    }


# ---------------------------------------------------------------------------------------------- metrics
def newton_correction(scene: Scene, theta: np.ndarray | torch.Tensor, u: np.ndarray) -> np.ndarray:
    """``max_i |(H⁻¹ ∇U)_i|`` (rad) at the given states, float64, batched (NaN where H is singular)."""
    th = torch.as_tensor(np.asarray(theta), dtype=torch.float64).reshape(-1, scene.n_joints, scene.dof)
    u_int = scene.internal_actuation(scene.check_actuation(u))
    _, g, h = scene.evaluate(th, u_int, 2)
    assert g is not None and h is not None
    step = torch.linalg.solve(h.dense(), g[..., None])[..., 0]
    return step.abs().amax(-1).numpy()


def scipy_report(
    scene: Scene, sp: ScipyResult, u: np.ndarray, times: list[float], opts: SolverOptions, continuation: bool
) -> tuple[dict[str, Any], np.ndarray, np.ndarray]:
    """The JSON row of one scipy baseline, its converged+stable mask ``(n,)`` and the Newton correction
    at its states ``(n,)`` (acceptance rule in the module docstring)."""
    nc = newton_correction(scene, sp.theta, u)
    roundoff = ~sp.success & (nc <= SCIPY_ACCEPT)
    ok = (sp.success | roundoff) & sp.stable
    gtol_final, gtol_step = scipy_gtols(scene, opts, continuation)
    median = statistics.median(times)
    row = {
        "method": "trust-exact",
        "start": "continuation ramp from rest" if continuation else "rest state, full actuation",
        "gtol_final": gtol_final,
        "gtol_step": gtol_step,
        "times_s": times,
        "median_s": median,
        "eq_per_s": len(u) / median,
        "converged_stable_rate": float(ok.mean()),
        "success_rate": float(sp.success.mean()),
        "accepted_at_roundoff_floor": int(roundoff.sum()),
        "not_ok_indices": np.nonzero(~ok)[0].tolist(),
        "not_ok_newton_correction": nc[~ok].tolist(),
        "not_ok_stable": sp.stable[~ok].tolist(),
        "accept_newton_correction_rad": SCIPY_ACCEPT,
        "stable_rate": float(sp.stable.mean()),
        "median_nit": float(np.median(sp.nit)),
        "mean_nit": float(sp.nit.mean()),
        "max_nit": int(sp.nit.max()),
        "mean_increments": float(sp.increments.mean()),
        "nfev": sp.nfev,
        "njev": sp.njev,
        "nhev": sp.nhev,
        "evaluate_time_share": sp.eval_time / max(times[-1], 1e-12),
        "messages": sp.messages,
    }
    return row, ok, nc


def branch_report(
    scene: Scene, u: np.ndarray, theta_a: np.ndarray, ok_a: np.ndarray, theta_b: np.ndarray, ok_b: np.ndarray
) -> dict[str, Any]:
    """Whether two solvers found the same equilibria ``theta (n, N·d)`` of ``u``: among the samples both
    report converged and stable, the share with ``max|Δθ| <`` :data:`BRANCH_TOL`, and the others with
    their energy difference ``U_a − U_b`` (EI/L)."""
    diff = np.abs(theta_a - theta_b).max(-1)
    both = ok_a & ok_b
    same = both & (diff < BRANCH_TOL)
    differ = np.nonzero(both & ~same)[0]
    shape = (len(u), scene.n_joints, scene.dof)
    u_int = scene.internal_actuation(scene.check_actuation(u))
    e_a = scene.evaluate(torch.from_numpy(theta_a).reshape(shape), u_int, 0)[0]
    e_b = scene.evaluate(torch.from_numpy(theta_b).reshape(shape), u_int, 0)[0]
    return {
        "both_converged": int(both.sum()),
        "branch_agreement_rate": float(same.sum() / max(both.sum(), 1)),
        "max_abs_dtheta_same_branch": float(diff[same].max()) if same.any() else float("nan"),
        "median_abs_dtheta_same_branch": float(np.median(diff[same])) if same.any() else float("nan"),
        "different_branch_indices": differ.tolist(),
        "different_branch_max_abs_dtheta": diff[differ].tolist(),
        "different_branch_energy_scipy_minus_torch": (e_a - e_b)[differ].tolist(),
    }


def nanmax(x: np.ndarray) -> float:
    return float(np.nanmax(x)) if x.size else float("nan")


def tip(eq: Equilibrium, scene: Scene) -> np.ndarray:
    """Tip positions in units of L ``(B, 3)`` (float64)."""
    return (eq.positions[:, -1].double() / scene.length).numpy()


def timed_solve(scene: Scene, u: np.ndarray, **kw: Any) -> tuple[Equilibrium, float]:
    t = time.perf_counter()
    eq = scene.solve(u, **kw)
    return eq, time.perf_counter() - t


def pct(x: float) -> str:
    return f"{100 * x:.2f} %" if math.isfinite(x) else "n/a"


def sci(x: float) -> str:
    return f"{x:.1e}" if x is not None and math.isfinite(x) else "n/a"


# ---------------------------------------------------------------------------------------------- memory probe
def memory_probe_child(
    name: str, n: int, seed: int, index: int, threads: int, chunk_size: int | None
) -> None:
    """Child-process entry: solve one batch and print the peak RSS as JSON."""
    torch.set_num_threads(threads)
    scene = Scene.from_config(name)
    u = random_fields(scene, n, np.random.default_rng([seed, index]))
    before = rss_mib()[0]
    scene.solve(u, chunk_size=chunk_size)
    print(json.dumps({"before_mib": before, "peak_mib": rss_mib()[1]}))


def run_memory_probe(name: str, index: int, cfg: SolverBenchConfig, echo: Echo) -> dict[str, float] | None:
    """Peak RSS of one float64 batch of ``name`` solved in a fresh interpreter (``None`` if it failed)."""
    call = (
        f"from morphnet.bench.solver import memory_probe_child; memory_probe_child({name!r}, "
        f"{cfg.n_for(name)}, {cfg.seed}, {index}, {torch.get_num_threads()}, {cfg.chunk_size!r})"
    )
    try:
        return python_json(call, timeout=1200)[0]
    except (subprocess.SubprocessError, ValueError, IndexError) as exc:
        echo(f"memory probe for {name} failed: {exc}")
        return None


# ---------------------------------------------------------------------------------------------- benchmark
def bench_scene(name: str, index: int, cfg: SolverBenchConfig, echo: Echo = print) -> dict[str, Any]:
    """Every measurement of one scene (see the module docstring); a JSON-serialisable mapping."""
    scene = Scene.from_config(name)
    n = cfg.n_for(name)
    rng = np.random.default_rng([cfg.seed, index])
    u = random_fields(scene, n, rng)
    n_sp = cfg.scipy_n_for(name)
    u_sp = u[:n_sp]
    opts = SolverOptions(chunk_size=cfg.chunk_size, backend="torch")
    kw: dict[str, Any] = {"chunk_size": cfg.chunk_size, "backend": "torch"}
    has_fused = fused_covers(scene)
    t_first = time.perf_counter()
    if has_fused:  # loads the compiled kernels from numba's cache (compiles them on a fresh install)
        scene.solve(u[:1], backend="fused")
    first_call = time.perf_counter() - t_first

    # warm-up (first-call overheads: scene tensor cache, allocator, lazy imports)
    scene.solve(u[: min(64, n)], **kw)
    scene.solve(u[: min(64, n)], dtype=torch.float32, **kw)
    if cfg.direct:
        scene.solve(u[: min(64, n)], method="direct", **kw)
    scipy_solve(scene, u[:1], opts, cfg.scipy_maxiter)
    scipy_solve(scene, u[:1], opts, cfg.scipy_maxiter, continuation=False)

    t64: list[float] = []
    t32: list[float] = []
    tsp: list[float] = []
    tspd: list[float] = []
    tdir: list[float] = []
    tfu: list[float] = []
    tnp: list[float] = []
    eq64 = eq32 = eqd = eqf = None
    sp = spd = snp = None
    dead_only = (
        has_fused
        and scene.planar
        and not fused._model(scene).dense
        and fused._model(scene).geo[11].shape[0] == 0
    )
    n_np = cfg.scipy_n_for(name) if dead_only else 0
    for r in range(cfg.repeats):
        eq64, dt = timed_solve(scene, u, **kw)
        t64.append(dt)
        if has_fused:
            eqf, dt = timed_solve(scene, u, backend="fused")
            tfu.append(dt)
        if n_np:
            t = time.perf_counter()
            snp = scipy_numpy_solve(scene, u[:n_np])
            tnp.append(time.perf_counter() - t)
        t = time.perf_counter()
        spd = scipy_solve(scene, u_sp, opts, cfg.scipy_maxiter, continuation=False)
        tspd.append(time.perf_counter() - t)
        t = time.perf_counter()
        sp = scipy_solve(scene, u_sp, opts, cfg.scipy_maxiter)
        tsp.append(time.perf_counter() - t)
        eq32, dt = timed_solve(scene, u, dtype=torch.float32, **kw)
        t32.append(dt)
        if cfg.direct:
            eqd, dt = timed_solve(scene, u, method="direct", **kw)
            tdir.append(dt)
        echo(
            f"{name} repeat {r + 1}/{cfg.repeats}: torch f64 {t64[-1]:.2f} s ({n}), "
            + (f"fused {tfu[-1]:.3f} s, " if tfu else "")
            + (f"scipy numpy {tnp[-1]:.2f} s ({n_np}), " if tnp else "")
            + f"scipy direct {tspd[-1]:.2f} s and continuation {tsp[-1]:.2f} s ({n_sp}), "
            f"torch f32 {t32[-1]:.2f} s" + (f", direct {tdir[-1]:.2f} s" if tdir else "")
        )
    assert eq64 is not None and eq32 is not None and sp is not None and spd is not None
    rss_process = maxrss_mib()

    # torch f64
    ok64 = (eq64.converged & eq64.stable).numpy()
    th_t = eq64.theta[:n_sp].reshape(n_sp, -1).numpy()
    nc_t = newton_correction(scene, eq64.theta[:n_sp], u_sp)
    # the scipy baselines vs torch on the subset
    scipy_cont, ok_sp, nc_sp = scipy_report(scene, sp, u_sp, tsp, opts, continuation=True)
    scipy_direct, ok_spd, nc_spd = scipy_report(scene, spd, u_sp, tspd, opts, continuation=False)
    branches = branch_report(scene, u_sp, sp.theta, ok_sp, th_t, ok64[:n_sp])
    branches_direct = branch_report(scene, u_sp, spd.theta, ok_spd, th_t, ok64[:n_sp])
    # float32 vs float64
    ok32 = (eq32.converged & eq32.stable).numpy()
    both32 = ok32 & ok64
    tip_d = np.linalg.norm(tip(eq32, scene) - tip(eq64, scene), axis=-1)
    tip_both = tip_d[both32]
    th32_d = (eq32.theta.double() - eq64.theta).reshape(n, -1).abs().amax(-1).numpy()

    mem = run_memory_probe(name, index, cfg, echo) if cfg.mem_probe else None
    assert opts.tol is not None

    med64, med32 = statistics.median(t64), statistics.median(t32)
    rate64, rate32 = n / med64, n / med32
    out: dict[str, Any] = {
        "scene": name,
        "n_joints": scene.n_joints,
        "dof": scene.dof,
        "field_max_T": scene.field_max,
        "n": n,
        "n_scipy": n_sp,
        "repeats": cfg.repeats,
        "threads": torch.get_num_threads(),
        "chunk_size": chunk_size_used(scene, cfg.chunk_size),
        "torch_f64": {
            "times_s": t64,
            "median_s": med64,
            "eq_per_s": rate64,
            "converged_stable_rate": float(ok64.mean()),
            "summary": eq64.summary(),
            "median_iterations": float(eq64.iterations.double().median()),
            "max_iterations": int(eq64.iterations.max()),
            "not_ok_indices": np.nonzero(~ok64)[0][:50].tolist(),
        },
        "scipy_direct": scipy_direct,
        "scipy": scipy_cont,
        "comparison_direct": {
            "throughput_ratio_torch_over_scipy_direct": rate64 / scipy_direct["eq_per_s"],
            **branches_direct,
            "max_newton_correction_scipy": nanmax(nc_spd[ok_spd]),
        },
        "comparison": {
            "throughput_ratio_torch_over_scipy": rate64 / scipy_cont["eq_per_s"],
            **branches,
            "max_newton_correction_scipy": nanmax(nc_sp[ok_sp]),
            "max_newton_correction_torch": nanmax(nc_t[ok64[:n_sp]]),
        },
        "torch_f32": {
            "times_s": t32,
            "median_s": med32,
            "eq_per_s": rate32,
            "converged_stable_rate": float(ok32.mean()),
            "summary": eq32.summary(),
            "speedup_over_f64": med64 / med32,
            "max_tip_diff_over_L": float(tip_both.max()) if tip_both.size else float("nan"),
            "p999_tip_diff_over_L": float(np.quantile(tip_both, 0.999)) if tip_both.size else float("nan"),
            "median_tip_diff_over_L": float(np.median(tip_both)) if tip_both.size else float("nan"),
            "n_tip_diff_above_1e-3": int((tip_both > 1e-3).sum()),
            "max_abs_dtheta": float(th32_d[both32].max()) if both32.any() else float("nan"),
        },
        "memory": {
            "process_maxrss_mib_after_scene": rss_process,
            "probe": mem,
        },
    }
    if eqf is not None:
        out["fused"] = fused_report(scene, u, eq64, eqf, tfu, med64, first_call, cfg)
    if snp is not None:
        rate_np = n_np / statistics.median(tnp)
        same = (
            snp["converged_stable"]
            & ok64[:n_np]
            & (np.abs(snp["theta"] - eq64.theta[:n_np].reshape(n_np, -1).numpy()).max(-1) < BRANCH_TOL)
        )
        out["scipy_numpy"] = {
            "n": n_np,
            "times_s": tnp,
            "eq_per_s": rate_np,
            "converged_stable_rate": float(snp["converged_stable"].mean()),
            "same_branch_as_default_rule": float(same.mean()),
            "median_nit": float(np.median(snp["nit"])),
            "torch_over_scipy_numpy": rate64 / rate_np,
            "fused_over_scipy_numpy": out["fused"]["eq_per_s"] / rate_np if "fused" in out else float("nan"),
        }
    if eqd is not None:
        okd = (eqd.converged & eqd.stable).numpy()
        th_d = eqd.theta[:n_sp].reshape(n_sp, -1).numpy()
        like = branch_report(scene, u_sp, spd.theta, ok_spd, th_d, okd[:n_sp])
        out["comparison_direct"]["torch_direct_over_scipy_direct"] = (
            n / statistics.median(tdir) / scipy_direct["eq_per_s"]
        )
        out["comparison_direct"]["branch_agreement_with_torch_direct"] = like["branch_agreement_rate"]
        bothd = okd & ok64
        dd = (eqd.theta - eq64.theta).reshape(n, -1).abs().amax(-1).numpy()
        samed = bothd & (dd < BRANCH_TOL)
        e64 = eq64.energy.double().numpy()
        ed = eqd.energy.double().numpy()
        other = bothd & ~samed
        meddir = statistics.median(tdir)
        out["torch_direct"] = {
            "times_s": tdir,
            "median_s": meddir,
            "eq_per_s": n / meddir,
            "speedup_over_continuation": med64 / meddir,
            "converged_stable_rate": float(okd.mean()),
            "summary": eqd.summary(),
            "both_converged": int(bothd.sum()),
            "branch_agreement_rate": float(samed.sum() / max(bothd.sum(), 1)),
            "n_other_branch": int(other.sum()),
            "other_branch_lower_energy": int((other & (ed < e64 - 1e-12 * np.abs(e64))).sum()),
            "max_abs_dtheta_same_branch": float(dd[samed].max()) if samed.any() else float("nan"),
            "median_iterations": float(eqd.iterations.double().median()),
        }
    return out


def scaling_sweep(name: str, index: int, cfg: SolverBenchConfig, echo: Echo = print) -> list[dict[str, Any]]:
    """The default rule on ``name`` with ``N`` joints for each ``N`` of ``cfg.sweep_n_joints`` (same
    actuations): equilibria per second, Newton iterations and the time per sample-iteration (median of
    ``repeats`` solves, one process)."""

    base = Scene.from_config(name)
    u = random_fields(base, cfg.sweep_n_for(name), np.random.default_rng([cfg.seed, index, 1]))
    rows = []
    for n_joints in cfg.sweep_n_joints:
        scene = base.with_robot(n_joints=int(n_joints))
        backends = ["torch"] + (["fused"] if fused_covers(scene) else [])
        row: dict[str, Any] = {"scene": name, "n_joints": int(n_joints), "n": len(u)}
        for backend in backends:
            scene.solve(u[: min(32, len(u))], backend=backend)
            times, eq = [], None
            for _ in range(cfg.repeats):
                eq, dt = timed_solve(scene, u, backend=backend)
                times.append(dt)
            assert eq is not None
            med = statistics.median(times)
            iters = float(eq.iterations.double().mean())
            prefix = "" if backend == "torch" else "fused_"
            row[prefix + "eq_per_s"] = len(u) / med
            row[prefix + "mean_iterations"] = iters
            row[prefix + "us_per_sample_iteration"] = 1e6 * med / (len(u) * max(iters, 1e-300))
            row[prefix + "converged_stable_rate"] = float((eq.converged & eq.stable).double().mean())
            echo(
                f"{name} N={n_joints} {backend}: {row[prefix + 'eq_per_s']:.0f} eq/s, "
                f"{iters:.1f} iterations, "
                f"{row[prefix + 'us_per_sample_iteration']:.2f} µs per sample-iteration"
            )
        rows.append(row)
    return rows


def sweep_markdown(rows: Sequence[Mapping[str, Any]], reference: float | None) -> str:
    """Table of :func:`scaling_sweep` rows (rate relative to ``reference`` eq/s at N = 20, when given)."""
    lines = [
        "| scene | N | eq/s | vs mag3_planar | Newton iterations | µs per sample-iteration |"
        " growth from the first N | conv+stable | fused eq/s | fused µs per sample-iteration |"
        " fused growth |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    first = {r["scene"]: r for r in rows if r["n_joints"] == min(x["n_joints"] for x in rows)}
    for r in rows:
        rel = f"{r['eq_per_s'] / reference:.3g}" if reference else "—"
        f0 = first[r["scene"]]
        growth = r["us_per_sample_iteration"] / f0["us_per_sample_iteration"]
        lines.append(
            f"| {r['scene']} | {r['n_joints']} | {r['eq_per_s']:.0f} | {rel} | {r['mean_iterations']:.1f} | "
            f"{r['us_per_sample_iteration']:.1f} | {growth:.2f}× (N ×{r['n_joints'] / f0['n_joints']:g}) | "
            f"{pct(r['converged_stable_rate'])} | "
            + (
                f"{r['fused_eq_per_s']:.0f} | {r['fused_us_per_sample_iteration']:.2f} | "
                f"{r['fused_us_per_sample_iteration'] / f0['fused_us_per_sample_iteration']:.2f}× |"
                if "fused_eq_per_s" in r and "fused_eq_per_s" in f0
                else "— | — | — |"
            )
        )
    return "\n".join(lines)


def plot_scaling(rows: Sequence[Mapping[str, Any]], path: Path) -> Path:
    """Time per sample-iteration and equilibria per second against N, per scene (log-log): the torch path
    solid, the fused kernel dashed."""

    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for k, name in enumerate(dict.fromkeys(r["scene"] for r in rows)):
        sel = sorted((r for r in rows if r["scene"] == name), key=lambda r: r["n_joints"])
        ns = [r["n_joints"] for r in sel]
        for prefix, style, label in (("", "o-", name), ("fused_", "s--", None)):
            if all(f"{prefix}eq_per_s" in r for r in sel):
                cost = [r[f"{prefix}us_per_sample_iteration"] for r in sel]
                axes[0].loglog(ns, cost, style, color=f"C{k}", label=label)
                axes[1].loglog(ns, [r[f"{prefix}eq_per_s"] for r in sel], style, color=f"C{k}")
    n_all = np.array(sorted({r["n_joints"] for r in rows}), dtype=float)
    if n_all.size:
        top = max(r["us_per_sample_iteration"] for r in rows if r["n_joints"] == n_all[0])
        axes[0].loglog(n_all, top * n_all / n_all[0], ":", color="0.5", label="∝ N")
    axes[0].set_ylabel("µs per sample and Newton iteration")
    axes[1].set_ylabel("equilibria per second (default rule)")
    for ax in axes:
        ax.set_xlabel("joints N")
        ax.grid(True, which="both", alpha=0.3)
    axes[1].plot([], [], "k-", label="torch path")
    axes[1].plot([], [], "k--", label="fused kernel")
    axes[0].legend(fontsize=7)
    axes[1].legend(fontsize=7)
    axes[0].set_title("cost of a Newton iteration against N")
    axes[1].set_title("throughput against N")
    return save_figure(fig, path)


def markdown(
    results: Sequence[Mapping[str, Any]], cfg: SolverBenchConfig, revision: str | None = None
) -> str:
    """The tables of :func:`bench_scene` results (throughput vs scipy; float32; continuation vs direct)."""
    threads = results[0]["threads"] if results else torch.get_num_threads()
    main, f32, direct = [], [], []
    for r in results:
        t, s, c, f = r["torch_f64"], r["scipy"], r["comparison"], r["torch_f32"]
        sd, cd, m = r["scipy_direct"], r["comparison_direct"], r["memory"]
        main.append(
            [
                r["scene"],
                f"{r['n_joints']}×{r['dof']}",
                "—" if r["field_max_T"] is None else f"{r['field_max_T']:g}",
                f"{t['eq_per_s']:.0f} ({r['n']})",
                f"{sd['eq_per_s']:.1f} ({r['n_scipy']})",
                f"**{cd['throughput_ratio_torch_over_scipy_direct']:.1f}×**",
                f"{s['eq_per_s']:.1f}",
                f"{c['throughput_ratio_torch_over_scipy']:.1f}×",
                " / ".join(pct(x["converged_stable_rate"]) for x in (t, sd, s)),
                f"{pct(cd['branch_agreement_rate'])} ({cd['both_converged']}) / "
                f"{pct(c['branch_agreement_rate'])} ({c['both_converged']})",
                sci(c["max_abs_dtheta_same_branch"]),
                f"{sci(c['max_newton_correction_torch'])} / {sci(cd['max_newton_correction_scipy'])} / "
                f"{sci(c['max_newton_correction_scipy'])}",
                f"{t['median_iterations']:.0f} / {sd['median_nit']:.0f} / {s['median_nit']:.0f}",
            ]
        )
        probe = m["probe"]
        f32.append(
            [
                r["scene"],
                f"{f['eq_per_s']:.0f}",
                f"{f['speedup_over_f64']:.2f}×",
                pct(f["converged_stable_rate"]),
                sci(f["max_tip_diff_over_L"]),
                sci(f["median_tip_diff_over_L"]),
                r["chunk_size"] or "auto",
                f"{probe['before_mib']:.0f} → {probe['peak_mib']:.0f}" if probe else "n/a",
                f"{m['process_maxrss_mib_after_scene']:.0f}",
                pct(s["evaluate_time_share"]),
            ]
        )
        if "torch_direct" in r:
            d = r["torch_direct"]
            direct.append(
                [
                    r["scene"],
                    f"{t['eq_per_s']:.0f}",
                    f"{d['eq_per_s']:.0f}",
                    f"{d['speedup_over_continuation']:.2f}×",
                    pct(d["converged_stable_rate"]),
                    f"{pct(d['branch_agreement_rate'])} ({d['both_converged']})",
                    f"{d['n_other_branch']} ({d['other_branch_lower_energy']})",
                    f"{d['median_iterations']:.0f}",
                    f"{cd['torch_direct_over_scipy_direct']:.1f}×",
                    pct(cd["branch_agreement_with_torch_direct"]),
                ]
            )
    lines = [
        f"Solver benchmark — torch {torch.__version__} ({threads} thread(s)), scipy {scipy.__version__}, "
        f"numpy {np.__version__}, {platform.processor() or platform.machine()}; seed {cfg.seed}, "
        f"median of {cfg.repeats} interleaved repeat(s); morphnet {revision or git_revision()}",
        "",
        "Batched torch (float64, continuation from rest: the default) against per-sample scipy trust-exact,"
        " first solved directly from the rest state (the baseline a user writes first), then with the same"
        " continuation ramp; same branch: max |Δθ| < " + f"{BRANCH_TOL:g} rad to the torch solution.",
        "",
        markdown_table(
            "scene | N×d | B max (T) | torch f64 eq/s (n) | scipy direct eq/s (n) | torch / scipy direct | "
            "scipy continuation eq/s | torch / scipy continuation | conv+stable torch / scipy direct / "
            "continuation | same branch as torch: scipy direct / continuation | max abs dθ same branch | "
            "max Newton corr. torch / scipy direct / continuation | median iters torch / direct / "
            "continuation".split(" | "),
            main,
        ),
        "",
        markdown_table(
            "scene | torch f32 eq/s | f32/f64 speed | f32 conv+stable | max tip diff f32−f64 (L) | median "
            "tip diff (L) | chunk | peak RSS probe (MiB, before → peak) | process peak RSS (MiB) | scipy "
            "time in evaluate".split(" | "),
            f32,
        ),
    ]
    fused_rows = []
    for r in results:
        if "fused" not in r:
            continue
        fu, t, snp = r["fused"], r["torch_f64"], r.get("scipy_numpy")
        fused_rows.append(
            [
                r["scene"],
                f"{t['eq_per_s']:.0f}",
                f"{fu['eq_per_s']:.0f}",
                f"**{fu['speedup_over_torch']:.1f}×**",
                sci(fu["max_abs_dtheta_vs_torch"]),
                pct(fu["same_status_rate"]),
                f"{fu['mean_iterations']:.1f} / {fu['us_per_sample_iteration']:.2f}",
                f"{fu['latency_ms']:.2f} / {fu['torch_latency_ms']:.1f} ({fu['latency_ratio']:.0f}×)",
                f"{snp['eq_per_s']:.0f} ({snp['n']})" if snp else "n/a",
                f"**{snp['fused_over_scipy_numpy']:.0f}×** / {snp['torch_over_scipy_numpy']:.1f}×"
                if snp
                else "n/a",
                pct(snp["same_branch_as_default_rule"]) if snp else "n/a",
                f"{fu['first_call_s']:.2f}",
            ]
        )
    if fused_rows:
        lines += [
            "",
            'Fused kernel (`backend="fused"`, numba, one sample at a time) against today\'s batched torch '
            "path "
            '(`backend="torch"`) on the same batch in the same run, and against per-sample scipy '
            "`trust-exact` on a numpy energy, gradient and Hessian of the same chain (solved directly from "
            f"rest, gtol {SCIPY_DIRECT_GTOL:g}; scenes with dead loads only). Latency: median of "
            "single-sample "
            "solves.",
            "",
            markdown_table(
                "scene | torch eq/s | fused eq/s | fused / torch | max abs dθ fused−torch (rad) | "
                "same status | fused iterations / µs per sample-iteration | latency fused / torch ms | "
                "scipy-numpy eq/s (n) | "
                "fused / scipy-numpy, torch / scipy-numpy | scipy-numpy on the default rule's branch | "
                "first fused call (s)".split(" | "),
                fused_rows,
            ),
        ]
    if direct:
        lines += [
            "",
            "Continuation from rest (the default branch rule) against `method=direct` (Newton from the "
            f"straight state), same fields; same branch: max |Δθ| < {BRANCH_TOL:g} rad among samples both "
            "report converged and stable.",
            "",
            markdown_table(
                "scene | continuation eq/s | direct eq/s | direct/continuation speed | direct conv+stable | "
                "same branch | other branch (of which lower energy) | median iters direct | torch direct / "
                "scipy direct | same branch as scipy direct".split(" | "),
                direct,
            ),
        ]
    return "\n".join(lines)


def scene_index(name: str, scenes: Sequence[str]) -> int:
    """Seed stream of a scene: its position in :data:`SCENES`, else after them in ``scenes`` order."""
    return list(SCENES).index(name) if name in SCENES else len(SCENES) + list(scenes).index(name)


def plot_throughput(results: Sequence[Mapping[str, Any]], path: Path) -> Path:
    """Bars of equilibria per second (log scale) per scene: the fused kernel, the torch path (f64, f32) and
    the per-sample scipy baselines; the fused kernel's ratio to the strongest scipy baseline over its bar."""

    import matplotlib.pyplot as plt

    def rate(key: str) -> Callable[[Mapping[str, Any]], float]:
        return lambda r: r.get(key, {}).get("eq_per_s", float("nan"))

    series = [
        ("fused kernel (default rule)", rate("fused")),
        ("torch f64 (default rule)", rate("torch_f64")),
        ("torch f32", rate("torch_f32")),
        ("scipy trust-exact per sample, numpy energy", rate("scipy_numpy")),
        ("scipy trust-exact per sample, scene energy", rate("scipy_direct")),
    ]
    fig, ax = plt.subplots(figsize=(10, 4.8))
    width = 0.8 / len(series)
    x = np.arange(len(results))
    for k, (label, get) in enumerate(series):
        vals = np.array([get(r) for r in results], dtype=float)
        ax.bar(x + (k - (len(series) - 1) / 2) * width, vals, width, label=label, color=f"C{k}")
    for i, r in enumerate(results):
        fused_rate = rate("fused")(r)
        baseline, against = rate("scipy_numpy")(r), "scipy-numpy"
        if not math.isfinite(baseline):
            baseline, against = rate("scipy_direct")(r), "scipy-scene"
        if math.isfinite(fused_rate):
            ax.annotate(
                f"{fused_rate:.2g}/s\n{fused_rate / baseline:.0f}× {against}",
                (x[i] - 2 * width, fused_rate), ha="center", va="bottom", fontsize=7,
            )  # fmt: skip
    ax.set_yscale("log")
    ax.set_ylim(top=ax.get_ylim()[1] * 4)
    ax.set_xticks(x)
    ax.set_xticklabels([f"{r['scene']}\nN={r['n_joints']}, d={r['dof']}" for r in results], fontsize=8)
    threads = results[0]["threads"] if results else 1
    title = f"equilibria per second, one process, {threads} thread(s)"
    style_axes(ax, "", "equilibria per second", title, legend=7, grid="y", loc="upper right", ncols=2)
    return save_figure(fig, path)


def config_from(cfg: Mapping[str, Any], quick: bool) -> SolverBenchConfig:
    """A :class:`SolverBenchConfig` from a ``bench.solver`` section (``quick_overrides`` when quick)."""
    return report.suite_config(SolverBenchConfig, cfg, quick, "solver")


def run(cfg: Mapping[str, Any], out_dir: Path, quick: bool, echo: Echo) -> SuiteReport:
    """The ``solver`` suite of ``morphnet-bench``."""
    conf = config_from(cfg, quick)
    revision = git_revision()
    results = []
    for name in conf.scenes:
        echo(f"{name}: n={conf.n_for(name)}, scipy n={conf.scipy_n_for(name)}, repeats={conf.repeats}")
        results.append(bench_scene(name, scene_index(name, conf.scenes), conf, echo))
    sweep = [
        row for name in conf.scenes for row in scaling_sweep(name, scene_index(name, conf.scenes), conf, echo)
    ]
    planar = [r["torch_f64"]["eq_per_s"] for r in results if r["scene"] == "mag3_planar"]
    fig = plot_throughput(results, out_dir / "solver_throughput.png")
    fig_scaling = plot_scaling(sweep, out_dir / "solver_scaling.png")
    md = (
        "Batched `Scene.solve` (float64, continuation from rest) against per-sample scipy `trust-exact` with "
        "the same analytic energy, gradient and Hessian — solved directly from the rest state (gtol "
        f"{SCIPY_DIRECT_GTOL:g} EI/L) and with the same continuation ramp — on random uniform "
        "fields in the ball |B| ≤ B max (the scipy subset is the first of the torch batch); float32 against "
        "float64; `method=direct` against continuation. Throughput is one process each (scipy would "
        "parallelise over cores). See `morphnet.bench.solver` for the acceptance rules.\n\n"
        + markdown(results, conf, revision)
        + "\n\nEvery scene against the number of joints (the default rule; the same actuations at every N; "
        "'vs mag3_planar' divides by its rate in the table above):\n\n"
        + sweep_markdown(sweep, planar[0] if planar else None)
    )
    return suite_report("solver", conf, {"results": results, "sweep": sweep}, md, [fig, fig_scaling])
