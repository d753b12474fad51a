"""Full-space reference formulation: ``min_{u, θ} J(θ)`` s.t. ``∇_θ U(θ, u) = 0`` with SciPy.

Variables ``z = (x, θ)`` with ``x = u / scale``. The equality constraint ``g(θ, u) = 0`` has the analytic
Jacobian ``[∂g/∂u · scale, H]`` (``H`` the scene's Hessian, ``∂g/∂u`` by
:func:`~morphnet.physics.sensitivity.mixed_derivative`); the field ball is the inequality
``R² − |x_B|² ≥ 0``; box bounds go to the solver directly. Each (target, start) pair is one
``scipy.optimize.minimize`` call (SLSQP by default, ``trust-constr`` optional). Stability is not a
constraint here: the verification re-solve decides.

The runner (:func:`run_full`) solves a wave of pairs one at a time with this formulation, polishes each result
by an exact equilibrium solve and verifies it by the default rule.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.optimize import Bounds, minimize
from torch import Tensor

from morphnet.inverse.options import InverseOptions
from morphnet.inverse.problem import feasible_mask
from morphnet.inverse.result import Ledger, Wave
from morphnet.inverse.target import ObjectiveSpec, objective_terms, objective_theta_gradient
from morphnet.inverse.verify import check, verify
from morphnet.physics.equilibrium import SolverOptions
from morphnet.physics.feasible import FeasibleSet
from morphnet.physics.scene import Scene
from morphnet.physics.sensitivity import mixed_derivative

__all__ = ["FullSpaceResult", "full_space_pair", "run_full"]


@dataclass
class FullSpaceResult:
    x: Tensor  # (n_u,) scaled
    theta: Tensor  # (N, d)
    success: bool
    message: str
    iterations: int
    evaluations: int
    stopped_early: bool


def full_space_pair(
    scene: Scene,
    x0: Tensor,
    theta0: Tensor,
    spec: ObjectiveSpec,
    fs: FeasibleSet,
    *,
    method: str = "SLSQP",
    maxiter: int = 200,
    ftol: float = 1e-12,
    feasible_fn=None,
) -> FullSpaceResult:
    """Solve one pair (``spec``/``fs`` hold one row) from ``(x0, θ0)``.

    Args:
        feasible_fn: ``terms, spec -> (1,) bool``; the iteration stops early once the iterate meets the
            target with a constraint residual below 1e-8 (``J`` need not be minimal for that).
    """
    dtype = theta0.dtype
    shape = theta0.shape
    n_u = x0.shape[0]
    scale = fs.scale
    cache: dict[bytes, tuple] = {}
    count = {"eval": 0}

    def split(z: np.ndarray) -> tuple[Tensor, Tensor]:
        zt = torch.as_tensor(z, dtype=dtype)
        return zt[:n_u][None], zt[n_u:].reshape(1, *shape)

    def physics(z: np.ndarray) -> tuple:
        key = z.tobytes()
        if key not in cache:
            count["eval"] += 1
            x, th = split(z)
            u = x * scale
            _, g, hess = scene.evaluate(th, scene.internal_actuation(u), 2)
            assert g is not None and hess is not None
            m = mixed_derivative(scene, th, u)[0] * scale[None, :]
            jac = torch.cat((m, hess.dense()[0]), dim=1)
            cache.clear()
            cache[key] = (g[0].numpy().copy(), jac.numpy().copy())
        return cache[key]

    def fun(z: np.ndarray) -> tuple[float, np.ndarray]:
        _, th = split(z)
        terms, dj = objective_theta_gradient(scene, th, spec)
        grad = np.concatenate([np.zeros(n_u), dj[0].numpy()])
        return float(terms["J"][0]), grad

    constraints = [
        {"type": "eq", "fun": lambda z: physics(z)[0], "jac": lambda z: physics(z)[1]},
    ]
    if fs.ball is not None and bool(torch.isfinite(fs.radius[0])):
        ball = np.zeros(n_u, dtype=bool)
        ball[fs.ball] = True
        r2 = float(fs.radius[0]) ** 2

        def ball_fun(z: np.ndarray) -> np.ndarray:
            return np.array([r2 - float((z[:n_u][ball] ** 2).sum())])

        def ball_jac(z: np.ndarray) -> np.ndarray:
            j = np.zeros((1, z.size))
            j[0, :n_u][ball] = -2 * z[:n_u][ball]
            return j

        constraints.append({"type": "ineq", "fun": ball_fun, "jac": ball_jac})
    lo = np.concatenate([fs.lower[0].numpy(), np.full(theta0.numel(), -np.inf)])
    hi = np.concatenate([fs.upper[0].numpy(), np.full(theta0.numel(), np.inf)])
    z0 = np.concatenate([x0.numpy(), theta0.reshape(-1).numpy()])
    z0 = np.clip(z0, lo, hi)
    stopped = {"early": False}

    def callback(intermediate_result) -> None:
        if feasible_fn is None:
            return
        z = intermediate_result.x
        g = physics(z)[0]
        if np.abs(g).max() > 1e-8:
            return
        _, th = split(z)
        terms, _ = objective_theta_gradient(scene, th, spec)
        if bool(feasible_fn(terms, spec)[0]):
            stopped["early"] = True
            raise StopIteration

    if method == "SLSQP":
        opts = {"maxiter": maxiter, "ftol": ftol}
    else:
        opts = {"maxiter": maxiter, "gtol": 1e-10, "xtol": 1e-12}
    res = minimize(
        fun,
        z0,
        jac=True,
        method=method,
        bounds=Bounds(lo, hi),
        constraints=constraints,
        options=opts,
        callback=callback,
    )
    x, th = split(res.x)
    return FullSpaceResult(
        x=x[0],
        theta=th[0],
        success=bool(res.success) or stopped["early"],
        message=str(res.message),
        iterations=int(getattr(res, "nit", 0) or 0),
        evaluations=count["eval"],
        stopped_early=stopped["early"],
    )


def run_full(
    scene: Scene, book: Ledger, wave: Wave, options: InverseOptions, solver_options: SolverOptions | None
) -> Tensor:
    """Solve one wave of pairs one at a time with the SciPy full-space formulation (same arguments as
    :func:`run_reduced`); returns the final actuations (SI)."""
    pt, gid, spec, fs, default_eq = wave.pt, wave.gid, wave.spec, wave.fs, wave.default_eq
    x0, theta0 = wave.x0, wave.theta0
    tlist, target_done, pair_reason = book.targets, book.target_done, book.pair_reason
    n_p = x0.shape[0]
    for p in range(n_p):
        tgi = int(pt[p])
        if bool(target_done[tgi]):
            continue
        sp = spec.select(torch.tensor([p]))
        fsp = fs.select(torch.tensor([p]))
        terms = objective_terms(scene.pose(theta0[p : p + 1]).tangents, sp)
        if options.stop == "feasible" and p in default_eq and bool(feasible_mask(terms, sp, 1.0)[0]):
            book.presettle(scene, sp, theta0[p : p + 1], pt[p : p + 1], options, {0: default_eq[p]}, [gid[p]])
            if bool(target_done[tgi]):
                continue
        if options.stop == "feasible" and bool(feasible_mask(terms, sp, options.centre)[0]):
            x, th, nit = x0[p], theta0[p], 0
        else:
            res = full_space_pair(
                scene,
                x0[p],
                theta0[p],
                sp,
                fsp,
                method=options.full_space_method,
                maxiter=options.full_space_maxiter,
                feasible_fn=(lambda tm, s_: feasible_mask(tm, s_, options.centre))
                if options.stop == "feasible"
                else None,
            )
            x, th, nit = res.x, res.theta, res.iterations
            book.solves[tgi] += res.evaluations
            # polish: exact equilibrium at the returned actuation from the returned state
            eq = scene.solve(fsp.to_u(x[None]), theta0=th[None], options=options.track)
            th = eq.theta[0]
            if not bool(eq.converged[0] & eq.stable[0]):
                pair_reason[gid[p]] = f"full-space result not a stable equilibrium ({res.message})"
        book.iterations[tgi] += nit
        if nit == 0 and p in default_eq:  # unmoved start solved by the default rule: that is the check
            ver = check(default_eq[p], [tlist[tgi]], sp, tracked=th[None], branch_tol=options.branch_tol)
        else:
            ver = verify(
                scene,
                fsp.to_u(x[None]),
                [tlist[tgi]],
                sp,
                solver_options,
                tracked=th[None],
                branch_tol=options.branch_tol,
            )
            book.solves[tgi] += 1
        reason_before = pair_reason[gid[p]]
        book.settle(ver, torch.tensor([p]), pt, gid)
        if reason_before and not bool(ver.ok[0]):
            pair_reason[gid[p]] = f"{ver.reasons[0]} ({reason_before})"
        x0[p] = x
        theta0[p] = th
    return fs.to_u(x0)
