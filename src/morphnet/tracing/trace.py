"""Quasi-static tracing of equilibria along actuation paths: branches, snap-throughs and pitchforks.

A path is a polyline of actuations ``u_0 … u_{T-1}``; along step ``t`` the actuation is
``u(s) = u_{t-1} + s (u_t − u_{t-1})``, ``s ∈ [0, 1]`` (the path parameter, in steps). The trace follows
the stable equilibrium a slowly driven robot follows.

Algorithm (per path, vectorised over the batch; only paths still inside a step iterate). On a planar scene
the fused kernel covers, in float64 on the CPU, the same rule runs per path as a compiled loop
(:mod:`morphnet.tracing.fused`), which hands pitchforks back to this module's torch code:

* **Start**: the default-rule equilibrium of ``u_0`` (:meth:`Scene.solve`), or a direct solve from
  ``theta0``.
* **Sub-steps**: from the last equilibrium ``(s, θ)`` a trial to ``s + h`` starts at the secant predictor
  through the last two equilibria and is solved by the solver's damped Newton. It is accepted when it
  converges to a stable state, its Newton correction is at most ``max_correction`` (rad, any joint) and
  ``λ_min`` (of the stiffness-scaled Hessian ``Ĥ = K^-½ H K^-½``) did not fall by more than the fraction
  ``max_drop``; otherwise ``h`` is halved. Accepted sub-steps double ``h`` (at most a step). Paths advance
  independently, each at its own step: the trials of every path not waiting for an event run as one batch,
  and paths waiting for an event are located together (once they are 1/16 of those still tracing).
* **Events**: approaching a fold, ``λ_min ∝ √(s_f − s)``; approaching a bifurcation of a symmetric branch,
  ``λ_min ∝ s* − s``. Where ``λ_min < event_eigenvalue`` and the straight line through the last two values
  of ``λ_min²`` vanishes before the next trial ends, the event is located. Its critical mode ``φ`` (the
  eigenvector of ``λ_min``) and the load derivative ``ĝ_s = ∂(K^-½ ∇U)/∂s`` tell the two apart: a
  generic fold has ``φ·ĝ_s ≠ 0``; where the loads have no component along the mode
  (``|φ·ĝ_s| ≤ symmetry_tol (‖ĝ_s‖ + ‖Ĥ_s‖)``, a symmetry) the crossing is a **pitchfork**.

  - *fold*: Newton on the extended system ``{ĝ = 0, Ĥ φ = 0, φ₀·φ = 1}`` in ``(θ, φ, s)`` (Moore–Spence;
    the third derivatives in its Jacobian are differences of ``Ĥ``, the residual is exact), to
    ``event_tol`` in ``s``. The state then leaves the fold along ``±φ``, oriented downhill beyond it
    (``−sign(φ·ĝ_s)``, the solver's tie-break rule), by ``snap_push`` rad (largest joint), and a damped
    descent at the fold's actuation (Newton steps of at most ``snap_max_step`` rad with a line search on
    the energy, never stopping on a saddle) finds the stable equilibrium it falls to: a **snap-through**.
  - *pitchfork*: a safeguarded secant on ``λ`` of the critical mode along the symmetric branch (each
    evaluation a Newton solve with the step restricted to the complement of the critical mode, which keeps
    the symmetry), to ``event_tol``. The state leaves the bifurcation along ``±φ`` with the solver's
    tie-break (the loads give no preference: ``Σ_i φ_i/√K_i > 0``, planar: the tip turns toward +x) and
    the sub-steps continue; a sub-critical pitchfork, whose new branch is far, ends as a jump.
* A trial that cannot be refined below ``min_substep`` without leaving its branch, with no event located,
  is accepted as an unresolved **jump** (logged, ``fold_parameter`` NaN).

Per step the trace keeps the state at ``u_t``, ``λ_min``, whether a snap-through (``jumped``) or a
symmetry-breaking bifurcation happened and where along the step; :attr:`Trace.events` lists every event
with the states just before and after it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from enum import IntEnum
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch import Tensor

from morphnet.morphology import morse
from morphnet.physics import fused
from morphnet.physics.equilibrium import (
    SolverOptions,
    Status,
    newton,
    slope_noise,
    tie_break_sign,
    uses_fused_kernel,
)
from morphnet.physics.hessian import eigh, eigvalsh
from morphnet.tracing import fused as fused_trace
from morphnet.util.options import from_mapping

if TYPE_CHECKING:
    from morphnet.physics.scene import Scene

__all__ = ["Event", "Events", "Trace", "TraceOptions", "trace"]


class Event(IntEnum):
    """Kind of an event along a path."""

    FOLD = 1
    """The branch ends at a fold (``λ_min → 0``, saddle-node); the state snaps through."""
    PITCHFORK = 2
    """Symmetry-breaking bifurcation of a symmetric branch; the state leaves it with the tie-break."""
    JUMP = 3
    """The state left its branch without a located event (refinement stopped at ``min_substep``)."""


@dataclass
class TraceOptions:
    """Knobs of :func:`trace` (all have working defaults; lengths in rad, parameters in steps).

    Attributes:
        tol: Newton tolerance per sub-step (default 1e-10 in float64, 1e-4 in float32).
        max_iter: Newton iterations per sub-step.
        max_correction: largest Newton correction (rad, any joint) of an accepted sub-step.
        max_drop: largest relative fall of ``λ_min`` over an accepted sub-step.
        min_substep: smallest sub-step (fraction of a step).
        max_substeps: sub-step trials per step and path before the step is given up (MAX_ITER).
        event_eigenvalue: ``λ_min`` below which folds and pitchforks are located.
        event_tol: location tolerance of an event (fraction of a step; default 1e-10 in float64,
            1e-4 in float32).
        event_max_iter: iterations of the extended-system Newton and of the secant.
        symmetry_tol: ``|φ·ĝ_s| / (‖ĝ_s‖ + ‖Ĥ_s‖)`` below which a crossing is a pitchfork; also the largest
            force along the critical mode on a symmetric branch.
        snap_push: displacement (rad, largest joint) along the critical mode when leaving a fold.
        pitchfork_push: the same when leaving a pitchfork.
        snap_max_step: largest joint rotation per iteration of the descent after a fold (rad).
        snap_max_iter: iterations of that descent.
        stability_tol: smallest ``λ_min`` accepted as stable (at least 1e-5 in float32).
        chunk_size: paths per chunk.
        dtype, device: working precision and device.
        backend: ``"auto"``, ``"torch"`` or ``"fused"``: the sub-step Newton solves and stability tests
            (:attr:`morphnet.physics.equilibrium.SolverOptions.backend`); where they run in the planar
            kernel in float64, the whole rule runs per path in the compiled loop
            (:mod:`morphnet.tracing.fused`).
    """

    tol: float | None = None
    max_iter: int = 40
    max_correction: float = 0.1
    max_drop: float = 0.5
    min_substep: float = 1e-6
    max_substeps: int = 400
    event_eigenvalue: float = 0.25
    event_tol: float | None = None
    event_max_iter: int = 50
    symmetry_tol: float = 1e-8
    snap_push: float = 0.1
    pitchfork_push: float = 1e-3
    snap_max_step: float = 0.1
    snap_max_iter: int = 500
    stability_tol: float = 1e-9
    chunk_size: int = 1024
    dtype: torch.dtype = torch.float64
    device: str | torch.device = "cpu"
    backend: str = "auto"

    def __post_init__(self) -> None:
        for name in ("max_iter", "max_substeps", "event_max_iter", "snap_max_iter", "chunk_size"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)!r}")
        for name in ("max_correction", "min_substep", "event_eigenvalue", "snap_push", "pitchfork_push"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be positive, got {v!r}")
        if not 0 < self.max_drop < 1:
            raise ValueError(f"max_drop must be in (0, 1), got {self.max_drop!r}")
        if not self.min_substep < 1:
            raise ValueError(f"min_substep must be below 1, got {self.min_substep!r}")
        if not (math.isfinite(self.snap_max_step) and self.snap_max_step > 0):
            raise ValueError(f"snap_max_step must be positive, got {self.snap_max_step!r}")
        if not self.symmetry_tol >= 0:
            raise ValueError(f"symmetry_tol must be >= 0, got {self.symmetry_tol!r}")
        single = self.dtype == torch.float32
        if self.tol is None:
            self.tol = 1e-4 if single else 1e-10
        if self.event_tol is None:
            self.event_tol = 1e-4 if single else 1e-10
        if single:
            self.stability_tol = max(self.stability_tol, 1e-5)

    @classmethod
    def from_mapping(
        cls, data: Any, dtype: torch.dtype = torch.float64, device: str | torch.device = "cpu"
    ) -> TraceOptions:
        """Options from a ``trace`` config section; an unknown key or a bad value is a ``ValueError``
        naming it."""
        return from_mapping(cls, data, "trace", fixed={"dtype": dtype, "device": device})

    def newton(self) -> SolverOptions:
        """Solver options of the sub-step Newton solves."""
        return SolverOptions(
            method="direct",
            tol=self.tol,
            stability_tol=self.stability_tol,
            dtype=self.dtype,
            device=self.device,
            backend=self.backend,
        )


@dataclass
class Events:
    """Every event of a trace, sorted by path, step and parameter (first axis = event).

    Attributes:
        path: path index ``(E,)``.
        step: step ``t`` (the event lies between samples ``t − 1`` and ``t``) ``(E,)``.
        parameter: where along that step, ``s ∈ [0, 1]`` ``(E,)``.
        kind: :class:`Event` codes ``(E,)``.
        actuation: the actuation at the event ``(E, n_u)`` (SI).
        theta_before: the state at the event (the fold point or the symmetric state) ``(E, N, d)``.
        theta_after: the state it moved to (snap-through destination or the state on the new branch at
            the next accepted sub-step) ``(E, N, d)``.
    """

    path: Tensor
    step: Tensor
    parameter: Tensor
    kind: Tensor
    actuation: Tensor
    theta_before: Tensor
    theta_after: Tensor

    def __len__(self) -> int:
        return int(self.path.shape[0])

    def __getitem__(self, index: Any) -> Events:
        return Events(**{f.name: getattr(self, f.name)[index] for f in fields(self)})

    @classmethod
    def concatenate(cls, parts: list[Events]) -> Events:
        ev = cls(**{f.name: torch.cat([getattr(p, f.name) for p in parts]) for f in fields(cls)})
        order = np.lexsort((ev.parameter.cpu().numpy(), ev.step.cpu().numpy(), ev.path.cpu().numpy()))
        return ev[torch.as_tensor(order, dtype=torch.long)]

    def global_parameter(self) -> Tensor:
        """Path parameter of each event in steps from the path's start: ``t − 1 + s`` ``(E,)``."""
        return self.step.to(self.parameter.dtype) - 1 + self.parameter


@dataclass
class Trace:
    """Equilibria along a batch of paths; every field has the path axis first and the step axis second.

    Attributes:
        path: the actuations ``(B, T, n_u)`` (SI).
        theta: joint coordinates ``(B, T, N, d)``.
        positions: link end points base to tip ``(B, T, N + 2, 3)`` (m).
        tangents: link tangents ``(B, T, N + 1, 3)``.
        energy: total potential energy ``(B, T)`` (J).
        min_eigenvalue: ``λ_min(K^-½ H K^-½)`` ``(B, T)``.
        stable: ``λ_min > stability_tol`` at a converged state ``(B, T)``.
        status: :class:`~morphnet.physics.equilibrium.Status` codes ``(B, T)``.
        jumped: a snap-through (fold, jump, or a pitchfork whose new branch is far) happened between
            samples ``t − 1`` and ``t`` ``(B, T)``.
        fold_parameter: where along that step the (first) fold lies, NaN where none ``(B, T)``.
        symmetry_breaking: a pitchfork was crossed along the step ``(B, T)``.
        bifurcation_parameter: where along the step, NaN where none ``(B, T)``.
        substeps: accepted sub-steps per step ``(B, T)``.
        iterations: Newton iterations spent per step (event location included) ``(B, T)``.
        events: the event log.
    """

    path: Tensor
    theta: Tensor
    positions: Tensor
    tangents: Tensor
    energy: Tensor
    min_eigenvalue: Tensor
    stable: Tensor
    status: Tensor
    jumped: Tensor
    fold_parameter: Tensor
    symmetry_breaking: Tensor
    bifurcation_parameter: Tensor
    substeps: Tensor
    iterations: Tensor
    events: Events

    def __len__(self) -> int:
        return int(self.theta.shape[0])

    @property
    def converged(self) -> Tensor:
        """``status == CONVERGED`` ``(B, T)``."""
        return self.status == int(Status.CONVERGED)

    def labels(self, strategy: str | Any = "initial", **kwargs: Any) -> morse.MorseResult:
        """Morse descriptor of every traced state (:func:`morphnet.morphology.morse.describe`), fields shaped
        ``(B, T, …)``: ``count (B, T)``, ``direction (B, T, 3)``, ``critical (B, T, N)``, ``margin``,
        ``ambiguous`` (margin below ``tol`` or a non-finite state, labelled −1)."""
        b, t = self.theta.shape[:2]
        tangents = self.tangents.reshape(b * t, *self.tangents.shape[2:]).to(torch.float64)
        finite = torch.isfinite(tangents).all(-1).all(-1)
        straight = torch.zeros_like(tangents)
        straight[..., 2] = 1.0
        res = morse.describe(torch.where(finite[:, None, None], tangents, straight), strategy, **kwargs)
        res.count = torch.where(finite, res.count, torch.full_like(res.count, -1))
        res.ambiguous = res.ambiguous | ~finite
        for name in ("count", "direction", "critical", "margin", "ambiguous"):
            value = getattr(res, name)
            setattr(res, name, value.reshape(b, t, *value.shape[1:]))
        res.max_set = None
        return res

    def summary(self) -> dict[str, float]:
        """Rates and event counts of the trace."""
        n = max(self.status.numel(), 1)
        kinds = torch.bincount(self.events.kind.long(), minlength=len(Event) + 1)
        return {
            "paths": float(len(self)),
            "steps": float(self.theta.shape[1]),
            "converged_rate": float(self.converged.sum()) / n,
            "stable_rate": float(self.stable.sum()) / n,
            "jumps": float(self.jumped.sum()),
            **{f"events_{e.name.lower()}": float(kinds[e]) for e in Event},
            "mean_substeps": float(self.substeps[:, 1:].double().mean()) if self.theta.shape[1] > 1 else 0.0,
            "mean_iterations": float(self.iterations[:, 1:].double().mean())
            if self.theta.shape[1] > 1
            else 0.0,
        }

    @classmethod
    def concatenate(cls, parts: list[Trace]) -> Trace:
        out: dict[str, Any] = {}
        offset = 0
        logs = []
        for p in parts:
            ev = p.events
            logs.append(
                Events(**{**{f.name: getattr(ev, f.name) for f in fields(ev)}, "path": ev.path + offset})
            )
            offset += len(p)
        for f in fields(cls):
            if f.name != "events":
                values = [getattr(p, f.name) for p in parts]
                out[f.name] = values[0] if len(values) == 1 else torch.cat(values)  # one chunk: no copy
        return cls(**out, events=Events.concatenate(logs))


# ------------------------------------------------------------------------------------------ helpers
class _Segment:
    """The straight actuation segments ``u(s) = u_a + s (u_b − u_a)`` of one step for a chunk of paths."""

    def __init__(self, scene: Scene, ua: Tensor, ub: Tensor) -> None:
        self.scene = scene
        self.ua = ua
        self.du = ub - ua

    def actuation(self, idx: Tensor, s: Tensor) -> Tensor:
        """``u(s)`` of the paths ``idx`` ``(b, n_u)``."""
        return self.ua[idx] + s[:, None] * self.du[idx]

    def internal(self, idx: Tensor, s: Tensor) -> Tensor:
        return self.scene.internal_actuation(self.actuation(idx, s))


def _rows_finite(*xs: Tensor) -> Tensor:
    """Per-row finiteness ``(b,)`` of tensors with the batch axis first."""
    ok = torch.ones(xs[0].shape[0], dtype=torch.bool, device=xs[0].device)
    for x in xs:
        ok = ok & torch.isfinite(x.reshape(x.shape[0], -1)).all(-1)
    return ok


def _scaled(scene: Scene, theta: Tensor, u_int: Tensor, inv_sk: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Energy ``(b,)``, scaled gradient ``K^-½ g`` ``(b, n)`` and scaled Hessian ``Ĥ`` ``(b, n, n)``."""
    energy, grad, hess = scene.evaluate(theta, u_int, 2)
    assert grad is not None and hess is not None
    return energy, grad * inv_sk, hess.dense() * inv_sk[:, None] * inv_sk[None, :]


def _lowest(
    scene: Scene, theta: Tensor, u_int: Tensor, inv_sk: Tensor, kernel: bool = False
) -> tuple[Tensor, Tensor]:
    """``λ_min(Ĥ)`` and the energy ``(b,)``, NaN where the state is not finite (``kernel``: computed by
    :func:`morphnet.physics.fused.lowest_fused`)."""
    if kernel:
        lam, energy = fused.lowest_fused(scene, theta, u_int)
        return lam.to(theta.dtype), energy.to(theta.dtype)
    energy, grad, hs = _scaled(scene, theta, u_int, inv_sk)
    ok = _rows_finite(energy, grad, hs)
    lam = eigvalsh(torch.where(ok[:, None, None], hs, torch.zeros_like(hs)))[:, 0]
    nan = torch.full_like(lam, float("nan"))
    return torch.where(ok, lam, nan), torch.where(ok, energy, nan)


_DS = 1e-5
"""Difference step along the path (fraction of a step) for ``∂/∂s``: the loads are smooth (most are linear)
in the actuation, and the derivatives only enter Jacobians and the event classification, never residuals."""
_EVENT_BATCH = 16
"""Paths waiting for an event are processed once they are at least this fraction (1/16) of the paths
still tracing, or all of them (one path: at once)."""
_CONTRACTION_WINDOW = 4
"""The extended-system Newton gives up when its residual is not below half the largest of the previous this
many iterations (it converges quadratically at a fold, linearly at a bifurcation point)."""
_DTHETA = 1e-6
"""Difference step (rad, largest joint) for the directional derivative of ``Ĥ`` along the critical mode."""


def _along_path(
    scene: Scene, seg: _Segment, idx: Tensor, theta: Tensor, s: Tensor, inv_sk: Tensor
) -> tuple[Tensor, Tensor]:
    """``ĝ_s (b, n)`` and ``Ĥ_s (b, n, n)`` by central differences along the step."""
    _, gp, hp = _scaled(scene, theta, seg.internal(idx, s + _DS), inv_sk)
    _, gm, hm = _scaled(scene, theta, seg.internal(idx, s - _DS), inv_sk)
    return (gp - gm) / (2 * _DS), (hp - hm) / (2 * _DS)


def _fold_point(
    scene: Scene,
    seg: _Segment,
    idx: Tensor,
    theta: Tensor,
    mode: Tensor,
    s: Tensor,
    inv_sk: Tensor,
    opts: TraceOptions,
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor, Tensor, Tensor]:
    """Newton on the extended system ``{ĝ = 0, Ĥφ = 0, φ₀·φ = 1}`` in ``(θ, φ, s)`` from the branch state
    ``θ (b, N, d)``, its critical mode ``φ₀ (b, n)`` and a guess ``s (b,)``.

    Returns the fold's ``θ``, unit ``φ``, ``s``, the slope ``φ·ĝ_s``, convergence, iterations, and whether
    an iterate came near a degenerate critical point: residual below 1e-4 with the loads' derivative
    nearly orthogonal to the mode (``|φ·ĝ_s| ≤ 10⁻² (‖ĝ_s‖ + ‖Ĥ_s‖)``), where the Newton converges only
    linearly (a bifurcation point).
    """
    assert opts.event_tol is not None
    b, n_j, d = theta.shape
    n = n_j * d
    theta, phi, s, ref, s_start = theta.clone(), mode.clone(), s.clone(), mode.clone(), s.clone()
    slope = torch.zeros_like(s)
    converged = torch.zeros(b, dtype=torch.bool, device=theta.device)
    failed = torch.zeros_like(converged)
    iterations = torch.zeros(b, dtype=torch.long, device=theta.device)
    history = theta.new_full((b, _CONTRACTION_WINDOW), float("inf"))  # residual norms, newest last
    degenerate = torch.zeros_like(converged)
    for _ in range(opts.event_max_iter):
        act = (~converged & ~failed).nonzero()[:, 0]
        if act.numel() == 0:
            break
        iterations[act] += 1
        th, ph, sa, ia = theta[act], phi[act], s[act], idx[act]
        u_int = seg.internal(ia, sa)
        _, g, hs = _scaled(scene, th, u_int, inv_sk)
        # one-sided differences: they only enter the Jacobian (contraction ~1e-5 per iteration)
        _, gp, hp = _scaled(scene, th, seg.internal(ia, sa + _DS), inv_sk)
        g_s, h_s = (gp - g) / _DS, (hp - hs) / _DS
        w = (ph * inv_sk).reshape(-1, n_j, d)
        eps = (_DTHETA / w.abs().amax((-1, -2)).clamp_min(1e-300))[:, None, None]
        dh = (_scaled(scene, th + eps * w, u_int, inv_sk)[2] - hs) / eps
        jac = th.new_zeros(act.numel(), 2 * n + 1, 2 * n + 1)
        jac[:, :n, :n] = hs
        jac[:, :n, -1] = g_s
        jac[:, n:-1, :n] = dh
        jac[:, n:-1, n:-1] = hs
        jac[:, n:-1, -1] = (h_s * ph[:, None, :]).sum(-1)
        jac[:, -1, n:-1] = ref[act]
        hphi = (hs * ph[:, None, :]).sum(-1)
        res = torch.cat([g, hphi, (ref[act] * ph).sum(-1, keepdim=True) - 1], -1)
        delta, info = torch.linalg.solve_ex(jac, -res[..., None])
        delta = delta[..., 0]
        dtheta, dphi, ds = delta[:, :n] * inv_sk, delta[:, n:-1], delta[:, -1]
        # damping: at most 0.2 rad per joint and half a step per iteration
        scale = torch.clamp(0.2 / dtheta.abs().amax(-1).clamp_min(1e-300), max=1.0)
        scale = torch.minimum(scale, torch.clamp(0.5 / ds.abs().clamp_min(1e-300), max=1.0))
        bad = (info != 0) | ~_rows_finite(delta)
        scale = torch.where(bad, torch.zeros_like(scale), scale)
        theta[act] = th + (scale[:, None] * dtheta).reshape(-1, n_j, d)
        phi[act] = ph + scale[:, None] * dphi
        s[act] = sa + scale * ds
        slope[act] = (ph * g_s).sum(-1) / torch.linalg.vector_norm(ph, dim=-1)
        converged[act] = (
            (scale == 1) & (ds.abs() <= opts.event_tol) & (dtheta.abs().amax(-1) <= opts.event_tol)
        )
        size = res.abs().amax(-1)
        loads = torch.linalg.vector_norm(g_s, dim=-1) + torch.linalg.matrix_norm(h_s)
        degenerate[act] |= (size <= 1e-4) & (slope[act].abs() <= 1e-2 * loads)
        stalled = size > 0.5 * history[act].amax(-1)  # no contraction over the window: no fold near
        history[act] = torch.cat([history[act, 1:], size[:, None]], -1)
        failed[act] = bad | stalled | ((s[act] - s_start[act]).abs() > 4)
    phi = phi / torch.linalg.vector_norm(phi, dim=-1, keepdim=True)
    return theta, phi, s, slope, converged & ~failed & _rows_finite(theta, phi, s), iterations, degenerate


def _symmetric_branch(
    scene: Scene,
    seg: _Segment,
    idx: Tensor,
    theta: Tensor,
    s: Tensor,
    ref: Tensor,
    inv_sk: Tensor,
    opts: TraceOptions,
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Equilibria of the symmetric branch at ``s (b,)`` from ``θ (b, N, d)``: Newton with the step restricted
    to the complement of the critical mode (the eigenvector closest to ``ref (b, n)``), which keeps the
    symmetry past the bifurcation. Returns ``θ``, the mode's eigenvalue, the mode and convergence (which
    requires the force along the mode to vanish, ``|φ·ĝ| ≤ symmetry_tol``: a true symmetric branch)."""
    assert opts.tol is not None
    b, n_j, d = theta.shape
    theta = theta.clone()
    lam_c = theta.new_full((b,), float("nan"))
    mode = ref.clone()
    done = torch.zeros(b, dtype=torch.bool, device=theta.device)
    along = torch.full_like(lam_c, float("inf"))
    for _ in range(opts.max_iter):
        _, g, hs = _scaled(scene, theta, seg.internal(idx, s), inv_sk)
        ok = _rows_finite(g, hs)
        lam, vec = eigh(torch.where(ok[:, None, None], hs, torch.zeros_like(hs)))
        pick = (vec * ref[:, :, None]).sum(1).abs().argmax(-1)
        lam_c = lam.gather(1, pick[:, None])[:, 0]
        mode = vec.gather(2, pick[:, None, None].expand(-1, vec.shape[1], 1))[..., 0]
        coeff = (vec * g[:, :, None]).sum(1)
        along = coeff.gather(1, pick[:, None])[:, 0].abs()
        keep = torch.ones_like(coeff).scatter_(1, pick[:, None], 0.0)
        step = -(vec * (keep * coeff / torch.where(keep > 0, lam, torch.ones_like(lam)))[:, None, :]).sum(-1)
        dtheta = step * inv_sk
        dtheta = torch.where((done | ~ok)[:, None], torch.zeros_like(dtheta), dtheta)
        theta = theta + dtheta.reshape(b, n_j, d)
        done = done | (ok & (dtheta.abs().amax(-1) <= opts.tol))
        if bool(done.all()):
            break
    # a symmetric branch is a branch of equilibria: the force along the excluded mode vanishes there
    return theta, lam_c, mode, done & _rows_finite(theta, lam_c) & (along <= opts.symmetry_tol)


def _bifurcation_point(
    scene: Scene,
    seg: _Segment,
    idx: Tensor,
    theta: Tensor,
    mode: Tensor,
    s: Tensor,
    guess: Tensor,
    inv_sk: Tensor,
    opts: TraceOptions,
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """The zero of the critical eigenvalue along the symmetric branch through ``θ`` (at ``s``) by a
    safeguarded secant (Illinois once the sign change is bracketed) from ``s`` and ``guess``. Returns ``θ``,
    mode, ``s``, convergence, iterations."""
    assert opts.event_tol is not None
    theta, la, mode, ok_a = _symmetric_branch(scene, seg, idx, theta, s, mode, inv_sk, opts)
    sa = s.clone()
    sb = torch.where((guess - s).abs() < 1e-6, s + 1e-3, guess)
    tb, lb, mb, ok = _symmetric_branch(scene, seg, idx, theta, sb, mode, inv_sk, opts)
    ok = ok & ok_a
    iterations = torch.full_like(s, 2, dtype=torch.long)
    converged = torch.zeros_like(ok)
    for _ in range(opts.event_max_iter):
        act = (ok & ~converged).nonzero()[:, 0]
        if act.numel() == 0:
            break
        iterations[act] += 1
        den = lb[act] - la[act]
        sc = sb[act] - lb[act] * (sb[act] - sa[act]) / torch.where(den == 0, torch.ones_like(den), den)
        sc = torch.where(den == 0, sb[act], sc).clamp(s[act] - 8, s[act] + 8)
        tc, lc, mc, okc = _symmetric_branch(scene, seg, idx[act], tb[act], sc, mb[act], inv_sk, opts)
        bracketed = la[act] * lb[act] < 0
        flip = (lc * lb[act] < 0) | ~bracketed
        new_sa = torch.where(flip, sb[act], sa[act])
        new_la = torch.where(flip, lb[act], 0.5 * la[act])
        converged[act] = okc & ((sc - sb[act]).abs() <= opts.event_tol)
        ok[act] = okc
        sa[act], la[act] = new_sa, new_la
        sb[act], lb[act], tb[act], mb[act] = sc, lc, tc, mc
    return tb, mb, sb, converged & ok, iterations


# ------------------------------------------------------------------------------------------ tracer
class _Tracer:
    """Traces one chunk of paths ``(b, T, n_u)`` (internal actuation units, working dtype)."""

    def __init__(
        self, scene: Scene, path: Tensor, theta0: Tensor | None, opts: TraceOptions, start: SolverOptions
    ) -> None:
        self.scene, self.path, self.opts = scene, path, opts
        self.newton_opts = opts.newton()
        self.snap_opts = SolverOptions(
            method="direct",
            tol=opts.tol,
            max_step=opts.snap_max_step,
            stability_tol=opts.stability_tol,
            dtype=opts.dtype,
            device=opts.device,
            backend=opts.backend,
        )
        self.fused = scene.planar and uses_fused_kernel(scene, self.newton_opts)  # the planar kernel's solves
        # the whole rule per path in the compiled loop (morphnet.tracing.fused), in float64 on the CPU
        self.columns = (
            fused_trace.internal_columns(scene)
            if self.fused and opts.dtype == torch.float64 and torch.device(opts.device).type == "cpu"
            else None
        )
        b, t_len = path.shape[:2]
        n_j, d = scene.n_joints, scene.dof
        self.inv_sk = scene.tensors(path.dtype, path.device).stiffness.rsqrt()
        eq = scene.solve(path[:, 0], theta0=theta0, options=start)
        # state of every path at its current point
        self.theta = eq.theta.clone(memory_format=torch.contiguous_format)
        self.lam = eq.min_eigenvalue.clone()
        self.energy = eq.energy / scene.energy_scale
        self.ok = eq.converged.clone()
        self.theta_prev = self.theta.clone()
        self.lam_prev = self.lam.clone()
        self.p_prev = torch.zeros(b, dtype=path.dtype, device=path.device)
        self.has_prev = torch.zeros(b, dtype=torch.bool, device=path.device)
        # where every path is: between samples t − 1 and t, at s along that step, with sub-step h
        self.t = torch.ones(b, dtype=torch.long, device=path.device)
        self.s = torch.zeros(b, dtype=path.dtype, device=path.device)
        self.h = torch.ones(b, dtype=path.dtype, device=path.device)
        self.tried = torch.zeros(b, dtype=torch.bool, device=path.device)  # events located at this point
        self.cleared = torch.zeros_like(self.tried)  # no event ahead within this step
        self.forced = torch.zeros_like(self.tried)  # refinement stalled: locate before the next trial
        self.gave_up = torch.zeros_like(self.tried)
        self.trials = torch.zeros(b, dtype=torch.long, device=path.device)
        self.push = torch.zeros_like(self.theta)
        self.pending = [-1] * b
        self.events: list[list[Any]] = []  # [path, step, s, kind, actuation, before, after]
        # records
        like: dict[str, Any] = {"dtype": path.dtype, "device": path.device}
        self.rec_theta = torch.empty(b, t_len, n_j, d, **like)
        self.rec_lam = torch.empty(b, t_len, **like)
        self.rec_energy = torch.empty(b, t_len, **like)
        self.rec_status = torch.empty(b, t_len, dtype=torch.uint8, device=path.device)
        self.rec_jumped = torch.zeros(b, t_len, dtype=torch.bool, device=path.device)
        self.rec_fold = torch.full((b, t_len), float("nan"), **like)
        self.rec_sym = torch.zeros(b, t_len, dtype=torch.bool, device=path.device)
        self.rec_bif = torch.full((b, t_len), float("nan"), **like)
        self.rec_sub = torch.zeros(b, t_len, dtype=torch.long, device=path.device)
        self.rec_iter = torch.zeros(b, t_len, dtype=torch.long, device=path.device)
        self.rec_iter[:, 0] = eq.iterations
        self._record(torch.arange(b, device=path.device), torch.zeros(b, dtype=torch.long), eq.status)

    # ------------------------------------------------------------------ bookkeeping
    def _record(self, rows: Tensor, t: Tensor, status: Tensor) -> None:
        self.rec_theta[rows, t] = self.theta[rows]
        self.rec_lam[rows, t] = self.lam[rows]
        self.rec_energy[rows, t] = self.energy[rows]
        self.rec_status[rows, t] = status

    def _status(self, rows: Tensor) -> Tensor:
        finite = _rows_finite(self.theta[rows], self.lam[rows])
        stable = self.lam[rows] > self.opts.stability_tol
        ok = self.ok[rows]
        status = torch.full(rows.shape, int(Status.MAX_ITER), dtype=torch.uint8, device=rows.device)
        status[ok & stable] = int(Status.CONVERGED)
        status[ok & ~stable] = int(Status.UNSTABLE)
        status[self.gave_up[rows] & finite] = int(Status.MAX_ITER)
        status[~finite] = int(Status.FAILED)
        return status

    def _segments(self) -> _Segment:
        """Every path's current step (the last one for finished paths)."""
        t = self.t.clamp(1, self.path.shape[1] - 1)
        rows = torch.arange(self.path.shape[0], device=t.device)
        return _Segment(self.scene, self.path[rows, t - 1], self.path[rows, t])

    def _log(
        self, rows: Tensor, s: Tensor, kind: Event, u: Tensor, before: Tensor, after: Tensor | None
    ) -> None:
        for r, p in enumerate(rows.tolist()):
            t = int(self.t[p])
            self.events.append(
                [p, t, float(s[r]), int(kind), u[r], before[r], None if after is None else after[r]]
            )
            if after is None:
                self.pending[p] = len(self.events) - 1

    def _move(self, rows: Tensor, theta: Tensor, lam: Tensor, energy: Tensor, keep_prev: bool) -> None:
        """Set the current point of ``rows`` (after an accepted sub-step, ``keep_prev``: its predecessor
        feeds the secant predictor and the eigenvalue extrapolation)."""
        if keep_prev:
            self.theta_prev[rows] = self.theta[rows]
            self.lam_prev[rows] = self.lam[rows]
        self.has_prev[rows] = keep_prev
        self.theta[rows] = theta
        self.lam[rows] = lam
        self.energy[rows] = energy
        self.ok[rows] = True
        self.push[rows] = 0.0
        for p in rows.tolist():
            if self.pending[p] >= 0:
                self.events[self.pending[p]][6] = self.theta[p].clone()
                self.pending[p] = -1

    # ------------------------------------------------------------------ the loop
    def run(self) -> None:
        """Trace every path to its last sample. Paths advance independently (each at its own step):
        trial sub-steps run batched over every path not waiting for an event, and the paths whose next
        sub-step would reach an event wait until enough of them (or all the others) do, so that events are
        located in batches too."""
        if self.columns is not None:
            self._run_kernel(self.columns)
            return
        opts, scene = self.opts, self.scene
        assert opts.tol is not None
        n_t = self.path.shape[1]
        while True:
            self._finish_steps()
            idx = (self.t < n_t).nonzero()[:, 0]
            if idx.numel() == 0:
                break
            seg = self._segments()
            s, t = self.s[idx], self.t[idx]
            hh = torch.minimum(self.h[idx], 1 - s)
            end = s + hh
            lam, lam_prev = self.lam[idx], self.lam_prev[idx]
            den = lam_prev * lam_prev - lam * lam
            dp = (t - 1) + s - self.p_prev[idx]
            zero = s + dp * lam * lam / torch.where(den > 0, den, torch.ones_like(den))
            predicted = self.has_prev[idx] & (den > 0) & (lam < opts.event_eigenvalue) & (zero <= end)
            trigger = (predicted & ~self.tried[idx] & ~self.cleared[idx]) | self.forced[idx]
            waiting = int(trigger.sum())
            if waiting and (waiting == idx.numel() or waiting >= idx.numel() // _EVENT_BATCH):
                li = idx[trigger]
                self._locate(
                    seg, li, torch.where(self.forced[li], s[trigger] + hh[trigger] / 2, zero[trigger])
                )
                self.forced[li] = False
                continue
            go = ~trigger
            idx, s, t, hh, end, lam, dp = idx[go], s[go], t[go], hh[go], end[go], lam[go], dp[go]
            self.trials[idx] += 1
            start = self.theta[idx] + self.push[idx]
            if bool(self.has_prev[idx].any()):
                ratio = torch.where(self.has_prev[idx], hh / dp.clamp_min(1e-300), torch.zeros_like(hh))
                pred = ratio[:, None, None] * (self.theta[idx] - self.theta_prev[idx])
                cap = torch.clamp(
                    0.5 * opts.max_correction / pred.abs().amax((-1, -2)).clamp_min(1e-300), max=1.0
                )
                start = start + cap[:, None, None] * pred
            u_int = seg.internal(idx, end)
            res = newton(scene, start, u_int, opts.tol, opts.max_iter, self.newton_opts)
            self.rec_iter[idx, t] += res.iterations
            lam_new, e_new = _lowest(scene, res.theta, u_int, self.inv_sk, self.fused)
            good = res.converged & ~res.failed & (lam_new > opts.stability_tol)
            corr = (res.theta - start).abs().amax((-1, -2))
            fall = torch.isfinite(lam) & (lam_new < (1 - opts.max_drop) * lam)
            accept = good & (corr <= opts.max_correction) & ~fall
            acc = idx[accept]
            if acc.numel():
                self.p_prev[acc] = (t[accept] - 1) + s[accept]
                self._move(acc, res.theta[accept], lam_new[accept], e_new[accept], keep_prev=True)
                self.s[acc] = end[accept]
                # doubled, but never below the size tried: a sub-step clipped at the step's end keeps it
                self.h[acc] = torch.clamp(torch.maximum(2 * hh[accept], self.h[acc]), max=1.0)
                self.tried[acc] = False
                self.rec_sub[acc, t[accept]] += 1
            rej = ~accept
            halved = hh / 2
            small = rej & (halved < opts.min_substep)
            self.h[idx[rej & ~small]] = halved[rej & ~small]
            tried = self.tried[idx]
            self.forced[idx[small & ~tried]] = True
            jump = small & tried & good
            if bool(jump.any()):
                rows = idx[jump]
                fresh = torch.tensor([self.pending[p] < 0 for p in rows.tolist()], dtype=torch.bool)
                if bool(fresh.any()):
                    k = fresh.nonzero()[:, 0]
                    mid = s[jump][k] + hh[jump][k] / 2
                    before, after = self.theta[rows[k]], res.theta[jump][k]
                    self._log(rows[k], mid, Event.JUMP, seg.actuation(rows[k], mid), before, after)
                self._move(rows, res.theta[jump], lam_new[jump], e_new[jump], keep_prev=False)
                self.s[rows] = end[jump]
                self.h[rows] = 1.0
                self.tried[rows] = False
                self.rec_jumped[rows, t[jump]] = True
                self.rec_sub[rows, t[jump]] += 1
            self.gave_up[idx[(small & tried & ~good) | (self.trials[idx] >= opts.max_substeps)]] = True

    def _run_kernel(self, columns: np.ndarray) -> None:
        """:meth:`run` with each path traced alone by the compiled loop
        (:func:`morphnet.tracing.fused.advance`, on this tracer's tensors in place); the events it logs are
        added to the log, those it defers are located here (:meth:`_locate`) before it goes on."""
        b, n, d = self.theta.shape

        def arrays(names: str) -> tuple[np.ndarray, ...]:
            """Views of the tensors ``names`` (path axis first, records also the step axis; the rest flat)."""
            views = []
            for name in names.split():
                x = getattr(self, name)
                assert x.is_contiguous(), name  # the loop writes through these views
                keep = 2 if name.startswith("rec_") else 1
                views.append((x.reshape(*x.shape[:keep], -1) if x.ndim > keep else x).numpy())
            return tuple(views)

        state = fused_trace.State(
            path=np.ascontiguousarray(self.path.numpy()),
            point=arrays("theta theta_prev lam lam_prev energy ok has_prev push"),
            flags=arrays("tried cleared forced gave_up"),
            position=arrays("t s h p_prev trials"),
            records=arrays("rec_theta rec_lam rec_energy rec_status rec_jumped rec_fold rec_sub rec_iter"),
        )
        options = fused_trace.options(self.opts, self.newton_opts.max_step, _DS, _DTHETA, _CONTRACTION_WINDOW)
        rows = np.arange(b)
        while rows.size:
            out = fused_trace.advance(self.scene, columns, state, options, rows, np.array(self.pending) >= 0)
            for p in out.filled.tolist():
                self.events[self.pending[p]][6] = torch.from_numpy(out.fill[p].copy()).reshape(n, d)
                self.pending[p] = -1
            codes = out.codes[rows]
            for p in rows[codes == fused_trace.EVENT].tolist():
                self.events.append(
                    [
                        p,
                        int(out.step[p]),
                        float(out.parameter[p]),
                        int(out.kind[p]),
                        torch.from_numpy(out.actuation[p].copy()),
                        torch.from_numpy(out.before[p].copy()).reshape(n, d),
                        torch.from_numpy(out.after[p].copy()).reshape(n, d),
                    ]
                )
            deferred = rows[codes == fused_trace.DEFER]
            if deferred.size:
                li = torch.from_numpy(deferred)
                self._locate(self._segments(), li, torch.from_numpy(out.parameter[deferred].copy()))
                self.forced[li] = False
            rows = rows[codes != fused_trace.DONE]

    def _finish_steps(self) -> None:
        """Record the paths that reached the end of their step (those that gave up the step: at the state a
        Newton solve at its end reaches, flagged MAX_ITER) and move them on to the next step."""
        opts = self.opts
        assert opts.tol is not None
        rows = (((self.s >= 1) | self.gave_up) & (self.t < self.path.shape[1])).nonzero()[:, 0]
        if rows.numel() == 0:
            return
        gave = rows[self.gave_up[rows]]
        if gave.numel():
            seg = self._segments()
            u_int = seg.internal(gave, torch.ones(gave.numel(), dtype=self.s.dtype, device=gave.device))
            res = newton(self.scene, self.theta[gave], u_int, opts.tol, opts.max_iter, self.newton_opts)
            lam_new, e_new = _lowest(self.scene, res.theta, u_int, self.inv_sk, self.fused)
            self._move(gave, res.theta, lam_new, e_new, keep_prev=False)
            self.ok[gave] = False
        self._record(rows, self.t[rows], self._status(rows))
        self.t[rows] += 1
        self.s[rows] = 0.0
        self.h[rows] = torch.clamp(2 * self.h[rows], max=1.0)
        for flags in (self.tried, self.cleared, self.forced, self.gave_up):
            flags[rows] = False
        self.trials[rows] = 0

    # ------------------------------------------------------------------ events
    def _locate(self, seg: _Segment, li: Tensor, guess: Tensor) -> None:
        """Locate the event ahead of the paths ``li`` (from ``guess`` along the step) and apply it when it
        lies within the step."""
        opts, scene, inv_sk = self.opts, self.scene, self.inv_sk
        assert opts.event_tol is not None and opts.tol is not None
        self.tried[li] = True
        theta, s0 = self.theta[li], self.s[li]
        _, _, hs = _scaled(scene, theta, seg.internal(li, s0), inv_sk)
        phi = eigh(hs)[1][..., 0]
        g_s, h_s = _along_path(scene, seg, li, theta, s0, inv_sk)
        along = (phi * g_s).sum(-1).abs()
        # the load derivative's size: of the gradient, or of the Hessian where the gradient's vanishes by
        # symmetry (a straight robot in an anti-parallel field: ĝ_s = 0 up to the rounding of the field)
        size = torch.linalg.vector_norm(g_s, dim=-1) + torch.linalg.matrix_norm(h_s)
        symmetric = along <= opts.symmetry_tol * size
        guess = guess.clamp(min=s0)
        fold = (~symmetric).nonzero()[:, 0]
        if fold.numel():
            rows = li[fold]
            th_f, phi_f, s_f, slope, ok, it, degenerate = _fold_point(
                scene, seg, rows, theta[fold], phi[fold], guess[fold], inv_sk, opts
            )
            self.rec_iter[rows, self.t[rows]] += it
            # a degenerate critical point is a bifurcation point met from its asymmetric side: this branch
            # merges there into the symmetric one (the stable state just beyond it), located exactly on it
            merge = degenerate.clone()
            if bool(merge.any()):
                k = merge.nonzero()[:, 0]
                beyond = s_f[k] + 1e-3
                u_beyond = seg.internal(rows[k], beyond)
                sym_state = newton(scene, th_f[k], u_beyond, opts.tol, opts.max_iter, self.newton_opts)
                th_b, phi_b, s_b, ok_b, it_b = _bifurcation_point(
                    scene, seg, rows[k], sym_state.theta, phi_f[k], beyond, s_f[k], inv_sk, opts
                )
                ok_b = ok_b & sym_state.converged
                self.rec_iter[rows[k], self.t[rows[k]]] += it_b + sym_state.iterations
                merge[k] = ok_b
                k = k[ok_b]
                th_f[k], phi_f[k], s_f[k], ok[k] = th_b[ok_b], phi_b[ok_b], s_b[ok_b], True
            ok = ok & (s_f >= s0[fold] - opts.event_tol) & ((phi_f * phi[fold]).sum(-1).abs() > 0.5)
            s_f = torch.where((s_f > 1) & (s_f <= 1 + opts.event_tol), torch.ones_like(s_f), s_f)
            self.cleared[rows[ok & (s_f > 1)]] = True
            # a critical point within the step must end this branch: Newton from it (nudged toward this
            # side, for a bifurcation point where two branches meet) at the current parameter comes back
            near = (ok & (s_f <= 1)).nonzero()[:, 0]
            if near.numel():
                # one batched Newton: from each critical point nudged back at the current parameter (the
                # check) and, for folds, from the fold pushed off downhill at the fold (the snap-through)
                m = near.numel()
                drop = near[~merge[near]]
                starts = [
                    th_f[near] + 1e-3 * (theta[fold[near]] - th_f[near]),
                    self._off_fold(phi_f[drop], slope[drop], th_f[drop]),
                ]
                u_int = torch.cat(
                    [seg.internal(rows[near], s0[fold[near]]), seg.internal(rows[drop], s_f[drop])]
                )
                res = newton(scene, torch.cat(starts), u_int, opts.tol, opts.snap_max_iter, self.snap_opts)
                self.rec_iter[rows[near], self.t[rows[near]]] += res.iterations[:m]
                self.rec_iter[rows[drop], self.t[rows[drop]]] += res.iterations[m:]
                gap = (res.theta[:m] - theta[fold[near]]).abs().amax((-1, -2))
                here = res.converged[:m] & (gap <= 1e3 * opts.tol)
                joins = near[here & merge[near]]
                if joins.numel():
                    self._bifurcate(seg, rows[joins], th_f[joins], phi_f[joins], s_f[joins], leave=False)
                land = here[~merge[near]]
                if bool(land.any()):
                    k = drop[land]
                    settled = res.converged[m:][land] & ~res.failed[m:][land]
                    self._snap(seg, rows[k], th_f[k], res.theta[m:][land], settled, s_f[k])
        sym = symmetric.nonzero()[:, 0]
        if sym.numel():
            rows = li[sym]
            th_b, phi_b, s_b, ok, it = _bifurcation_point(
                scene, seg, rows, theta[sym], phi[sym], s0[sym], guess[sym], inv_sk, opts
            )
            self.rec_iter[rows, self.t[rows]] += it
            ok = ok & (s_b >= s0[sym] - opts.event_tol)
            s_b = torch.where((s_b > 1) & (s_b <= 1 + opts.event_tol), torch.ones_like(s_b), s_b)
            self.cleared[rows[ok & (s_b > 1)]] = True
            within = ok & (s_b <= 1)
            if bool(within.any()):
                self._bifurcate(seg, rows[within], th_b[within], phi_b[within], s_b[within], leave=True)

    def _off_fold(self, phi: Tensor, slope: Tensor, theta_f: Tensor) -> Tensor:
        """The fold states ``theta_f`` pushed by ``snap_push`` (largest joint) along ``±φ``, downhill beyond
        the fold (the solver's tie-break rule with the slope ``φ·ĝ_s``)."""
        sign = tie_break_sign(phi, slope, self.inv_sk)
        w = phi * self.inv_sk
        push = (sign * self.opts.snap_push / w.abs().amax(-1))[:, None] * w
        return theta_f + push.reshape(theta_f.shape)

    def _snap(
        self, seg: _Segment, rows: Tensor, theta_f: Tensor, landed: Tensor, settled: Tensor, s_f: Tensor
    ) -> None:
        """Apply the snap-throughs from the folds ``theta_f`` at ``s_f`` to the states ``landed`` where the
        descent ``settled`` on a stable equilibrium away from the fold."""
        opts = self.opts
        assert opts.tol is not None
        lam, energy = _lowest(self.scene, landed, seg.internal(rows, s_f), self.inv_sk, self.fused)
        left = (landed - theta_f).abs().amax((-1, -2)) > 1e3 * opts.tol
        ok = settled & (lam > opts.stability_tol) & left
        if not bool(ok.any()):
            return
        moved, t = rows[ok], self.t[rows[ok]]
        self._log(moved, s_f[ok], Event.FOLD, seg.actuation(moved, s_f[ok]), theta_f[ok], landed[ok])
        self._move(moved, landed[ok], lam[ok], energy[ok], keep_prev=False)
        self.s[moved] = s_f[ok]
        self.tried[moved] = False
        first = torch.isnan(self.rec_fold[moved, t])
        self.rec_fold[moved[first], t[first]] = s_f[ok][first]
        self.rec_jumped[moved, t] = True

    def _bifurcate(
        self, seg: _Segment, rows: Tensor, theta_b: Tensor, phi: Tensor, s_b: Tensor, leave: bool
    ) -> None:
        """Move to the bifurcation points ``theta_b``; ``leave``: the next sub-step starts pushed along the
        critical mode downhill, or to the tie-break side where the loads give no preference beyond round-off
        (the solver's rule, :func:`~morphnet.physics.equilibrium.slope_noise`)."""
        opts, inv_sk = self.opts, self.inv_sk
        lam, energy = _lowest(self.scene, theta_b, seg.internal(rows, s_b), inv_sk, self.fused)
        self._move(rows, theta_b, lam, energy, keep_prev=False)
        self._log(rows, s_b, Event.PITCHFORK, seg.actuation(rows, s_b), theta_b, None)
        if leave:
            grad = self.scene.evaluate(theta_b, seg.internal(rows, s_b), 1)[1]  # the slope needs no Hessian
            assert grad is not None
            gs = grad * inv_sk
            flat = theta_b.reshape(gs.shape)
            sign = tie_break_sign(phi, (phi * gs).sum(-1), inv_sk, slope_noise(phi, gs, flat, inv_sk))
            w = phi * inv_sk
            push = (sign * opts.pitchfork_push / w.abs().amax(-1))[:, None] * w
            self.push[rows] = push.reshape(theta_b.shape)
        self.s[rows] = s_b
        t = self.t[rows]
        self.rec_sym[rows, t] = True
        first = torch.isnan(self.rec_bif[rows, t])
        self.rec_bif[rows[first], t[first]] = s_b[first]

    # ------------------------------------------------------------------ result
    def result(self) -> Trace:
        scene = self.scene
        b, t_len = self.rec_theta.shape[:2]
        flat = self.rec_theta.reshape(b * t_len, scene.n_joints, scene.dof)
        pose = scene.pose(flat)
        n_u = self.path.shape[-1]
        ev = self.events
        if any(e[6] is None for e in ev):  # a pitchfork at the very end of a path: no state after it
            for e in ev:
                if e[6] is None:
                    e[6] = self.theta[e[0]].clone()
        like: dict[str, Any] = {"dtype": self.path.dtype, "device": self.path.device}
        events = Events(
            path=torch.tensor([e[0] for e in ev], dtype=torch.long),
            step=torch.tensor([e[1] for e in ev], dtype=torch.long),
            parameter=torch.tensor([e[2] for e in ev], **like),
            kind=torch.tensor([e[3] for e in ev], dtype=torch.uint8),
            actuation=torch.stack([e[4] for e in ev]) if ev else torch.zeros(0, n_u, **like),
            theta_before=torch.stack([e[5] for e in ev]) if ev else torch.zeros(0, *flat.shape[1:], **like),
            theta_after=torch.stack([e[6] for e in ev]) if ev else torch.zeros(0, *flat.shape[1:], **like),
        )
        stable = (self.rec_lam > self.opts.stability_tol) & (self.rec_status != int(Status.FAILED))
        return Trace(
            path=self.path,
            theta=self.rec_theta,
            positions=(pose.points * scene.length).reshape(b, t_len, -1, 3),
            tangents=pose.tangents.reshape(b, t_len, -1, 3),
            energy=self.rec_energy * scene.energy_scale,
            min_eigenvalue=self.rec_lam,
            stable=stable,
            status=self.rec_status,
            jumped=self.rec_jumped,
            fold_parameter=self.rec_fold,
            symmetry_breaking=self.rec_sym,
            bifurcation_parameter=self.rec_bif,
            substeps=self.rec_sub,
            iterations=self.rec_iter,
            events=events,
        )


# ------------------------------------------------------------------------------------------ public
def _check_path(scene: Scene, path: Any, opts: TraceOptions) -> Tensor:
    t = torch.as_tensor(np.asarray(path, dtype=float) if not isinstance(path, Tensor) else path)
    if t.ndim == 2:
        t = t[None]
    if t.ndim != 3 or t.shape[-1] != scene.actuation_dim or t.shape[0] < 1 or t.shape[1] < 1:
        raise ValueError(
            f"path must have shape (B, T, {scene.actuation_dim}) or (T, {scene.actuation_dim}) for "
            f"{scene.actuation_names}, got {tuple(t.shape)}"
        )
    b, t_len, n_u = t.shape
    try:
        flat = scene.check_actuation(t.reshape(b * t_len, n_u), dtype=opts.dtype, device=opts.device)
    except ValueError as exc:
        raise ValueError(f"path: {exc}") from None
    return flat.reshape(b, t_len, n_u)


def _check_theta0(scene: Scene, theta0: Any, b: int, opts: TraceOptions) -> Tensor:
    th = torch.as_tensor(theta0).to(dtype=opts.dtype, device=opts.device)
    if th.ndim == 2 and scene.dof == 1 and th.shape == (b, scene.n_joints):
        th = th[..., None]
    if th.ndim == 2 and th.shape == (scene.n_joints, scene.dof):
        th = th[None].expand(b, -1, -1)
    if th.shape != (b, scene.n_joints, scene.dof):
        raise ValueError(
            f"theta0 must have shape ({b}, {scene.n_joints}, {scene.dof}), got {tuple(th.shape)}"
        )
    if not bool(torch.isfinite(th).all()):
        raise ValueError("theta0 must be finite")
    return th


def trace(
    scene: Scene,
    path: Tensor | np.ndarray | Any,
    *,
    theta0: Tensor | np.ndarray | None = None,
    options: TraceOptions | None = None,
    solver_options: SolverOptions | None = None,
    **overrides: Any,
) -> Trace:
    """Trace the stable equilibria of ``scene`` quasi-statically along actuation paths.

    Args:
        scene: the scene.
        path: actuations ``(B, T, n_u)`` or ``(T, n_u)`` (SI), linearly interpolated between samples.
        theta0: start states ``(B, N, d)`` (or ``(N, d)`` for every path), solved directly at ``path[:, 0]``;
            None starts from the default-rule equilibrium of ``path[:, 0]``.
        options: :class:`TraceOptions`; keyword ``overrides`` replace individual fields.
        solver_options: options of the start solve (default: the solver's defaults in the trace's dtype).

    Returns:
        :class:`Trace` with per-path, per-step fields and the event log.

    Raises:
        ValueError: a path of the wrong shape, with a non-finite or inadmissible actuation, a bad
            ``theta0``, or start options in another dtype/device.
    """
    if options is None:
        options = TraceOptions(**overrides)
    elif overrides:
        options = TraceOptions(**{**{f.name: getattr(options, f.name) for f in fields(options)}, **overrides})
    p = _check_path(scene, path, options)
    th0 = None if theta0 is None else _check_theta0(scene, theta0, p.shape[0], options)
    if solver_options is None:
        solver_options = SolverOptions(dtype=options.dtype, device=options.device)
    if solver_options.dtype != options.dtype or torch.device(solver_options.device) != torch.device(
        options.device
    ):
        raise ValueError("solver_options must have the trace's dtype and device")
    parts = []
    for start in range(0, p.shape[0], options.chunk_size):
        sl = slice(start, start + options.chunk_size)
        tracer = _Tracer(scene, p[sl], None if th0 is None else th0[sl], options, solver_options)
        tracer.run()
        parts.append(tracer.result())
    return Trace.concatenate(parts)
