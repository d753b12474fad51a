"""Batched static equilibria: damped Newton with negative-curvature handling, line search, continuation.

Algorithm (per sample, vectorised over the batch; only unconverged samples keep iterating):

* Work with the Jacobi-scaled Hessian ``Ĥ = K^{-1/2} H K^{-1/2}`` (``K`` = joint stiffness), so that
  damping, tolerances and the reported eigenvalue are free of units and of stiffness contrast
  (``Ĥ = I`` for an unloaded straight robot).
* Newton step from the Cholesky factor of ``Ĥ + μI`` (``μ`` per-sample Levenberg damping, raised when a
  line search fails, lowered after full steps). Where ``Ĥ + μI`` is not positive definite the step uses
  the eigen-decomposition with the shift ``−λ_min + δ`` (a descent direction); near a stationary point
  a step along the lowest eigenvector is added, oriented downhill, or — exactly at a saddle where the
  gradient has no component along it — with the deterministic tie-break ``Σ_i v_i/√K_i > 0``
  (planar: the tip turns toward +x). Saddles are therefore never returned as converged.
* Steps are clamped to ``max_step`` rad per joint and accepted by a backtracking Armijo line search with
  a curvature term; below the energy's round-off level a positive-definite Newton step is taken as is.
* Converged: ``Ĥ`` positive definite and the Newton correction ``max_i |Δθ_i| ≤ tol`` (rad), or the
  residual torque is negligible (``max_i |g_i|/K_i ≤ 10⁻³ tol``) at a positive-definite or degenerate
  (``λ_min > −stability_tol``, never a saddle) Hessian; the final status comes from ``λ_min``.
* Branch rule (default ``method="continuation"``): the quasi-static ramp from the rest state — fixed
  loads (gravity) are switched on first, then the actuation is ramped ``u(λ) = ramp(u, λ)`` in
  ``steps`` increments, each solved from the previous equilibrium; a step that fails is halved (per
  sample). ``method="direct"`` solves at the full actuation from the rest state; ``theta0`` warm-starts
  a direct solve.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, fields
from enum import IntEnum
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch import Tensor

from morphnet.physics import fused, fused_spatial
from morphnet.physics.hessian import DENSE_EIGEN_MAX, eigh
from morphnet.util.options import from_mapping

if TYPE_CHECKING:
    from morphnet.physics.scene import Scene

__all__ = [
    "BACKENDS",
    "Equilibrium",
    "SolverOptions",
    "Status",
    "auto_chunk",
    "newton",
    "slope_noise",
    "solve",
    "tie_break_sign",
    "uses_fused_kernel",
]


class Status(IntEnum):
    """Per-sample solver outcome."""

    CONVERGED = 0
    """Stationary (Newton correction below ``tol``) with a positive-definite Hessian."""
    UNSTABLE = 1
    """Stationary but the Hessian is not safely positive definite (``λ_min ≤ stability_tol``): a saddle
    or a degenerate (neutral) equilibrium, e.g. on a symmetry orbit; ``min_eigenvalue`` tells which."""
    MAX_ITER = 2
    """Not converged within the iteration budget."""
    FAILED = 3
    """Non-finite energy, gradient or Hessian."""


BACKENDS = ("auto", "torch", "fused")
"""Execution paths of :func:`solve` (:attr:`SolverOptions.backend`)."""


@dataclass
class SolverOptions:
    """Knobs of :func:`solve` (all have working defaults).

    Attributes:
        method: ``"continuation"`` (quasi-static ramp from rest) or ``"direct"``.
        steps: largest number of continuation increments of the actuation (and of fixed loads).
        step_load: load level per increment: a sample with dimensionless load level ``I`` (e.g.
            ``Σ|m||B|s/EI``, below 1 the equilibrium is unique) gets ``ceil(I / step_load)``
            increments, at most ``steps``.
        tol: converged when the Newton correction is below this many radians per joint
            (default 1e-10 in float64, 1e-4 in float32).
        step_tol: looser tolerance for intermediate continuation steps.
        max_iter: Newton iterations of the final solve; ``step_max_iter`` for intermediate steps.
        max_step: largest joint rotation per iteration (rad).
        min_substep: smallest continuation increment before a sample is given up on its ramp.
        stability_tol: smallest ``λ_min(Ĥ)`` accepted as stable (at least 1e-5 in float32).
        chunk_size: samples per chunk (memory bound); None picks one from the problem size.
        dtype, device: working precision and device (the actuation is converted).
        backend: ``"torch"`` (the batched reference path), ``"fused"`` (the per-sample compiled kernel of
            :mod:`morphnet.physics.fused` for planar scenes, :mod:`morphnet.physics.fused_spatial` for
            spatial ones: CPU, the scenes their ``supports`` covers; float32 is computed in float64 with
            float32's tolerances) or ``"auto"``: fused for CPU float64 solves of a covered scene when numba
            is importable (planar EPM scenes up to :data:`~morphnet.physics.fused.DENSE_JOINTS_MAX`
            joints), else torch.
    """

    method: str = "continuation"
    steps: int = 8
    step_load: float = 2.0
    tol: float | None = None
    step_tol: float = 1e-5
    max_iter: int = 100
    step_max_iter: int = 40
    max_step: float = 0.5
    min_substep: float = 1 / 512
    stability_tol: float = 1e-9
    chunk_size: int | None = None
    dtype: torch.dtype = torch.float64
    device: str | torch.device = "cpu"
    backend: str = "auto"

    @classmethod
    def from_mapping(
        cls, solver: Mapping[str, Any], dtype: torch.dtype = torch.float64, device: str | torch.device = "cpu"
    ) -> SolverOptions:
        """Options from a ``solver`` config section (a mapping, e.g. a Hydra node); an unknown key or a bad
        value is a ``ValueError`` naming it."""
        return from_mapping(cls, solver, "solver", fixed={"dtype": dtype, "device": device})

    def __post_init__(self) -> None:
        if self.method not in ("continuation", "direct"):
            raise ValueError(f"method must be 'continuation' or 'direct', got {self.method!r}")
        if self.backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {self.backend!r}")
        if int(self.steps) < 1:
            raise ValueError(f"steps must be >= 1, got {self.steps!r}")
        for name in ("max_iter", "step_max_iter"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1")
        for name in ("step_tol", "max_step", "min_substep", "step_load"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be positive, got {v!r}")
        if self.tol is None:
            self.tol = 1e-4 if self.dtype == torch.float32 else 1e-10
        if self.dtype == torch.float32:
            self.step_tol = max(self.step_tol, self.tol)
            # λ_min(Ĥ) of a float32 solve carries ~1e-7…1e-6 of rounding: with 1e-9, neutral (circle of
            # equilibria) and singular (β = 1 pitchfork) states were reported CONVERGED
            self.stability_tol = max(self.stability_tol, 1e-5)
        if self.chunk_size is not None and int(self.chunk_size) < 1:
            raise ValueError(f"chunk_size must be >= 1, got {self.chunk_size!r}")


@dataclass
class Equilibrium:
    """Equilibria of a batch; every field is per sample (first axis).

    Attributes:
        theta: joint coordinates ``(B, N, d)``.
        frames: link frames ``(B, N + 1, 3, 3)``.
        positions: link end points from base to tip ``(B, N + 2, 3)`` in metres.
        tangents: link tangents ``(B, N + 1, 3)``.
        energy: total potential energy (J) ``(B,)``.
        residual: ``‖∇U‖₂`` in units of ``EI/L`` ``(B,)``.
        iterations: Newton iterations spent (all continuation steps) ``(B,)``.
        converged: status is CONVERGED ``(B,)``.
        stable: Hessian positive definite at the returned state ``(B,)``.
        min_eigenvalue: smallest eigenvalue of the stiffness-scaled Hessian ``K^{-1/2} H K^{-1/2}``
            (1 for an unloaded robot, ≤ 0 beyond a fold or bifurcation) ``(B,)``.
        status: :class:`Status` codes ``(B,)``.
        actuation: the actuation ``(B, n_u)``.
    """

    theta: Tensor
    frames: Tensor
    positions: Tensor
    tangents: Tensor
    energy: Tensor
    residual: Tensor
    iterations: Tensor
    converged: Tensor
    stable: Tensor
    min_eigenvalue: Tensor
    status: Tensor
    actuation: Tensor

    def __len__(self) -> int:
        return int(self.theta.shape[0])

    def __getitem__(self, index: Any) -> Equilibrium:
        return Equilibrium(**{f.name: getattr(self, f.name)[index] for f in fields(self)})

    @classmethod
    def concatenate(cls, parts: list[Equilibrium]) -> Equilibrium:
        return cls(**{f.name: torch.cat([getattr(p, f.name) for p in parts]) for f in fields(cls)})

    def summary(self) -> dict[str, float]:
        """Rates and worst-case diagnostics of the batch."""
        n = max(len(self), 1)
        counts = torch.bincount(self.status.long(), minlength=len(Status))
        return {
            "samples": float(len(self)),
            "converged_rate": float(self.converged.sum()) / n,
            "stable_rate": float(self.stable.sum()) / n,
            **{f"status_{s.name.lower()}": float(counts[s]) for s in Status},
            "max_residual": float(self.residual.max()) if len(self) else 0.0,
            "median_iterations": float(self.iterations.double().median()) if len(self) else 0.0,
            "nan_fields": float(sum(int(~torch.isfinite(getattr(self, f)).all()) for f in _FLOAT_FIELDS)),
        }


_FLOAT_FIELDS = ("theta", "positions", "tangents", "energy", "residual", "min_eigenvalue")


@dataclass
class _NewtonResult:
    theta: Tensor
    iterations: Tensor
    converged: Tensor
    failed: Tensor
    tangent: Tensor | None = None


_DENSE_BYTES = 64 * 2**20
"""Memory of one block of dense Hessians (the eigendecompositions of indefinite samples)."""
_SAFE_STEP = 1e-2
"""A positive-definite, undamped Newton step no larger than this (rad, every joint) is taken without a line
search: its quadratic model is accurate far beyond the energy decrease the search would check."""


def tie_break_sign(v: Tensor, gv: Tensor, inv_sqrt_k: Tensor, noise: Tensor | float = 1e-12) -> Tensor:
    """Orientation of a negative-curvature direction: downhill where the slope ``gv`` exceeds its round-off
    ``noise``, else (a symmetric state: the loads give no preference) ``Σ v_i/√K_i > 0``, else first entry."""
    pref = (v * inv_sqrt_k).sum(-1)
    first = v.gather(-1, v.abs().argmax(-1, keepdim=True))[..., 0]
    fallback = torch.where(pref.abs() > 1e-12, torch.sign(pref), torch.sign(first))
    return torch.where(gv.abs() > noise, -torch.sign(gv), fallback)


def slope_noise(v: Tensor, gs: Tensor, theta: Tensor, inv_sqrt_k: Tensor) -> Tensor:
    """Round-off bound ``(B,)`` of the slope ``v·ĝ`` along ``v (B, n)`` of the stiffness-scaled gradient
    ``gs (B, n)`` at ``theta (B, n)``: a few ulps of the magnitudes summed in it (elastic ``√K θ`` and the
    loads' ``ĝ``), capped at 1e-12. At rest it is the slope's own round-off, so any asymmetry of the loads
    decides the side and :func:`tie_break_sign` acts at exact symmetry only."""
    terms = ((theta.abs() / inv_sqrt_k + gs.abs()) * v.abs()).sum(-1)
    return torch.clamp(64 * torch.finfo(gs.dtype).eps * terms, max=1e-12)


def newton(
    scene: Scene,
    theta: Tensor,
    u_int: Tensor,
    tol: float | Tensor,
    max_iter: int,
    opts: SolverOptions,
    tangent_rhs: Callable[[Tensor, Tensor], Tensor] | None = None,
    contract: Tensor | None = None,
) -> _NewtonResult:
    """Damped Newton on the total energy for a batch (only active samples are evaluated).

    ``tol`` (rad) is a scalar or one tolerance per sample ``(B,)``. A sample converges when its Newton step
    is below ``tol`` (the step is applied), or where ``contract (B,)`` is set also when the contraction
    ``r = |δ_k|/|δ_{k−1}|`` of two consecutive full Newton steps bounds the error left after ``δ_k``,
    ``r/(1 − r)·|δ_k| ≤ tol`` (``δ_k`` at most :data:`_SAFE_STEP`, applied): the step after it would pass the
    first test, so it is not taken — the continuation's intermediate increments, whose states only start
    the next increment. With ``tangent_rhs(theta, index)`` (the right-hand side ``(b, N·d)`` of the samples
    ``index`` at their converged ``theta``), each converged sample also gets ``H⁻¹ rhs`` from its last
    Hessian in ``tangent`` (zero where that is not positive definite): the continuation's predictor, at the
    cost of one structured solve.
    """
    b, n_j, d = theta.shape
    tol_all = torch.as_tensor(tol, dtype=theta.dtype, device=theta.device).expand(b)
    if tangent_rhs is None and scene.planar and theta.device.type == "cpu" and uses_fused_kernel(scene, opts):
        th, iters, conv, fail = fused.newton_fused(scene, theta, u_int, tol_all, max_iter, opts)
        return _NewtonResult(th.to(theta.dtype), iters, conv, fail, None)
    theta = theta.clone()
    k = scene.tensors(theta.dtype, theta.device).stiffness
    inv_sk = k.rsqrt()
    eps = torch.finfo(theta.dtype).eps
    mu = theta.new_zeros(b)
    iterations = torch.zeros(b, dtype=torch.long, device=theta.device)
    converged = torch.zeros(b, dtype=torch.bool, device=theta.device)
    failed = torch.zeros_like(converged)
    active = torch.arange(b, device=theta.device)
    tangent = None if tangent_rhs is None else theta.new_zeros(b, n_j * d)
    last = theta.new_zeros(b)  # the size of each sample's last full Newton step (0: none)
    c1 = 1e-4
    for _ in range(max_iter):
        if active.numel() == 0:
            break
        th = theta[active]
        ua = u_int[active]
        energy, grad, hess = scene.evaluate(th, ua, 2)
        assert grad is not None and hess is not None
        finite = torch.isfinite(energy) & torch.isfinite(grad).all(-1) & hess.isfinite()
        if not bool(finite.all()):
            failed[active[~finite]] = True
            keep = finite.nonzero()[:, 0]
            active, th, ua = active[keep], th[keep], ua[keep]
            energy, grad, hess = energy[keep], grad[keep], hess.select(keep)
            if active.numel() == 0:
                break
        iterations[active] += 1
        mu_a = mu[active]
        dtheta, pd = hess.solve_shifted(-grad, mu_a, k)
        newton = pd & (mu_a == 0)
        tol_a = tol_all[active]
        small_gradient = (grad.abs() / k).amax(-1) <= 1e-3 * tol_a
        polish = newton & (dtheta.abs().amax(-1) <= tol_a)  # converged; the last tiny step is applied
        done = polish | (pd & small_gradient)
        indefinite = (~pd).nonzero()[:, 0]
        # dense eigendecompositions of the indefinite samples, in blocks of bounded memory
        for part in indefinite.split(max(1, _DENSE_BYTES // (8 * 4 * grad.shape[1] ** 2))):
            dtheta[part], lowest = _negative_curvature_step(
                hess.select(part).dense(), grad[part], mu_a[part], inv_sk, th[part].reshape(grad[part].shape)
            )
            # stationary and degenerate (not a saddle): a symmetry orbit or a bifurcation point
            done[part] = small_gradient[part] & (lowest > -opts.stability_tol)
        scale = torch.clamp(opts.max_step / dtheta.abs().amax(-1).clamp_min(1e-300), max=1.0)
        dtheta = dtheta * scale[:, None]
        slope = (grad * dtheta).sum(-1)
        curvature = torch.clamp(hess.quadratic(dtheta), max=0.0)
        noise = 1e3 * eps * (1.0 + energy.abs())
        alpha = torch.ones_like(energy)
        big = dtheta.abs().amax(-1)
        accepted = newton & (scale == 1) & ((-slope <= noise) | (big <= _SAFE_STEP))
        if contract is not None:
            prev = last[active]
            rate = big / prev.clamp_min(1e-300)
            contracted = contract[active] & accepted & ~done & (prev > 0) & (big <= _SAFE_STEP)
            contracted = contracted & (rate < 1) & (rate * big <= tol_a * (1 - rate))
            done = done | contracted
            polish = polish | contracted
        searching = ~accepted & ~done
        for _ls in range(30):
            idx = searching.nonzero()[:, 0]
            if idx.numel() == 0:
                break
            a = alpha[idx]
            trial = th[idx] + (a[:, None] * dtheta[idx]).reshape(-1, n_j, d)
            e_new = scene.evaluate(trial, ua[idx], 0)[0]
            ok = e_new <= energy[idx] + c1 * (a * slope[idx] + 0.5 * a * a * curvature[idx]) + noise[idx]
            ok = ok & torch.isfinite(e_new)
            accepted[idx[ok]] = True
            searching[idx[ok]] = False
            alpha[idx[~ok]] = a[~ok] * 0.5
        move = (accepted & ~done) | polish
        step = torch.where(move, alpha, torch.zeros_like(alpha))[:, None] * dtheta
        theta[active] = th + step.reshape(-1, n_j, d)
        last[active] = torch.where(move & newton & (scale == 1) & (alpha == 1), big, torch.zeros_like(big))
        full = accepted & (alpha == 1)
        new_mu = torch.where(accepted, torch.where(full, mu_a * 0.25, mu_a), torch.clamp(mu_a * 4, min=1e-4))
        mu[active] = torch.where(new_mu < 1e-8, torch.zeros_like(new_mu), new_mu)
        converged[active[done]] = True
        if tangent is not None and tangent_rhs is not None and bool(done.any()):
            sel = done.nonzero()[:, 0]
            ids = active[sel]
            t, t_pd = hess.select(sel).solve_shifted(tangent_rhs(theta[ids], ids), mu_a[sel] * 0, k)
            tangent[ids] = torch.where(t_pd[:, None], t, torch.zeros_like(t))
        active = active[~done]
    return _NewtonResult(theta, iterations, converged, failed, tangent)


def _negative_curvature_step(
    hess: Tensor, grad: Tensor, mu: Tensor, inv_sk: Tensor, theta: Tensor
) -> tuple[Tensor, Tensor]:
    """Descent step ``(B, n)`` for samples whose (damped) Hessian is not positive definite, and ``λ_min(Ĥ)``.

    Shifted Newton step on the stiffness-scaled Hessian ``Ĥ + (−λ_min + δ) I``, plus — near a
    stationary point — a move of 0.1 rad (largest joint) along the lowest eigenvector, downhill unless the
    slope along it is round-off (:func:`slope_noise`).
    """
    hs = hess * inv_sk[:, None] * inv_sk[None, :]
    gs = grad * inv_sk
    lam, vec = eigh(hs)
    shift = torch.maximum(mu, -lam[:, 0] + torch.clamp(0.1 * lam[:, 0].abs(), min=1e-3))
    coeff = (vec * gs[:, :, None]).sum(1)  # Vᵀ g, elementwise for batch-independent rounding
    step = -(vec * (coeff / (lam + shift[:, None]))[:, None, :]).sum(-1)
    v = vec[..., 0]
    near_stationary = (step * inv_sk).abs().amax(-1) < 0.1
    sign = tie_break_sign(v, coeff[:, 0], inv_sk, slope_noise(v, gs, theta, inv_sk))
    radius = 0.1 / (v * inv_sk).abs().amax(-1)
    step = step + near_stationary[:, None] * (sign * radius)[:, None] * v
    return step * inv_sk, lam[:, 0]


JUMP_COSINE = -0.5
"""An increment of the default rule whose move makes an angle beyond 120° (cosine below this) with the
branch's tangent left its branch, and is refined."""
JUMP_TURNING = 0.05
"""... if it moved more than this (rad, summed over the joints: the centreline's turning, independent of the
discretisation); smaller moves are within the predictor's error."""


def _continuation(
    scene: Scene, u: Tensor, theta: Tensor, opts: SolverOptions
) -> tuple[Tensor, Tensor, Tensor]:
    """Quasi-static ramp, each increment solved from the previous equilibrium moved along the branch's
    tangent.

    The loads are linear in the ramp parameter (``g(θ, λ) = g(θ, 0) + λ ∂g/∂λ``), so at an equilibrium
    ``θ_b`` of ``λ_b`` the tangent ``dθ/dλ = H⁻¹ g(θ_b, 0)/λ_b`` costs one solve with the last Newton
    Hessian. The predictor moves no joint further than the last increment moved it (scaled to the new
    increment) nor beyond ``max_step``; an increment that fails is halved and retried.
    (A secant predictor from the previous increments jumped branches at strong fields near a pitchfork;
    the tangent is exact to first order at the current equilibrium.) Returns the last equilibrium
    reached, the iterations spent and whether the final increment (at the full actuation, solved to
    ``tol``) converged.
    """
    assert opts.tol is not None
    b = u.shape[0]
    iterations = torch.zeros(b, dtype=torch.long, device=u.device)
    done = torch.zeros(b, dtype=torch.bool, device=u.device)
    stages = (["fixed"] if scene.has_fixed_loads else []) + ["actuation"]
    c = scene.tensors(u.dtype, u.device)
    for stage in stages:
        last_stage = stage == "actuation"
        tangent = theta.new_zeros(b, c.stiffness.shape[0])
        initial = _initial_tangent(scene, u, theta, stage)  # checks the first increment, moves nothing
        rate = u.new_zeros(b)  # largest joint change per unit of λ over the last accepted increment
        lam = u.new_zeros(b)
        level = torch.nan_to_num(scene.intensity(u, fixed=stage == "fixed"), nan=math.inf)
        first = 1.0 / torch.clamp(torch.ceil(level / opts.step_load), 1, opts.steps)
        dlam = first.clone()
        while True:
            idx = (lam < 1).nonzero()[:, 0]
            if idx.numel() == 0:
                break
            target = torch.clamp(lam[idx] + dlam[idx], max=1.0)
            if stage == "fixed":
                u_int = scene.internal_actuation(u[idx], lam=0.0, fixed=target)
            else:
                u_int = scene.internal_actuation(u[idx], lam=target, fixed=1.0)
            final = last_stage & (target == 1)
            tol = torch.where(
                final, torch.full_like(target, opts.tol), torch.full_like(target, opts.step_tol)
            )
            # g(θ, 0): the elastic torques, plus the fixed loads during the actuation ramp
            u_off = (
                None
                if stage == "fixed" or not scene.has_fixed_loads
                else scene.internal_actuation(u[idx], lam=0.0, fixed=1.0)
            )

            def tangent_rhs(
                th: Tensor, rows: Tensor, target: Tensor = target, u_off: Tensor | None = u_off
            ) -> Tensor:
                if u_off is None:
                    return c.stiffness * (th.reshape(th.shape[0], -1) - c.rest) / target[rows, None]
                g0 = scene.evaluate(th, u_off[rows], 1)[1]
                assert g0 is not None
                return g0 / target[rows, None]

            # the predictor moves no further than the last increment did per unit of λ (and max_step): a
            # branch that bends sharply (past a pitchfork θ ~ √(λ − λ_c)) makes the tangent overshoot
            step = (target - lam[idx])[:, None] * tangent[idx]
            limit = torch.clamp((target - lam[idx]) * rate[idx], max=opts.max_step)
            size = step.abs().amax(-1)
            step = step * torch.where(size > limit, limit / size, torch.ones_like(size))[:, None]
            start = theta[idx] + step.reshape(-1, *theta.shape[1:])
            res = newton(scene, start, u_int, tol, opts.step_max_iter, opts, tangent_rhs, contract=~final)
            iterations[idx] += res.iterations
            # the continuation of the last equilibrium, not another branch: an increment that moved against
            # the branch's tangent (at the start of the ramp: the tangent there) jumped and is refined, down
            # to the smallest increment, which follows a genuine fold
            dl = (target - lam[idx])[:, None]
            predicted = torch.where((rate[idx] == 0)[:, None], initial[idx], tangent[idx]) * dl
            move = res.theta.flatten(1) - theta[idx].flatten(1)
            norms = (move.norm(dim=-1) * predicted.norm(dim=-1)).clamp_min(1e-300)
            cosine = (move * predicted).sum(-1) / norms
            jumped = (cosine < JUMP_COSINE) & (move.abs().sum(-1) > JUMP_TURNING)
            ok = res.converged & ~(jumped & (dlam[idx] * 0.5 >= opts.min_substep))
            acc = idx[ok]
            moved = (res.theta[ok] - theta[acc]).flatten(1).abs().amax(-1)
            rate[acc] = moved / (target[ok] - lam[acc])
            theta[acc] = res.theta[ok]
            lam[acc] = target[ok]
            assert res.tangent is not None
            tangent[acc] = res.tangent[ok]
            done[idx[ok & final]] = True
            dlam[acc] = torch.minimum(dlam[acc] * 1.5, first[acc])
            rej = idx[~ok]
            dlam[rej] = dlam[rej] * 0.5
            give_up = dlam[rej] < opts.min_substep
            theta[rej[give_up]] = res.theta[~ok][give_up]
            lam[rej[give_up]] = 1.0
    return theta, iterations, done


def _initial_tangent(scene: Scene, u: Tensor, theta: Tensor, stage: str) -> Tensor:
    """``dθ/dλ = −H⁻¹ ∂g/∂λ`` ``(B, N·d)`` at the start ``theta`` of a ramp stage (zero where ``H`` is not
    positive definite): the first increment's linear prediction, against which its corrector is checked."""
    if stage == "fixed":
        u0, u1 = (scene.internal_actuation(u, lam=0.0, fixed=f) for f in (0.0, 1.0))
    else:
        u0, u1 = (scene.internal_actuation(u, lam=x, fixed=1.0) for x in (0.0, 1.0))
    _, g0, hess = scene.evaluate(theta, u0, 2)
    g1 = scene.evaluate(theta, u1, 1)[1]
    assert g0 is not None and g1 is not None and hess is not None
    k = scene.tensors(u.dtype, u.device).stiffness
    t, pd = hess.solve_shifted(g0 - g1, g0.new_zeros(g0.shape[0]), k)
    return torch.where(pd[:, None] & torch.isfinite(t), t, torch.zeros_like(t))


def auto_chunk(scene: Scene) -> int:
    """Samples per chunk: 256 MiB of working arrays — O(N) per sample for structured Newton systems, plus
    dense matrices where the scene's system is dense or its λ_min is computed densely."""
    n = scene.n_joints * scene.dof
    form = scene.hessian_form
    dense = form == "dense" or (form == "semiseparable" and n <= DENSE_EIGEN_MAX)
    per_sample = 8 * (64 * n * scene.dof + (12 * n * n if dense else 0))
    return int(max(1, min(4096, (256 * 2**20) // per_sample)))


def _solve_chunk(scene: Scene, u: Tensor, theta0: Tensor | None, opts: SolverOptions) -> Equilibrium:
    c = scene.tensors(u.dtype, u.device)
    b = u.shape[0]
    rest = c.rest.reshape(1, scene.n_joints, scene.dof).expand(b, -1, -1).clone()
    iterations = torch.zeros(b, dtype=torch.long, device=u.device)
    assert opts.tol is not None
    converged = torch.zeros(b, dtype=torch.bool, device=u.device)
    if theta0 is not None:
        theta = theta0.clone()
    elif opts.method == "continuation":
        theta, iterations, converged = _continuation(scene, u, rest, opts)
    else:
        theta = rest
    u_int = scene.internal_actuation(u)
    failed = torch.zeros_like(converged)
    todo = (~converged).nonzero()[:, 0]
    if todo.numel():
        res = newton(scene, theta[todo], u_int[todo], opts.tol, opts.max_iter, opts)
        iterations[todo] += res.iterations
        theta[todo] = res.theta
        converged[todo] = res.converged
        failed[todo] = res.failed
    energy, grad, hess = scene.evaluate(theta, u_int, 2)
    assert grad is not None and hess is not None
    finite = torch.isfinite(energy) & torch.isfinite(grad).all(-1) & hess.isfinite()
    min_eig = torch.full_like(energy, float("nan"))
    ok = finite.nonzero()[:, 0]
    if ok.numel():
        min_eig[ok] = hess.select(ok).scaled_min_eigenvalue(c.stiffness)
    stable = finite & (min_eig > opts.stability_tol)
    status = torch.full((b,), int(Status.MAX_ITER), dtype=torch.uint8, device=u.device)
    status[converged & stable] = int(Status.CONVERGED)
    status[converged & ~stable] = int(Status.UNSTABLE)
    failed = failed | ~finite | ~torch.isfinite(theta).reshape(b, -1).all(-1)
    status[failed] = int(Status.FAILED)
    pose = scene.pose(theta)
    return Equilibrium(
        theta=theta,
        frames=pose.frames,
        positions=pose.points * scene.length,
        tangents=pose.tangents,
        energy=energy * scene.energy_scale,
        residual=torch.linalg.vector_norm(grad, dim=-1),
        iterations=iterations,
        converged=status == int(Status.CONVERGED),
        stable=stable & ~failed,
        min_eigenvalue=min_eig,
        status=status,
        actuation=u,
    )


def uses_fused_kernel(scene: Scene, opts: SolverOptions) -> bool:
    """Whether :attr:`SolverOptions.backend` selects the fused kernel for this scene and these options."""
    if opts.backend == "torch":
        return False
    reason = (fused if scene.planar else fused_spatial).supports(scene)
    cpu = torch.device(opts.device).type == "cpu"
    if opts.backend == "fused":
        if reason is not None or not cpu:
            raise ValueError(f"backend='fused' does not cover this solve: {reason or 'a CUDA device'}")
        return fused.available()
    if (
        reason is None
        and scene.planar
        and fused.dense_form(scene)
        and scene.n_joints > fused.DENSE_JOINTS_MAX
    ):
        return False  # the kernel's dense O(N³) system loses to the O(N) semiseparable sweeps here
    return reason is None and cpu and opts.dtype == torch.float64 and fused.available()


def _solve_fused(scene: Scene, u: Tensor, theta0: Tensor | None, opts: SolverOptions) -> Equilibrium:
    res = fused.solve_fused(scene, u, theta0, opts)

    def tensor(x: np.ndarray) -> Tensor:
        t = torch.from_numpy(x)
        return (
            t
            if t.dtype == torch.float64 and u.device.type == "cpu" and opts.dtype == t.dtype
            else t.to(dtype=opts.dtype if t.is_floating_point() else t.dtype, device=u.device)
        )

    # numpy on the kernel's arrays, then tensors sharing their memory (small batches pay per operation)
    stable = (res.min_eigenvalue > opts.stability_tol) & (res.status != int(Status.FAILED))
    return Equilibrium(
        theta=tensor(res.theta).reshape(u.shape[0], scene.n_joints, scene.dof),
        frames=tensor(res.frames),
        positions=tensor(res.positions),
        tangents=tensor(res.tangents),
        energy=tensor(res.energy * scene.energy_scale),
        residual=tensor(res.residual),
        iterations=tensor(res.iterations),
        converged=tensor(res.status == int(Status.CONVERGED)),
        stable=tensor(stable),
        min_eigenvalue=tensor(res.min_eigenvalue),
        status=tensor(res.status),
        actuation=u,
    )


def _solve_fused_spatial(scene: Scene, u: Tensor, theta0: Tensor | None, opts: SolverOptions) -> Equilibrium:
    res = fused_spatial.solve_fused(scene, u, theta0, opts)

    def tensor(x: np.ndarray) -> Tensor:
        t = torch.from_numpy(x)
        return t.to(dtype=opts.dtype if t.is_floating_point() else t.dtype, device=u.device)

    status = tensor(res.status)
    min_eig = tensor(res.min_eigenvalue)
    return Equilibrium(
        theta=tensor(res.theta).reshape(u.shape[0], scene.n_joints, scene.dof),
        frames=tensor(res.frames),
        positions=tensor(res.points * scene.length),
        tangents=tensor(np.ascontiguousarray(res.frames[..., 2])),
        energy=tensor(res.energy) * scene.energy_scale,
        residual=tensor(res.residual),
        iterations=tensor(res.iterations),
        converged=status == int(Status.CONVERGED),
        stable=(min_eig > opts.stability_tol) & (status != int(Status.FAILED)),
        min_eigenvalue=min_eig,
        status=status,
        actuation=u,
    )


def solve(
    scene: Scene,
    u: Tensor | np.ndarray | Any,
    *,
    theta0: Tensor | np.ndarray | None = None,
    options: SolverOptions | None = None,
    **overrides: Any,
) -> Equilibrium:
    """Static equilibria of ``scene`` for actuations ``u (B, actuation_dim)``.

    Args:
        scene: the scene.
        u: actuation batch (SI), or a single actuation ``(actuation_dim,)``.
        theta0: warm start ``(B, N, d)``; solves directly from it instead of the default branch rule.
        options: :class:`SolverOptions`; keyword ``overrides`` replace individual fields.

    Returns:
        :class:`Equilibrium` with per-sample status flags. No sample is reported converged unless it
        satisfies the tolerance with a positive-definite Hessian; non-finite states are FAILED.
    """
    if options is None:
        options = SolverOptions(**overrides)
    elif overrides:
        options = SolverOptions(
            **{**{f.name: getattr(options, f.name) for f in fields(options)}, **overrides}
        )
    ut = scene.check_actuation(u, dtype=options.dtype, device=options.device)
    th0 = None
    if theta0 is not None:
        th0 = torch.as_tensor(theta0).to(dtype=options.dtype, device=options.device)
        if th0.ndim == 2 and scene.dof == 1:
            th0 = th0[..., None]
        if th0.shape != (ut.shape[0], scene.n_joints, scene.dof):
            raise ValueError(
                f"theta0 must have shape ({ut.shape[0]}, {scene.n_joints}, {scene.dof}), "
                f"got {tuple(th0.shape)}"
            )
        if not bool(torch.isfinite(th0).all()):
            raise ValueError("theta0 must be finite")
    if ut.shape[0] == 0:
        raise ValueError("actuation batch is empty")
    if uses_fused_kernel(scene, options):
        return (_solve_fused if scene.planar else _solve_fused_spatial)(scene, ut, th0, options)
    chunk = options.chunk_size or auto_chunk(scene)
    parts = []
    for start in range(0, ut.shape[0], chunk):
        sl = slice(start, start + chunk)
        parts.append(_solve_chunk(scene, ut[sl], None if th0 is None else th0[sl], options))
    return Equilibrium.concatenate(parts)
