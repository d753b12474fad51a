"""Batched implicit time integration of the PRB chain: :func:`simulate` → :class:`Motion`.

Equations of motion (d'Alembert, docs/physics.md §8): ``M(θ) θ̈ + c(θ, θ̇) + C(θ) θ̇ + ∇U(θ, u(t)) = 0`` with
``M`` the chain's mass matrix, ``c`` its Coriolis and centrifugal terms, ``C = τ K + C_f`` Kelvin–Voigt
joint damping (retardation time ``τ``, ``K`` the joint stiffness) plus viscous fluid drag, and ``U`` the
statics' energy (:meth:`~morphnet.physics.scene.Scene.evaluate`).

Integrator: the implicit midpoint rule on ``(θ, θ̇)``: with ``θ_m = (θ_n + θ_{n+1})/2``,
``θ̇_m = (θ_{n+1} − θ_n)/h`` and ``θ̇_{n+1} = 2 θ̇_m − θ̇_n``, the residual
``R = M(θ_m)(θ̇_{n+1} − θ̇_n)/h + c(θ_m, θ̇_m) + C θ̇_m + ∇U(θ_m, u(t_n + h/2))`` vanishes. It is A-stable,
symmetric, second order, and conserves ``½θ̇ᵀMθ̇ + U`` exactly for constant ``M`` and quadratic ``U``
(undamped). Each step is a Newton solve in ``θ_{n+1}``. Spatial chains: from a predictor chosen per sample
(the Taylor series to ``O(h⁴)`` or the quadratic extrapolation of the positions, whichever predicted the
last step the better), with the exact matrix ``2 ∂R/∂θ_{n+1}`` (the gyroscopic and configuration
derivatives of ``M θ̈ + c`` included: :func:`~morphnet.dynamics.inertia.newton_generators`, an unsymmetric
semiseparable matrix eliminated in O(N)). Planar chains: from ``θ_n + hθ̇_n + ½h²θ̈_{n−½}``, with
``4M/h² + 2C/h + H`` (the statics' O(N) structured Hessian with the mass and drag generators stacked onto
it, solved by the same O(N) sweep; the planar kernel's matrix is exact). A step that
does not converge (iterations, an indefinite matrix or a non-finite value) is redone as two half steps; if
those fail too the sample is flagged :attr:`MotionStatus.FAILED` and frozen while the others go on.

Adaptive steps (:attr:`SimulationOptions.adaptive`): per sample, the local error estimated from the third
divided difference of the positions, the standard step controller, steps landing on the kept times
(:func:`_adaptive`; docs/physics.md §8.3).

Planar scenes on the CPU run by default in the fused kernel of :mod:`morphnet.dynamics.fused` (the same
residual with the exact Newton matrix, one compiled loop per sample), spatial ones in that of
:mod:`morphnet.dynamics.fused_spatial` (this algorithm, compiled; :attr:`SimulationOptions.backend`). Each
sample iterates on its own, so its motion never depends on the batch.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any

import numpy as np
import torch
from torch import Tensor

from morphnet.dynamics import fused, fused_spatial
from morphnet.dynamics.actuation import Profile
from morphnet.dynamics.inertia import (
    Lumped,
    generators,
    inertial_force,
    kinetic_energy,
    lumped,
    motion,
    newton_generators,
)
from morphnet.physics.hessian import (
    ChainHessian,
    DenseHessian,
    SemiseparableHessian,
    UnsymmetricSemiseparable,
    one_thread,
    scalar_semiseparable_solve,
)
from morphnet.physics.scene import Scene

__all__ = [
    "BLOOD_VISCOSITY",
    "WATER_VISCOSITY",
    "Damping",
    "Motion",
    "MotionStatus",
    "SimulationOptions",
    "drag_coefficient",
    "simulate",
]

WATER_VISCOSITY = 1.0e-3
"""Dynamic viscosity of water at 20 °C (Pa·s)."""
BLOOD_VISCOSITY = 3.5e-3
"""Dynamic viscosity of whole blood at 37 °C at high shear rates (Pa·s; blood is shear-thinning)."""


def drag_coefficient(viscosity: float, length: float, diameter: float) -> float:
    """Normal drag per unit length (N·s/m²) of a slender cylinder in a viscous fluid, resistive-force
    theory: ``c = 4πμ / (ln(L/d) + ½)``."""
    return 4 * math.pi * viscosity / (math.log(length / diameter) + 0.5)


@dataclass(frozen=True)
class Damping:
    """Damping of the motion.

    Attributes:
        retardation: Kelvin–Voigt retardation time ``τ = η/E`` (s) of the material (``η`` its viscosity):
            joint damping ``τ K``, so mode ``n`` of frequency ``ω_n`` has damping ratio ``ζ_n = τ ω_n / 2``
            (:meth:`from_ratio`).
        viscosity: dynamic viscosity of the surrounding fluid (Pa·s; :data:`WATER_VISCOSITY`,
            :data:`BLOOD_VISCOSITY`), 0 = none: viscous drag ``c v`` per unit length on every link with
            ``c`` from :func:`drag_coefficient` (isotropic: the tangential part, half as large in the
            slender-body theory, is second order in the deflection of a cantilever).
        drag: drag per unit length (N·s/m²) given directly instead of ``viscosity``.
    """

    retardation: float = 0.0
    viscosity: float = 0.0
    drag: float | None = None

    def __post_init__(self) -> None:
        for name in ("retardation", "viscosity", "drag"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v >= 0):
                raise ValueError(f"damping.{name} must be finite and non-negative, got {v!r}")

    @classmethod
    def from_ratio(cls, ratio: float, frequency: float, **kw: Any) -> Damping:
        """Kelvin–Voigt damping with damping ratio ``ratio`` at ``frequency`` (Hz): ``τ = 2ζ/ω``."""
        if not (math.isfinite(ratio) and ratio >= 0):
            raise ValueError(f"damping ratio must be finite and non-negative, got {ratio!r}")
        if not (math.isfinite(frequency) and frequency > 0):
            raise ValueError(f"damping frequency must be positive, got {frequency!r}")
        return cls(retardation=2 * ratio / (2 * math.pi * frequency), **kw)

    def drag_per_length(self, scene: Scene) -> float:
        if self.drag is not None:
            return float(self.drag)
        if self.viscosity == 0:
            return 0.0
        d = scene.robot.outer_diameter
        if d is None:
            raise ValueError("damping.viscosity needs Robot.outer_diameter (or give damping.drag)")
        return drag_coefficient(self.viscosity, scene.length, d)


@dataclass(frozen=True)
class SimulationOptions:
    """Knobs of :func:`simulate`.

    Attributes:
        dt: time step (s), chosen for accuracy (no stability limit).
        duration: simulated time (s), a whole number of steps.
        save_every: keep every this many steps (and the start).
        tol: Newton converged when the largest joint correction, or the error left after it (estimated from
            the contraction ``ρ`` of the last two corrections as ``ρ/(1 − ρ)`` times the correction; ``ρ²``
            times it for two exact-Newton corrections in the quadratic regime,
            :data:`~morphnet.dynamics.fused.QUADRATIC_RHO`), is below this (rad).
        max_iter: Newton iterations per step before it is halved.
        refresh: the Newton matrix's reuse (1: full Newton, a new matrix every iteration). Planar chains
            rebuild it every this many iterations (the chord method: each further iteration a gradient and a
            solve only). Spatial chains keep each sample's matrix from step to step and rebuild it when none
            is held (the first step, a halved step's halves, adaptive attempts), after this many iterations
            of one step with it, and when two corrections with it contracted by more than
            :data:`~morphnet.dynamics.fused_spatial.CHORD_RHO` (within the step, or at the end of the last).
        strategies: Morse strategies labelled at every kept sample (:func:`morphnet.morphology.describe`).
        dtype, device: working precision and device.
        backend: ``"torch"`` (the batched reference path), ``"fused"`` (the per-sample compiled kernels of
            :mod:`morphnet.dynamics.fused` and :mod:`morphnet.dynamics.fused_spatial`: the scenes the statics
            kernels cover, CPU) or ``"auto"``: fused for CPU float64 simulations of a covered scene (planar
            with an EPM: up to :data:`~morphnet.dynamics.fused.JOINTS_MAX` joints) when numba is importable,
            else torch.
        adaptive: error-controlled time steps (docs/physics.md §8.3): each sample chooses its own steps,
            ``dt`` the first one tried and the kept times those of the fixed step (every ``save_every·dt``),
            stepped onto exactly. A step is accepted when its estimated local error in the joint angles is
            within ``atol + rtol·|θ|`` at every joint, the next one sized by the standard controller; a step
            that would have to shrink below ``h_min`` fails the sample.
        rtol, atol: relative and absolute tolerance of a step's local error in the joint angles (rad).
        h_min, h_max: smallest and largest step (s) of the adaptive mode (``h_max`` None: the kept times'
            spacing bounds it).
    """

    dt: float = 1e-3
    duration: float = 1.0
    save_every: int = 1
    tol: float = 1e-9
    max_iter: int = 16
    refresh: int = 4
    strategies: tuple[str, ...] = ("initial",)
    dtype: torch.dtype = torch.float64
    device: str | torch.device = "cpu"
    backend: str = "auto"
    adaptive: bool = False
    rtol: float = 1e-3
    atol: float = 1e-6
    h_min: float = 1e-9
    h_max: float | None = None

    def __post_init__(self) -> None:
        if self.backend not in ("auto", "torch", "fused"):
            raise ValueError(f"backend must be one of ('auto', 'torch', 'fused'), got {self.backend!r}")
        for name in ("dt", "duration", "tol"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive finite number, got {v!r}")
        steps = self.duration / self.dt
        if abs(steps - round(steps)) > 1e-9 * max(1.0, steps) or round(steps) < 1:
            raise ValueError(
                f"duration = {self.duration!r} s is not a whole number of time steps dt = {self.dt!r} s"
            )
        for name in ("save_every", "max_iter", "refresh"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
        object.__setattr__(self, "strategies", tuple(self.strategies))
        if not isinstance(self.adaptive, bool):
            raise ValueError(f"adaptive must be a bool, got {self.adaptive!r}")
        for name in ("rtol", "h_min") + (("h_max",) if self.h_max is not None else ()):
            v = getattr(self, name)
            if isinstance(v, bool) or not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive finite number, got {v!r}")
        if isinstance(self.atol, bool) or not (
            isinstance(self.atol, int | float) and math.isfinite(self.atol) and self.atol >= 0
        ):
            raise ValueError(f"atol must be a non-negative finite number, got {self.atol!r}")
        if self.h_max is not None and self.h_min > self.h_max:
            raise ValueError(f"h_min = {self.h_min!r} s exceeds h_max = {self.h_max!r} s")
        if self.adaptive and self.h_min > self.save_every * self.dt:
            raise ValueError(
                f"h_min = {self.h_min!r} s exceeds the kept times' spacing save_every·dt = "
                f"{self.save_every * self.dt!r} s"
            )

    @property
    def steps(self) -> int:
        return round(self.duration / self.dt)

    def kept_steps(self) -> np.ndarray:
        """The steps (of ``dt``) after which a state is kept: every ``save_every``-th and the last."""
        k = np.arange(1, self.steps + 1)
        return k[(k % self.save_every == 0) | (k == self.steps)]


class MotionStatus(IntEnum):
    """Per-sample, per-time outcome."""

    OK = 0
    """Every step up to this sample converged at the full step."""
    HALVED = 1
    """A step up to this sample converged only as two half steps (adaptive: a step's Newton iteration failed
    and it converged at a shorter step)."""
    FAILED = 2
    """A step failed at half the step too (adaptive: it would have to be shorter than ``h_min``): the state is
    frozen at the last good one."""


@dataclass
class Motion:
    """A batch of motions; every field is per sample and per kept time (first two axes), SI units.

    Attributes:
        times: kept times ``(T,)`` (s).
        theta, rate: joint coordinates and rates ``(B, T, N, d)``.
        positions: link end points ``(B, T, N + 2, 3)`` (m); tangents ``(B, T, N + 1, 3)``.
        kinetic, elastic, potential: kinetic, elastic and load energies ``(B, T)`` (J).
        actuation: ``(B, T, n_u)``.
        counts: Morse count per strategy ``{strategy: (B, T)}``.
        iterations: Newton iterations spent since the previous kept sample ``(B, T)``.
        status: :class:`MotionStatus` ``(B, T)`` (worst so far).
        accepted, rejected: adaptive steps accepted and rejected since the previous kept sample ``(B, T)``
            (None at a fixed step).
    """

    times: Tensor
    theta: Tensor
    rate: Tensor
    positions: Tensor
    tangents: Tensor
    kinetic: Tensor
    elastic: Tensor
    potential: Tensor
    actuation: Tensor
    counts: dict[str, Tensor]
    iterations: Tensor
    status: Tensor

    steps: int = 0
    """Time steps integrated (adaptive: the most accepted steps of a sample)."""
    accepted: Tensor | None = None
    rejected: Tensor | None = None

    @property
    def energy(self) -> Tensor:
        """Total mechanical energy ``(B, T)`` (J)."""
        return self.kinetic + self.elastic + self.potential

    def changed(self, strategy: str) -> Tensor:
        """Whether the count of ``strategy`` differs from the previous kept sample ``(B, T)`` (False at 0)."""
        c = self.counts[strategy]
        return torch.cat((torch.zeros_like(c[:, :1], dtype=torch.bool), c[:, 1:] != c[:, :-1]), 1)

    def change_times(self, strategy: str) -> list[np.ndarray]:
        """Per sample, the kept times (s) at which the count of ``strategy`` changes."""
        ch = self.changed(strategy)
        t = self.times.numpy()
        return [t[row.numpy()] for row in ch]

    def summary(self) -> dict[str, float]:
        last = self.status[:, -1]
        n = max(int(last.numel()), 1)
        return {
            "samples": float(last.numel()),
            "failed_rate": float((last == MotionStatus.FAILED).sum()) / n,
            "halved_rate": float((last == MotionStatus.HALVED).sum()) / n,
            "mean_iterations_per_step": self._per_step(self.iterations),
            "mean_steps": float(self.accepted.sum(1).double().mean())
            if self.accepted is not None
            else float(self.steps),
            "mean_rejected": float(self.rejected.sum(1).double().mean())
            if self.rejected is not None
            else 0.0,
        }

    def _per_step(self, x: Tensor) -> float:
        """``x`` summed over the kept times, per step, averaged over the samples."""
        if self.accepted is not None:
            return float((x.sum(1).double() / self.accepted.sum(1).clamp(min=1)).mean())
        return float(x.double().sum(1).mean()) / self.steps if self.steps else 0.0


@dataclass
class _Stepper:
    """One scene's constants for the midpoint steps."""

    scene: Scene
    profile: Profile
    opts: SimulationOptions
    damping: Damping
    elements: Lumped = field(init=False)
    el: dict[str, Tensor] = field(init=False)
    kv: Tensor = field(init=False)
    drag: bool = field(init=False)

    def __post_init__(self) -> None:
        drag = self.damping.drag_per_length(self.scene)
        self.elements = lumped(self.scene, drag)
        self.el = self.elements.tensors(self.opts.dtype, self.opts.device)
        c = self.scene.tensors(self.opts.dtype, torch.device(self.opts.device))
        self.chain, self.stiffness, self.rest = c.chain, c.stiffness, c.rest
        self.kv = self.damping.retardation * c.stiffness
        self.drag = drag > 0

    def actuation(self, t: Tensor, index: Tensor) -> Tensor:
        u = self.profile(t, index)
        if u.shape[-1] != self.scene.actuation_dim:
            raise ValueError(
                f"actuation profile gives {u.shape[-1]} values, the scene has {self.scene.actuation_dim} "
                f"{self.scene.actuation_names}"
            )
        if not bool(torch.isfinite(u).all()):
            raise ValueError("actuation profile is not finite")
        return u

    def newton_matrix(self, pose: Any, hess: Any, rate: Tensor, accel: Tensor, h: Tensor) -> Any:
        """``2 ∂R/∂θ_{n+1}`` at the midpoint ``pose`` with rates ``rate`` and accelerations ``accel``
        ``(b, N, d)``, steps ``h (b,)``, as one structured operator: for spatial chains the exact Jacobian
        (:func:`~morphnet.dynamics.inertia.newton_generators` and the loads' Hessian,
        :class:`~morphnet.physics.hessian.UnsymmetricSemiseparable`; dense where the loads' Hessian is), for
        planar ones ``4M/h² + (2/h)C + H``."""
        el = self.el
        ca, cv = 4.0 / (h * h), 2.0 / h
        b = h.shape[0]
        kv = (cv[:, None] * self.kv).reshape(rate.shape)
        if not self.chain.planar:
            diag, g, v, p, q = newton_generators(self.chain, pose, el, rate, accel, h, self.drag)
            diag = diag + torch.diag_embed(kv)
            if isinstance(hess, SemiseparableHessian):
                hg, hf = hess.left, hess.right
                r = hg.shape[-2]
                if torch.equal(hg, g[..., :r, :]):
                    upper = (g, torch.cat((v[..., :r, :] + hf, v[..., r:, :]), -2))
                else:
                    upper = (torch.cat((g, hg), -2), torch.cat((v, hf), -2))
                lower = (torch.cat((hf, p), -2), torch.cat((hg, q), -2))
                return UnsymmetricSemiseparable(hess.diag + diag, upper, lower)
            return UnsymmetricSemiseparable(diag, (g, v), (p, q)).dense() + hess.dense()
        weight = ca[:, None] * el["mass"] + (cv[:, None] * el["drag"] if self.drag else 0.0)
        spin = ca[:, None] * el["transverse"] + (cv[:, None] * el["spin_drag"] if self.drag else 0.0)
        axial = ca[:, None] * el["axial"]
        mdiag, g, f = generators(self.chain, pose, el, weight, spin, axial)
        n = mdiag.shape[1]
        mdiag = mdiag + torch.diag_embed(kv)
        if isinstance(hess, ChainHessian):
            hd = (hess.diagonal + hess.s)[..., None, None].expand(b, n, 1, 1)
            hess = SemiseparableHessian(hd, torch.ones_like(hess.s)[..., None, None], hess.s[..., None, None])
        if isinstance(hess, SemiseparableHessian):
            return _stacked(hess.diag + mdiag, (hess.left, hess.right), (g, f))
        return DenseHessian(hess.dense() + SemiseparableHessian(mdiag, g, f).dense())

    def step(
        self,
        theta: Tensor,
        rate: Tensor,
        accel: Tensor,
        t: Tensor,
        h: Tensor,
        index: Tensor,
        prev: Tensor | None = None,
        mode: Tensor | None = None,
        held: _Held | None = None,
    ) -> tuple[Tensor, ...]:
        """One midpoint step of samples ``index``: ``(θ_{n+1}, θ̇_{n+1}, θ̈, converged, iterations, mode)``
        with ``θ̈ = (θ̇_{n+1} − θ̇_n)/h`` the step's mean acceleration. The predictor is
        ``θ_n + hθ̇_n + ½h² accel``, or, given the acceleration of the step before ``prev`` and a per-sample
        ``mode``, the O(h⁴) Taylor series ``θ_n + hθ̇_n + h²(½a + 5/12 (a − prev))`` (mode 0) or the quadratic
        extrapolation of the positions ``θ_n + hθ̇_n + ½h² prev`` (mode 1; docs/physics.md §8.3); the
        returned ``mode`` is the one whose prediction was the closer to the converged step.

        Spatial chains rebuild the Newton matrix per sample by the rule of
        :attr:`SimulationOptions.refresh`, starting from the matrices ``held`` of the samples' last steps
        (updated in place; none: every sample builds one first); planar ones every ``refresh`` iterations."""
        scene, opts = self.scene, self.opts
        b = theta.shape[0]
        flat = (b, -1)
        hb = h[:, None, None]
        u = scene.internal_actuation(self.actuation(t + 0.5 * h, index))
        base = theta + hb * rate
        if prev is None or mode is None:
            x = base + 0.5 * hb * hb * accel
            taylor = extrap = x
        else:
            taylor = base + hb * hb * (0.5 * accel + (5.0 / 12.0) * (accel - prev))
            extrap = base + 0.5 * hb * hb * prev
            x = torch.where((mode == 0)[:, None, None], taylor, extrap)
        converged = torch.zeros(b, dtype=torch.bool, device=theta.device)
        stopped = converged.clone()  # converged or failed: each sample iterates on its own
        iterations = torch.zeros(b, dtype=torch.int64, device=theta.device)
        carry = not self.chain.planar
        held = (held if held is not None else _Held(None, torch.zeros_like(converged))) if carry else None
        op: Any = held.op if held is not None else None
        valid = held.valid.clone() if held is not None else converged.clone()
        since = iterations.clone()  # iterations of this step with the sample's current matrix
        last = torch.zeros_like(h)  # the previous correction's size
        rho = torch.zeros_like(h)  # the contraction of the last two corrections
        was_fresh = torch.zeros_like(converged)  # the last correction's matrix was built at its iterate
        for k in range(opts.max_iter):
            mid = 0.5 * (theta + x)
            vel = (x - theta) / hb
            acc = 2.0 * (vel - rate) / hb
            pose = self.chain.pose(mid)
            active = ~stopped
            if carry:
                chord = (since < opts.refresh) & ~((since >= 2) & (rho > fused_spatial.CHORD_RHO))
                fresh = active & ~(valid & chord & (opts.refresh > 1))
            else:
                fresh = torch.full_like(active, k % opts.refresh == 0)
            refresh = bool(fresh.any())
            _, grad, hess = scene.evaluate(mid, u, order=2 if refresh else 1, pose=pose)
            assert grad is not None
            residual = inertial_force(self.chain, pose, self.el, vel, acc, self.drag) + grad
            residual = residual + self.kv * vel.reshape(flat)
            if refresh:
                new_op = self.newton_matrix(pose, hess, vel, acc, h)
                op = new_op if op is None or not carry else _where(fresh, new_op, op)
            if isinstance(op, UnsymmetricSemiseparable):
                delta, pd = op.solve(-2.0 * residual)
            elif isinstance(op, Tensor):
                delta, pd = _dense_solve(op, -2.0 * residual)
            elif isinstance(op, SemiseparableHessian) and op.diag.shape[-1] == 1:
                delta, pd = scalar_semiseparable_solve(
                    op.diag[..., 0, 0], op.left[..., 0], op.right[..., 0], -2.0 * residual
                )
            else:
                zero = torch.zeros_like(h)
                delta, pd = op.solve_shifted(-2.0 * residual, zero, torch.ones_like(self.stiffness))
            delta = delta.reshape(theta.shape)
            ok = pd & torch.isfinite(delta).all(-1).all(-1)
            x = torch.where((active & ok)[:, None, None], x + delta, x)
            iterations = iterations + active.long()
            valid = torch.where(fresh, pd, valid)
            since = torch.where(fresh, 0, since) + active.long()
            size = delta.abs().amax((-1, -2))
            step_rho = torch.where(last > 0, size / torch.where(last > 0, last, 1.0), 1.0)
            # quadratic regime of exact-Newton corrections (exact: the spatial matrix; not this planar one)
            newton = fresh & was_fresh & (step_rho < fused.QUADRATIC_RHO) & carry
            was_fresh = torch.where(active, fresh, was_fresh)
            left_small = torch.where(
                newton, step_rho * step_rho * size < opts.tol, step_rho * size < opts.tol * (1 - step_rho)
            )
            small = (size < opts.tol) | ((step_rho < 1) & left_small)
            rho = torch.where(active, step_rho, rho)
            last = torch.where(active, size, last)
            converged = converged | (active & ok & small)
            stopped = stopped | converged | (active & ~ok)
            if bool(stopped.all()):
                break
        if held is not None:  # the next step's matrices
            held.op = op
            held.valid = valid & converged & ~((since >= 2) & (rho > fused_spatial.CHORD_RHO))
        vel = (x - theta) / hb
        closer = (taylor - x).abs().amax((-1, -2)) <= (extrap - x).abs().amax((-1, -2))
        new_mode = torch.where(closer, 0, 1)
        return x, 2.0 * vel - rate, 2.0 * (vel - rate) / hb, converged, iterations, new_mode

    def energies(
        self, theta: Tensor, rate: Tensor, t: Tensor, index: Tensor
    ) -> tuple[Tensor, Tensor, Tensor]:
        """Kinetic, elastic and load energies ``(b,)`` (units of the scene's energy scale)."""
        u = self.scene.internal_actuation(self.actuation(t, index))
        pose = self.chain.pose(theta)
        total = self.scene.evaluate(theta, u, order=0, pose=pose)[0]
        x = theta.reshape(theta.shape[0], -1) - self.rest
        elastic = 0.5 * (self.stiffness * x * x).sum(-1)
        mo = motion(self.chain, pose, self.el, rate, torch.zeros_like(rate))
        return kinetic_energy(pose, self.el, mo), elastic, total - elastic


@dataclass
class _Held:
    """The spatial samples' Newton matrices kept from step to step: ``op`` (an
    :class:`~morphnet.physics.hessian.UnsymmetricSemiseparable` or dense ``(b, n, n)``; None before the
    first) and whether each sample's is current ``valid (b,)``."""

    op: Any
    valid: Tensor

    def take(self, i: Tensor) -> _Held:
        """The samples ``i``' matrices."""
        return _Held(None if self.op is None else _map(self.op, lambda x: x[i]), self.valid[i].clone())

    def put(self, i: Tensor, sub: _Held) -> None:
        """Samples ``i`` take ``sub``'s matrices."""
        if sub.op is not None:
            b = self.valid.shape[0]
            if self.op is None:
                self.op = _map(sub.op, lambda x: x.new_zeros((b, *x.shape[1:])))
            for whole, part in zip(_fields(self.op), _fields(sub.op), strict=True):
                whole[i] = part
        self.valid[i] = sub.valid


def _fields(op: Any) -> list[Tensor]:
    return [op] if isinstance(op, Tensor) else [op.diag, *op.upper, *op.lower]


def _map(op: Any, fn: Callable[[Tensor], Tensor]) -> Any:
    """``op`` with ``fn`` applied to its tensors."""
    if isinstance(op, Tensor):
        return fn(op)
    return UnsymmetricSemiseparable(fn(op.diag), tuple(map(fn, op.upper)), tuple(map(fn, op.lower)))


def _where(mask: Tensor, new: Any, old: Any) -> Any:
    """Per sample ``new``'s matrix where ``mask (b,)``, else ``old``'s."""
    out = [
        torch.where(mask.reshape(-1, *([1] * (a.dim() - 1))), a, c)
        for a, c in zip(_fields(new), _fields(old), strict=True)
    ]
    if isinstance(new, Tensor):
        return out[0]
    return UnsymmetricSemiseparable(out[0], (out[1], out[2]), (out[3], out[4]))


def _dense_solve(a: Tensor, rhs: Tensor) -> tuple[Tensor, Tensor]:
    """``a⁻¹ rhs`` ``(b, n)`` of dense unsymmetric matrices ``a (b, n, n)`` (LU) and whether the symmetric
    part of each is positive definite ``(b,)``."""
    with one_thread():
        _, info = torch.linalg.cholesky_ex(0.5 * (a + a.transpose(-1, -2)))
        lu, piv, _ = torch.linalg.lu_factor_ex(a)
        return torch.linalg.lu_solve(lu, piv, rhs[..., None])[..., 0], info == 0


def _stacked(
    diag: Tensor, first: tuple[Tensor, Tensor], second: tuple[Tensor, Tensor]
) -> SemiseparableHessian:
    """The semiseparable sum of two generator pairs ``(G, F)``: rows concatenated, or, where the first pair's
    row generators are the leading rows of the second's (the Hessian's ``Z_i`` or ``[Z_i; [q_i]× Z_i]``, or
    the planar chain's ones, against the mass matrix's ``[Z_i; [q_i]× Z_i]``), shared — fewer rows, a
    cheaper sweep."""
    (g1, f1), (g2, f2) = first, second
    r = g1.shape[-2]
    if r <= g2.shape[-2] and torch.equal(g1, g2[..., :r, :]):
        return SemiseparableHessian(diag, g2, torch.cat((f2[..., :r, :] + f1, f2[..., r:, :]), -2))
    return SemiseparableHessian(diag, torch.cat((g1, g2), -2), torch.cat((f1, f2), -2))


def _state(x: Tensor | np.ndarray | None, shape: tuple[int, ...], name: str, like: Tensor) -> Tensor | None:
    if x is None:
        return None
    t = torch.as_tensor(np.asarray(x, dtype=float) if not isinstance(x, Tensor) else x).to(like)
    if t.ndim == 2 and shape[-1] == 1:
        t = t[..., None]
    if t.ndim == 2 and t.shape[-1] == shape[-2] * shape[-1]:
        t = t.reshape(t.shape[0], shape[-2], shape[-1])
    if t.ndim != 3 or t.shape[1:] != shape[1:]:
        raise ValueError(f"{name} must have shape (B, {shape[1]}, {shape[2]}), got {tuple(t.shape)}")
    if not bool(torch.isfinite(t).all()):
        raise ValueError(f"{name} must be finite")
    return t


def simulate(
    scene: Scene,
    profile: Profile,
    options: SimulationOptions | None = None,
    damping: Damping | None = None,
    theta0: Tensor | np.ndarray | None = None,
    rate0: Tensor | np.ndarray | None = None,
    batch: int | None = None,
    progress: Any = None,
) -> Motion:
    """Integrate a batch of motions of ``scene`` under the actuation ``profile``.

    Args:
        scene: the scene (its robot needs mass: ``Robot.density`` or ``Magnet.mass``).
        profile: actuation over time (:mod:`morphnet.dynamics.actuation`).
        options: time step, duration and solver knobs.
        damping: Kelvin–Voigt and fluid damping (default none).
        theta0: start joint coordinates ``(B, N, d)``; default the static equilibrium of the actuation at
            ``t = 0`` (:meth:`Scene.solve`, the default branch rule).
        rate0: start joint rates ``(B, N, d)``; default rest.
        batch: number of samples (default that of the profile or of ``theta0``).
        progress: a callable ``progress(steps_done, steps_total)`` called after every kept sample.

    Raises:
        ValueError: bad options, a non-finite or mis-shaped state or actuation, a robot without mass.
    """
    opts = options or SimulationOptions()
    damp = damping or Damping()
    like = torch.zeros((), dtype=opts.dtype, device=opts.device)
    n, d = scene.n_joints, scene.dof
    th0 = _state(theta0, (0, n, d), "theta0", like)
    v0 = _state(rate0, (0, n, d), "rate0", like)
    sizes = {s for s in (batch, profile.batch if profile.batch > 1 else None) if s is not None}
    sizes |= {int(t.shape[0]) for t in (th0, v0) if t is not None and t.shape[0] > 1}
    if len(sizes) > 1:
        raise ValueError(f"batch sizes disagree: {sorted(sizes)} (profile, theta0, rate0, batch)")
    b = sizes.pop() if sizes else 1
    stepper = _Stepper(scene, profile, opts, damp)
    index = torch.arange(b, device=opts.device)
    t = torch.zeros(b, dtype=opts.dtype, device=opts.device)
    if th0 is None:
        u0 = stepper.actuation(t, index)
        th0 = scene.solve(u0, dtype=opts.dtype, device=opts.device).theta.to(like)
    theta = th0.expand(b, n, d).clone()
    rate = (v0 if v0 is not None else torch.zeros_like(theta)).expand(b, n, d).clone()
    accel = torch.zeros_like(theta)
    prev = torch.zeros_like(theta)  # the acceleration of the step before (spatial chains: the predictor's)
    mode = torch.zeros(b, dtype=torch.int64, device=theta.device)  # each sample's next predictor
    status = torch.zeros(b, dtype=torch.int64)
    iters = torch.zeros(b, dtype=torch.int64)
    held = _Held(None, torch.zeros(b, dtype=torch.bool, device=opts.device))  # spatial Newton matrices
    keep: list[tuple[Tensor, ...]] = []

    def record(time: float) -> None:
        kin, ela, pot = stepper.energies(theta, rate, t, index)
        u = stepper.actuation(t, index)
        keep.append(
            (
                torch.tensor(time, dtype=torch.float64),
                theta.clone(),
                rate.clone(),
                kin,
                ela,
                pot,
                u,
                iters.clone(),
                status.clone(),
            )
        )

    fused_path = _kernel(scene).selected(scene, opts)
    if opts.adaptive:
        attempt = (_fused_attempt if fused_path else _torch_attempt)(stepper)
        out = _adaptive(stepper, attempt, theta, rate, progress)
        extra = {
            key: torch.cat((torch.zeros(b, 1, dtype=torch.int64), out[key]), 1)
            for key in ("accepted", "rejected")
        }
        cols = _columns(stepper, theta, rate, out)
        return _assemble(scene, cols, opts, steps=int(extra["accepted"].sum(1).max()), **extra)
    if fused_path:
        out = _kernel(scene).run_fused(
            scene, opts, stepper.elements, stepper.kv, stepper.actuation, theta, rate, progress
        )
        out = {key: torch.from_numpy(val) for key, val in out.items()}
        out["time"] = out.pop("done").double() * float(opts.dt)
        energies = None if scene.planar else fused_spatial.energies_fused(scene, stepper.elements)
        return _assemble(scene, _columns(stepper, theta, rate, out, energies), opts)
    record(0.0)
    h_full = float(opts.dt)
    for k in range(1, opts.steps + 1):
        alive = (status != MotionStatus.FAILED).nonzero()[:, 0]
        if alive.numel():
            i = alive
            h = torch.full((i.numel(),), h_full, dtype=opts.dtype, device=opts.device)
            choose = (prev[i], mode[i]) if not scene.planar else (None, None)
            sub = held.take(i)
            x, v, a, ok, it, mode[i] = stepper.step(
                theta[i], rate[i], accel[i], t[i], h, index[i], *choose, held=sub
            )
            held.put(i, sub)  # a halved step's matrices (at h/2) are not kept
            halved = torch.zeros_like(ok)
            bad = (~ok).nonzero()[:, 0]
            if bad.numel():
                j = i[bad]
                hh = h[bad] * 0.5
                x1, v1, a1, ok1, it1, _ = stepper.step(theta[j], rate[j], accel[j], t[j], hh, index[j])
                x2, v2, a2, ok2, it2, _ = stepper.step(x1, v1, a1, t[j] + hh, hh, index[j])
                good = ok1 & ok2
                x[bad], v[bad], a[bad] = x2, v2, a2
                it[bad] += it1 + it2
                ok[bad] = good
                halved[bad] = True
                st = status[j]
                status[j] = torch.where(
                    good,
                    torch.maximum(st, torch.tensor(int(MotionStatus.HALVED))),
                    torch.tensor(int(MotionStatus.FAILED)),
                )
            upd = i[ok]
            prev[upd] = torch.where(halved[ok][:, None, None], a[ok], accel[upd])
            theta[upd], rate[upd], accel[upd] = x[ok], v[ok], a[ok]
            t[upd] = k * h_full
            iters[i] += it
        if k % opts.save_every == 0 or k == opts.steps:
            record(k * h_full)
            iters.zero_()
            if progress is not None:
                progress(k, opts.steps)
    cols = list(zip(*keep, strict=True))
    return _assemble(scene, [torch.stack(cols[0])] + [torch.stack(c, 1) for c in cols[1:]], opts)


def _kernel(scene: Scene) -> Any:
    """The fused kernel's module for ``scene``'s chain: planar or spatial."""
    return fused if scene.planar else fused_spatial


def _columns(
    stepper: _Stepper, theta: Tensor, rate: Tensor, out: dict[str, Tensor], energies: Any = None
) -> list[Tensor]:
    """The kept columns of :func:`_assemble` from the start ``theta, rate (B, N, d)`` and the kept states
    after it ``out``: ``theta``, ``rate`` ``(B, T − 1, …)``, ``iterations``, ``status`` and ``time`` (of the
    state: frozen at a failure) ``(B, T − 1)``; the energies and actuations of every kept state at once
    (``energies(θ, θ̇, u_internal)``: a kernel's, else :meth:`_Stepper.energies`)."""
    opts = stepper.opts
    b, n, d = theta.shape
    like = theta

    def joined(start: Tensor, key: str) -> Tensor:
        return torch.cat((start[:, None], out[key].to(like).reshape(b, -1, n, d)), 1)

    th, rt = joined(theta, "theta"), joined(rate, "rate")
    tt = th.shape[1]
    times = torch.tensor([0.0] + [float(k * float(opts.dt)) for k in opts.kept_steps()], dtype=torch.float64)
    t = torch.cat((torch.zeros(b, 1, dtype=torch.float64), out["time"].double()), 1).to(like).reshape(-1)
    index = torch.arange(b, device=like.device).repeat_interleave(tt)
    flat_th, flat_rt = th.reshape(b * tt, n, d), rt.reshape(b * tt, n, d)
    u = stepper.actuation(t, index)
    if energies is None:
        parts = stepper.energies(flat_th, flat_rt, t, index)
    else:
        parts = energies(flat_th, flat_rt, stepper.scene.internal_actuation(u))
    kin, ela, pot = (e.reshape(b, tt) for e in parts)
    u = u.reshape(b, tt, -1)
    zeros = torch.zeros(b, 1, dtype=torch.int64)
    iters = torch.cat((zeros, out["iterations"]), 1)
    status = torch.cat((zeros, out["status"]), 1)
    return [times, th, rt, kin, ela, pot, u, iters, status]


Attempt = Callable[[np.ndarray, ...], tuple[np.ndarray, ...]]
"""One midpoint step of a batch, each sample at its own step: ``(θ, θ̇, θ̈_prev, t, h, index) → (θ_{n+1},
θ̇_{n+1}, θ̈, converged, iterations)``, states ``(b, N·d)`` float64, ``t, h (b,)`` (:func:`_torch_attempt`,
:func:`_fused_attempt`); the predictor ``θ + h θ̇ + ½h² θ̈_prev``."""


def _torch_attempt(stepper: _Stepper) -> Attempt:
    """:meth:`_Stepper.step` on numpy states."""
    opts = stepper.opts
    n, d = stepper.scene.n_joints, stepper.scene.dof

    def attempt(*args: np.ndarray) -> tuple[np.ndarray, ...]:
        th, v, a, t, h, index = (torch.from_numpy(x).to(opts.device) for x in args)
        b = th.shape[0]
        th, v, a = (x.to(opts.dtype).reshape(b, n, d) for x in (th, v, a))
        x, vo, ao, ok, it, _ = stepper.step(th, v, a, t.to(opts.dtype), h.to(opts.dtype), index)
        return (*(y.reshape(b, -1).double().cpu().numpy() for y in (x, vo, ao)), ok.cpu().numpy(),
                it.cpu().numpy())  # fmt: skip

    return attempt


def _fused_attempt(stepper: _Stepper) -> Attempt:
    """:meth:`_Stepper.step` in the fused kernel of the scene's chain (same residual and stopping rule)."""
    scene = stepper.scene
    kernel = _kernel(scene).attempt_fused(scene, stepper.opts, stepper.elements, stepper.kv)

    def attempt(*args: np.ndarray) -> tuple[np.ndarray, ...]:
        th, v, a, t, h, index = args
        mid = torch.from_numpy(t + 0.5 * h)  # as the torch path rounds it
        u = scene.internal_actuation(stepper.actuation(mid, torch.from_numpy(index)))
        return kernel(th, v, a, np.ascontiguousarray(u.double().numpy()), h)

    return attempt


SAFETY, FAC_MIN, FAC_MAX = 0.9, 0.2, 5.0
"""The step controller: ``h_new = h·min(FAC_MAX, max(FAC_MIN, SAFETY·err^(−1/3)))``."""


def _adaptive(
    stepper: _Stepper, attempt: Attempt, theta: Tensor, rate: Tensor, progress: Any
) -> dict[str, Tensor]:
    """Error-controlled steps of every sample from ``theta, rate (B, N, d)`` (docs/physics.md §8.3): the kept
    states of :func:`_columns` and, per kept time, the steps ``accepted`` and ``rejected`` since the previous.

    Each round tries one step of every sample still running, at its own ``h`` (cut to land on its next kept
    time). The midpoint rule's local error in ``θ`` is ``h³ θ⃛/12 + O(h⁴)``; ``θ⃛`` is estimated from the
    positions alone, six times the third divided difference of ``θ_{n−2}, θ_{n−1}, θ_n, θ_{n+1}``, from the
    steps' secant slopes ``s_k = (θ_{k+1} − θ_k)/h_k`` (the midpoint velocities: smooth, where the end
    velocities ``θ̇_n`` of unresolved stiff modes ring with a factor near −1 per step):
    ``est = h³/2 · [(s_n − s_{n−1})/(h + h_{n−1}) − (s_{n−1} − s_{n−2})/(h_{n−1} + h_{n−2})]
    / (h + h_{n−1} + h_{n−2})``, of order 3 (``p + 1``, ``p = 2``). Before the first steps the slopes are
    the start rate ``θ̇_0`` (a jump of the acceleration at the start then shows as a large error). The
    controller works on numpy copies of the states (float64, CPU)."""
    opts = stepper.opts
    b = theta.shape[0]
    kept = opts.kept_steps() * float(opts.dt)
    n_out = kept.size
    h_min = float(opts.h_min)
    h_max = float(opts.h_max) if opts.h_max is not None else math.inf

    def flat(x: Tensor) -> np.ndarray:
        return x.detach().reshape(b, -1).double().cpu().numpy().copy()

    th_all, v_all = flat(theta), flat(rate)
    a_all = np.zeros_like(th_all)
    t = np.zeros(b)
    h = np.full(b, min(max(float(opts.dt), h_min), h_max))
    back = np.stack((h, h))  # h_{n−1}, h_{n−2}
    slopes = np.stack((v_all, v_all))  # s_{n−1}, s_{n−2}
    index = np.arange(b)
    nxt = np.zeros(b, dtype=np.int64)
    status = np.zeros(b, dtype=np.int64)
    counts = np.zeros((3, b), dtype=np.int64)  # iterations, accepted, rejected since the last kept time
    out = {
        "theta": np.empty((b, n_out, th_all.shape[1])),
        "rate": np.empty((b, n_out, th_all.shape[1])),
        "time": np.empty((b, n_out)),
        **{
            key: np.zeros((b, n_out), dtype=np.int64)
            for key in ("iterations", "status", "accepted", "rejected")
        },
    }

    def keep(j: np.ndarray) -> None:
        k = nxt[j]
        out["theta"][j, k], out["rate"][j, k], out["time"][j, k] = th_all[j], v_all[j], t[j]
        out["status"][j, k] = status[j]
        for row, key in enumerate(("iterations", "accepted", "rejected")):
            out[key][j, k] = counts[row, j]
        counts[:, j] = 0
        nxt[j] += 1

    reported = 0
    while True:
        i = np.flatnonzero((status != MotionStatus.FAILED) & (nxt < n_out))
        if not i.size:
            break
        target = kept[nxt[i]]
        left = target - t[i]
        hi = np.minimum(h[i], left)
        land = left - hi < h_min  # no step shorter than h_min left before the kept time
        hi = np.where(land, left, hi)
        th = th_all[i]
        x, v, a, ok, it = attempt(th, v_all[i], a_all[i], t[i], hi, index[i])
        hb, h1, h2 = hi[:, None], back[0, i][:, None], back[1, i][:, None]
        s0 = (x - th) / hb
        d3 = ((s0 - slopes[0, i]) / (hb + h1) - (slopes[0, i] - slopes[1, i]) / (h1 + h2)) / (hb + h1 + h2)
        scale = opts.atol + opts.rtol * np.maximum(np.abs(th), np.abs(x))
        with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
            err = np.nan_to_num(np.max(np.abs(0.5 * hb**3 * d3) / scale, axis=1), nan=math.inf)
            fac = np.clip(SAFETY * np.maximum(err, 1e-300) ** (-1.0 / 3.0), FAC_MIN, FAC_MAX)
        good = ok & (err <= 1.0)
        counts[:, i] += np.stack((it, good, ~good))
        # accepted: the next step from the controller, or the uncut one where this one was cut to land
        grown = np.clip(np.where((hi < h[i]) & good, h[i], hi * fac), h_min, h_max)
        shrunk = np.maximum(np.where(ok, hi * np.minimum(fac, 1.0), 0.5 * hi), h_min)
        floor = ~good & (hi <= h_min * (1 + 1e-9))
        halved = np.where(~good & ~ok, np.maximum(status[i], int(MotionStatus.HALVED)), status[i])
        status[i] = np.where(floor, int(MotionStatus.FAILED), halved)
        h[i] = np.where(good, grown, shrunk)
        u = i[good]
        th_all[u], v_all[u], a_all[u] = x[good], v[good], a[good]
        t[u] = np.where(land[good], target[good], t[u] + hi[good])
        back[1, u], back[0, u] = back[0, u], hi[good]
        slopes[1, u], slopes[0, u] = slopes[0, u], s0[good]
        landed = i[good & land]
        if landed.size:
            keep(landed)
        if progress is not None and int(nxt.min()) > reported:
            reported = int(nxt.min())
            progress(int(opts.kept_steps()[reported - 1]), opts.steps)
    for j in np.flatnonzero(status == MotionStatus.FAILED):  # frozen at the last good state
        while nxt[j] < n_out:
            keep(np.array([j]))
    return {key: torch.from_numpy(val) for key, val in out.items()}


def _assemble(
    scene: Scene,
    cols: Sequence[Tensor],
    opts: SimulationOptions,
    steps: int | None = None,
    accepted: Tensor | None = None,
    rejected: Tensor | None = None,
) -> Motion:
    """The :class:`Motion` of the kept columns: times ``(T,)``, then per sample and kept time ``(B, T, …)``:
    θ, θ̇, the kinetic, elastic and load energies, actuation, iterations and status (an adaptive run: its
    ``steps`` and step counts)."""
    from morphnet.morphology.morse import describe

    times = cols[0].to(opts.dtype)
    theta, rate = cols[1], cols[2]
    b, tt = theta.shape[:2]
    es = scene.energy_scale
    kin, ela, pot = (c * es for c in cols[3:6])
    pose = scene.pose(theta.reshape(b * tt, *theta.shape[2:]))
    tangents = pose.tangents
    counts = {s: describe(tangents, s).count.reshape(b, tt) for s in opts.strategies}
    return Motion(
        times=times,
        theta=theta,
        rate=rate,
        positions=(pose.points * scene.length).reshape(b, tt, -1, 3),
        tangents=tangents.reshape(b, tt, -1, 3),
        kinetic=kin,
        elastic=ela,
        potential=pot,
        actuation=cols[6],
        counts=counts,
        iterations=cols[7],
        status=cols[8],
        steps=opts.steps if steps is None else steps,
        accepted=accepted,
        rejected=rejected,
    )
