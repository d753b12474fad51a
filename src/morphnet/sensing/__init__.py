"""State estimation from sensed centrelines: the actuation (and an unknown tip force) whose equilibrium best
explains measured points.

Model: measured point ``q_k = c(s_k; θ*(x)) + ε_k``, ``ε_k ~ N(0, σ_k² I₃)``, where ``c(s; θ)`` is the PRB
centreline (the polyline through the link end points), ``θ*(x)`` the stable equilibrium of the actuation
``x`` (scaled, :class:`~morphnet.physics.feasible.FeasibleSet`), and the arc lengths ``s_k`` are unknown.

* **Correspondence**: each point is projected onto the model centreline (its closest point). For a point
  that projects inside a segment the residual is orthogonal to the centreline, and eliminating ``s_k``
  from the linearised problem (variable projection) leaves the residual's normal part: the Jacobian is
  ``(I − t tᵀ) ∂c/∂x``; a point projecting onto a vertex or an end keeps the full ``∂c/∂x``. The points
  may cover any part of the robot, in any spacing; they need not be ordered.
* **Equilibrium constraint**: ``θ*(x)`` by warm-started direct solves (each trial follows its branch from
  the previous iterate); ``∂c/∂x = ∂c/∂θ · dθ*/dx`` with the implicit-function-theorem sensitivities
  ``dθ*/dx = −H⁻¹ ∂²U/∂θ∂x`` of the inverse solver (:func:`~morphnet.physics.sensitivity.forward_sensitivity`,
  :func:`~morphnet.physics.sensitivity.output_jacobian`).
* **Optimiser**: Levenberg–Marquardt on ``Σ_k |r_k|²/σ_k²`` over the admissible set (projected steps on
  the free subspace, as the inverse solver's two-metric projection), batched over (sample, start) pairs;
  starts are the best-matching shapes of a pool of equilibria (:func:`initial_pool`).
* **Execution** (:attr:`FitOptions.backend`): planar scenes without a point-dipole field run the same rule
  in one compiled kernel per (sample, start) pair (:mod:`morphnet.sensing.fused`), every other scene as
  batched torch (the reference path).
* **Uncertainty**: Gauss–Newton covariance ``(Jᵀ W J)⁻¹`` of the parameters at the solution; the
  goodness of fit ``χ² = Σ |r_k|²/σ_k²`` with ``dof = Σ rank(P_k) − n_x`` (2 per point projected inside a
  segment, 3 at a vertex or an end).
* **Unknown loads**: ``tip_force=True`` adds a dead tip force (:class:`~morphnet.physics.loads.TipForce`) to
the
  scene and estimates it with the actuation.

Measured points are in the robot's base frame (base at the origin, undeformed along +z), in metres.

``morphnet-measure`` (:func:`measure`): the persistence labels of the points and the fit, with warnings
where the points are implausible for the robot (:func:`plausibility`: beyond its reach, χ²/dof ≫ 1 — other
units, another frame, another column order), its JSON records, arrays and table (:class:`MeasureResult`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from enum import IntEnum
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch import Tensor

from morphnet.morphology import morse
from morphnet.morphology import points as morse_points
from morphnet.morphology.measurements import point_features, reach_warnings, validate_points
from morphnet.physics.equilibrium import Equilibrium, SolverOptions
from morphnet.physics.feasible import FeasibleSet
from morphnet.physics.linalg import spd_solve
from morphnet.physics.loads.tip import TipForce
from morphnet.physics.scene import Scene
from morphnet.physics.sensitivity import forward_sensitivity, output_jacobian
from morphnet.sensing import fused
from morphnet.util.options import from_mapping

if TYPE_CHECKING:
    from morphnet.learning.surrogate import Prediction, Surrogate

__all__ = [
    "BACKENDS",
    "CHI2_WARNING",
    "MEASURE_FORMAT",
    "FitOptions",
    "FitResult",
    "FitStatus",
    "MeasureResult",
    "PointLabellerConfig",
    "Pool",
    "classify_points",
    "fit",
    "fit_warnings",
    "initial_pool",
    "measure",
    "min_points",
    "plausibility",
    "uses_kernel",
    "with_tip_force",
]

MEASURE_FORMAT = "morphnet-measure"
BACKENDS = ("auto", "torch", "fused")
"""Execution paths of :func:`fit` (:attr:`FitOptions.backend`)."""
CHI2_WARNING = 10.0
"""χ²/dof above which a fit is reported implausible: the points are ~3× farther from the model than the noise
says (another unit, frame or column order, too small a σ, or an unmodelled load)."""


class FitStatus(IntEnum):
    """Per-sample outcome of :func:`fit`."""

    CONVERGED = 0
    """The relative decrease of χ² or the step fell below the tolerances."""
    MAX_ITER = 1
    """Iteration budget spent (the state is the best found, on a stable equilibrium)."""
    STALLED = 2
    """No step decreased χ² even with the largest damping (a local minimum at the admissible set's edge, or
    a non-smooth point of the correspondence)."""


@dataclass
class FitOptions:
    """Knobs of :func:`fit` (each is documented where it is declared)."""

    tip_force: bool = False
    """Also estimate a dead tip force (N)."""
    force_scale: float | None = None
    """Scale (N) of the tip-force unknowns; None = ``EI/L²``."""
    starts: int = 2
    """Pool shapes each sample is fitted from (the best of them is kept)."""
    pool: int = 256
    """Size of the pool of equilibria the starts are chosen from (:func:`initial_pool`)."""
    pool_points: int = 12
    """Measured points (evenly spread) the pool is ranked on."""
    seed: int = 0
    """Seed of the pool's Sobol sample."""
    max_iter: int = 40
    """Levenberg–Marquardt iterations."""
    ftol: float = 1e-3
    """Converged when an accepted step decreases χ² by less than this (absolute: a decrease of 10⁻³ moves
    the parameters by a few hundredths of their standard deviation; along a flat, curved valley of an
    unidentifiable actuation the iterations could otherwise crawl on for ever)."""
    xtol: float = 1e-9
    """Or when the accepted step is below this (scaled actuation units)."""
    damping: float = 1e-3
    """Initial Levenberg–Marquardt factor."""
    backend: str = "auto"
    """``"torch"`` (the batched reference path), ``"fused"`` (the per-pair compiled kernel of
    :mod:`morphnet.sensing.fused`: planar scenes without a point-dipole field) or ``"auto"``: fused where it
    covers the scene and numba imports, else torch."""

    @classmethod
    def from_mapping(cls, data: dict[str, Any], where: str = "fit") -> FitOptions:
        """Options from a config mapping; an unknown key or bad value is a ``ValueError`` naming it."""
        return from_mapping(cls, data, where)

    def __post_init__(self) -> None:
        for name in ("starts", "pool", "pool_points", "max_iter"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)!r}")
        if self.backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {self.backend!r}")
        if self.starts > self.pool:
            raise ValueError(f"starts ({self.starts}) must not exceed pool ({self.pool})")
        for name in ("ftol", "xtol", "damping"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ValueError(f"{name} must be positive, got {getattr(self, name)!r}")
        if self.force_scale is not None and not (math.isfinite(self.force_scale) and self.force_scale > 0):
            raise ValueError(f"force_scale must be positive, got {self.force_scale!r}")


@dataclass
class FitResult:
    """Fitted states of a batch; every field is per sample (first axis).

    Attributes:
        u: ``(B, n_u)`` fitted actuation of the scene (SI, :attr:`names` order without the force).
        force: ``(B, d)`` fitted tip force (N; planar ``(F_x, F_z)``) or None.
        params: ``(B, n_x)`` all fitted parameters (``u`` then the force), SI.
        covariance: ``(B, n_x, n_x)`` Gauss–Newton covariance of ``params`` (pseudo-inverse where not
            identifiable).
        std: ``(B, n_x)`` standard deviations (``inf`` for parameters an unidentifiable direction moves).
        information: ``(B, n_x, n_x)`` ``JᵀWJ`` in SI units (Fisher information; singular where not
            identifiable, e.g. equal tensions of three tendons at 120°).
        identifiable: ``(B,)`` bool, ``JᵀWJ`` has full rank (relative eigenvalue floor 1e-10).
        at_bound: ``(B,)`` bool, a bound of the admissible set is active (the covariance then describes
            the free directions only).
        tip: ``(B, 3)`` fitted tip position (m); tip_covariance: ``(B, 3, 3)`` its covariance (m², always
            finite: the tip is observable even where the actuation is not).
        chi2: ``(B,)`` χ² of the fit; dof: ``(B,)`` its degrees of freedom; rms: ``(B,)`` RMS distance of
            the points to the fitted centreline (m).
        p_value: ``(B,)`` ``P(χ²_dof ≥ chi2)`` (small: the model or the noise level does not explain the
            points).
        arclength: ``(B, K)`` arc length on the fitted centreline of each point's projection (m).
        residuals: ``(B, K, 3)`` ``q_k − c(s_k)`` (m).
        equilibrium: the fitted :class:`~morphnet.physics.equilibrium.Equilibrium` (of the scene with the tip
        force
            when one is fitted).
        labels: ``{strategy: MorseResult}`` of the fitted shape.
        status: ``(B,)`` :class:`FitStatus` codes; iterations: ``(B,)`` iterations of the kept start.
        names: parameter names (``params`` columns).
    """

    u: Tensor
    force: Tensor | None
    params: Tensor
    covariance: Tensor
    std: Tensor
    information: Tensor
    identifiable: Tensor
    at_bound: Tensor
    tip: Tensor
    tip_covariance: Tensor
    chi2: Tensor
    dof: Tensor
    rms: Tensor
    p_value: Tensor
    arclength: Tensor
    residuals: Tensor
    equilibrium: Equilibrium
    labels: dict[str, morse.MorseResult]
    status: Tensor
    iterations: Tensor
    names: tuple[str, ...]

    @property
    def converged(self) -> Tensor:
        return self.status == FitStatus.CONVERGED

    def __len__(self) -> int:
        return self.u.shape[0]


# ------------------------------------------------------------------------------------------ scene


def with_tip_force(scene: Scene) -> Scene:
    """The scene with an extra unbounded dead tip force (its actuation after the scene's own).

    Raises:
        ValueError: the scene already has a tip force (fit its actuation instead).
    """
    if any(isinstance(load, TipForce) for load in scene.loads):
        raise ValueError("tip_force: the scene already has a tip force; its actuation is fitted as it is")
    return Scene(scene.robot, scene.magnets, (*scene.loads, TipForce()), name=f"{scene.name}+tip_force")


def _setup(scene: Scene, opts: FitOptions) -> tuple[Scene, FeasibleSet]:
    """The fitted scene (with the tip force if asked) and its admissible set (one pair): the scene's bounds;
    the force unbounded, scaled by ``force_scale`` (default ``EI/L²``)."""
    model = with_tip_force(scene) if opts.tip_force else scene
    lo, hi = model.bounds
    fmax = model.field_max
    fs = FeasibleSet.build(model, lo[None], hi[None], np.array([fmax if fmax is not None else np.inf]))
    scale = fs.scale.clone()
    scale[scene.actuation_dim :] = opts.force_scale or scene.ei_ref / scene.length**2
    return model, replace(fs, scale=scale)


# ------------------------------------------------------------------------------------------- pool


@dataclass
class Pool:
    """Equilibria the fits start from.

    Attributes:
        x: ``(P, n_x)`` scaled parameters (force zero); theta: ``(P, N, d)``; positions: ``(P, N + 2, 3)`` m.
    """

    x: Tensor
    theta: Tensor
    positions: Tensor


def initial_pool(scene: Scene, options: FitOptions | None = None) -> Pool:
    """Default-branch equilibria of a Sobol sample (``options.pool`` actuations, ``options.seed``) of the
    admissible set, the rest state first, the tip force (if fitted) zero; stable ones kept. Build it once
    to fit several batches of the same scene and options."""
    opts = options or FitOptions()
    model, fs = _setup(scene, opts)
    x = fs.sample(opts.pool, seed=opts.seed)
    x[:, scene.actuation_dim :] = 0.0
    x = fs.project(torch.cat([x.new_zeros(1, x.shape[1]), x[:-1]]))  # EPM positions kept away from the base
    eq = model.solve(fs.to_u(x))
    ok = eq.converged & eq.stable
    return Pool(x[ok], eq.theta[ok], eq.positions[ok])


# ----------------------------------------------------------------------------------- correspondence


@dataclass
class _Projection:
    segment: Tensor  # (B, K) long
    alpha: Tensor  # (B, K) position in the segment, [0, 1]
    residual: Tensor  # (B, K, 3) q − c(s)
    tangent: Tensor  # (B, K, 3) unit segment direction
    interior: Tensor  # (B, K) bool: 0 < alpha < 1
    arclength: Tensor  # (B, K)


def _segment_distances(q: Tensor, a: Tensor, d: Tensor) -> Tensor:
    """Squared distances ``(B, K, S)`` of points ``q (B, K, 3)`` to segments ``a + t d``, ``t ∈ [0, 1]``
    (``a, d: (B, S, 3)``), from two batched matrix products (``|q − a − t d|²`` expanded; accurate to
    round-off of ``|q|²``, enough to pick the closest segment). Zero-length segments (the Gauss layout's
    load links) are never the closest: their point is the end of a neighbour."""
    dd = (d * d).sum(-1)[:, None]
    qd = torch.bmm(q, d.transpose(1, 2)) - (a * d).sum(-1)[:, None]  # (q − a)·d
    t = (qd / dd.clamp_min(torch.finfo(dd.dtype).tiny)).clamp(0.0, 1.0)
    qa = torch.bmm(q, a.transpose(1, 2))
    dist = (q * q).sum(-1, keepdim=True) - 2 * qa + (a * a).sum(-1)[:, None] - 2 * t * qd + t * t * dd
    return dist.masked_fill(dd == 0, math.inf)


def _project(q: Tensor, nodes: Tensor) -> _Projection:
    """Closest points of measured points ``q (B, K, 3)`` on polylines ``nodes (B, P, 3)``."""
    a = nodes[:, :-1]
    d = nodes[:, 1:] - a  # (B, S, 3)
    seg = _segment_distances(q, a, d).argmin(-1)  # (B, K)
    take = seg[..., None].expand(-1, -1, 3)
    a_s, d_s = a.gather(1, take), d.gather(1, take)
    length = torch.linalg.vector_norm(d, dim=-1)
    ls = length.gather(1, seg)
    alpha = (((q - a_s) * d_s).sum(-1) / (ls * ls)).clamp(0.0, 1.0)
    residual = q - a_s - alpha[..., None] * d_s
    start = torch.cat([length.new_zeros(length.shape[0], 1), length.cumsum(1)[:, :-1]], 1)
    arclength = start.gather(1, seg) + alpha * ls
    return _Projection(seg, alpha, residual, d_s / ls[..., None], (alpha > 0) & (alpha < 1), arclength)


def _chi2(proj: _Projection, weight: Tensor) -> Tensor:
    return ((proj.residual * proj.residual).sum(-1) * weight).sum(-1)


# ------------------------------------------------------------------------------------------- state


@dataclass
class _State:
    x: Tensor  # (P, n_x)
    theta: Tensor  # (P, N, d)
    chi2: Tensor  # (P,)
    normal: Tensor  # (P, n_x, n_x)  Jᵀ W J
    gradient: Tensor  # (P, n_x)  Jᵀ W r  (descent direction of χ²/2)
    lm: Tensor  # (P,)


def _linearise(
    model: Scene, fs: FeasibleSet, x: Tensor, theta: Tensor, q: Tensor, weight: Tensor
) -> tuple[Tensor, Tensor, Tensor, _Projection, Tensor]:
    """χ², ``JᵀWJ``, ``JᵀWr``, the projection and the tip's Jacobian ``(P, 3, n_x)`` at equilibria ``theta``
    of parameters ``x``."""
    sens, _ = forward_sensitivity(model, theta, fs.to_u(x))
    sens = sens * fs.scale
    length = model.length
    nodes, jac = output_jacobian(lambda th: model.pose(th).points.flatten(1) * length, theta, sens)
    nodes = nodes.reshape(x.shape[0], -1, 3)
    jac = jac.reshape(x.shape[0], -1, 3, x.shape[1])
    proj = _project(q, nodes)
    take = proj.segment[..., None, None].expand(-1, -1, 3, x.shape[1])
    a = proj.alpha[..., None, None]
    jc = (1 - a) * jac.gather(1, take) + a * jac.gather(1, take + 1)  # (P, K, 3, n_x)
    t = proj.tangent[..., None]
    along = (t * jc).sum(2, keepdim=True)
    jc = torch.where(proj.interior[..., None, None], jc - t * along, jc)
    w = weight[..., None, None]
    normal = torch.einsum("pkai,pkaj->pij", jc * w, jc)
    gradient = torch.einsum("pkai,pka->pi", jc * w, proj.residual)
    return _chi2(proj, weight), normal, gradient, proj, jac[:, -1]


def _torch_linearisation(
    model: Scene, fs: FeasibleSet, x: Tensor, theta: Tensor, q: Tensor, weight: Tensor
) -> tuple[Tensor, ...]:
    """:func:`_linearise` as the result needs it: χ², ``JᵀWJ``, ``JᵀWr``, the points' ``interior`` flags,
    ``residual`` and ``arclength``, the tip's Jacobian."""
    chi2, normal, gradient, proj, tip_jac = _linearise(model, fs, x, theta, q, weight)
    return chi2, normal, gradient, proj.interior, proj.residual, proj.arclength, tip_jac


def _fused_linearisation(
    kernel: fused.FusedFit, x: Tensor, theta: Tensor, q: Tensor, weight: Tensor
) -> tuple[Tensor, ...]:
    """:func:`_torch_linearisation` from the compiled kernel."""
    lin = fused.linearise(kernel, x, theta, q, weight)
    interior = (lin.alpha > 0) & (lin.alpha < 1)
    return lin.chi2, lin.normal, lin.gradient, interior, lin.residual, lin.arclength, lin.tip


def _step(state: _State, fs: FeasibleSet) -> Tensor:
    """Levenberg–Marquardt step on the free subspace of the admissible set (scaled units)."""
    proj = fs.free_projector(state.x, -state.gradient)
    n = state.x.shape[1]
    eye = torch.eye(n, dtype=state.x.dtype).expand_as(state.normal)
    diag = torch.diagonal(state.normal, dim1=1, dim2=2)
    floor = 1e-9 * diag.sum(-1, keepdim=True) / n + torch.finfo(state.x.dtype).tiny
    damp = torch.diag_embed(state.lm[:, None] * (diag + floor))
    m = proj @ (state.normal + damp) @ proj + (eye - proj)
    step, _ = spd_solve(m, (proj @ state.gradient[..., None])[..., 0])
    return (proj @ step[..., None])[..., 0]


def _iterate(
    model: Scene, fs: FeasibleSet, q: Tensor, weight: Tensor, state: _State, opts: FitOptions
) -> tuple[Tensor, Tensor]:
    """Levenberg–Marquardt iterations of every pair (in place); returns status and iterations ``(P,)``."""
    p = state.x.shape[0]
    status = torch.full((p,), int(FitStatus.MAX_ITER), dtype=torch.long)
    iterations = torch.zeros(p, dtype=torch.long)
    active = torch.ones(p, dtype=torch.bool)
    for _ in range(opts.max_iter):
        idx = active.nonzero()[:, 0]
        if idx.numel() == 0:
            break
        sub = _State(
            state.x[idx],
            state.theta[idx],
            state.chi2[idx],
            state.normal[idx],
            state.gradient[idx],
            state.lm[idx],
        )
        fsi = fs.select(idx)
        dx = _step(sub, fsi)
        xt = fsi.project(sub.x + torch.nan_to_num(dx))
        moved = (xt - sub.x).abs().amax(-1)
        eq = model.solve(fsi.to_u(xt), theta0=sub.theta, options=_TRACK)
        iterations[idx] += 1
        ok = eq.converged & eq.stable
        trial = torch.where(ok, _chi2(_project(q[idx], eq.positions), weight[idx]), math.inf)
        tiny = moved <= opts.xtol
        better = ok & (trial < sub.chi2) & (moved > 0)
        acc = idx[better]
        if acc.numel():
            chi2, normal, gradient, _, _ = _linearise(
                model, fs.select(acc), xt[better], eq.theta[better], q[acc], weight[acc]
            )
            done = (sub.chi2[better] - chi2 <= opts.ftol) | tiny[better]
            state.x[acc], state.theta[acc], state.chi2[acc] = xt[better], eq.theta[better], chi2
            state.normal[acc], state.gradient[acc] = normal, gradient
            status[acc[done]] = int(FitStatus.CONVERGED)
            active[acc[done]] = False
        state.lm[acc] = (state.lm[acc] / 3).clamp(min=1e-12)
        rej = idx[~better]
        state.lm[rej] = state.lm[rej] * 4
        status[rej[tiny[~better]]] = int(FitStatus.CONVERGED)  # the step to the optimum is below xtol
        stalled = rej[~tiny[~better] & (state.lm[rej] > 1e10)]
        status[stalled] = int(FitStatus.STALLED)
        active[rej[tiny[~better]]] = False
        active[stalled] = False
    return status, iterations


_TRACK = SolverOptions(method="direct", max_iter=50)
"""The warm solves of the trial actuations (each fit follows its branch from the previous iterate)."""


def uses_kernel(scene: Scene, options: FitOptions | None = None) -> bool:
    """Whether :attr:`FitOptions.backend` selects the compiled kernel (:mod:`morphnet.sensing.fused`) for fits
    of ``scene`` with these options (``ValueError`` where ``backend="fused"`` does not cover them)."""
    opts = options or FitOptions()
    return _kernel_covers(with_tip_force(scene) if opts.tip_force else scene, opts)


def _kernel_covers(model: Scene, opts: FitOptions) -> bool:
    if opts.backend == "torch":
        return False
    reason = fused.supports(model)
    if opts.backend == "fused" and reason is not None:
        raise ValueError(f"backend='fused' does not cover this fit: {reason}")
    return reason is None and fused.available()


# -------------------------------------------------------------------------------------------- input


def _inputs(points: Any, sigma: Any, mask: Any) -> tuple[Tensor, Tensor]:
    """Points ``(B, K, 3)`` float64 (masked points zeroed) and weights ``1/σ_k²`` ``(B, K)`` (0 masked)."""
    q, m = validate_points(points, mask)
    b, k = q.shape[:2]
    s = torch.as_tensor(sigma, dtype=torch.float64)
    if s.ndim == 0 or s.shape == (b,):
        s = s.reshape(-1, 1).expand(b, k)
    if s.shape != (b, k) or bool((m & ~(torch.isfinite(s) & (s > 0))).any()):
        raise ValueError(
            f"sigma must be positive and finite: a float, ({b},) or ({b}, {k}), got shape {tuple(s.shape)}"
        )
    weight = torch.where(m, 1.0 / torch.where(m, s, 1.0) ** 2, 0.0)
    return torch.where(m[..., None], q, 0.0), weight


def _rank_pool(
    pool: Pool,
    q: Tensor,
    weight: Tensor,
    n_points: int,
    starts: int,
    shortlist: int = 16,
    kernel: bool = False,
) -> Tensor:
    """Indices ``(B, starts)`` of the pool shapes closest to every measurement: the weighted sum of squared
    distances of ``n_points`` evenly spread valid points to the shape's centreline.

    Two stages: the distances of every other point to every other link end point of each shape (one
    matrix product over the whole pool) pick a shortlist, whose exact point-to-segment distances
    (:func:`_segment_distances`) of all ``n_points`` rank the starts; ``kernel``: both stages compiled
    (:func:`morphnet.sensing.fused.rank`).
    """
    b, k = weight.shape
    order = torch.argsort((weight == 0).to(torch.int8), dim=1, stable=True)
    n = (weight > 0).sum(1)
    frac = torch.linspace(0, 1, min(n_points, k), dtype=torch.float64)
    sel = order.gather(1, torch.round(frac[None] * (n[:, None] - 1)).long())
    qs, ws = q.gather(1, sel[..., None].expand(-1, -1, 3)), weight.gather(1, sel)
    if kernel:
        return fused.rank(qs, ws, pool.positions, shortlist, starts)
    n_pool, n_nodes = pool.positions.shape[:2]
    sparse = torch.cat([pool.positions[:, ::2], pool.positions[:, -1:]], 1)
    nodes = sparse.reshape(-1, 3)
    short = min(max(shortlist, starts), n_pool)
    coarse = []
    for r0 in range(0, b, 64):
        qc, wc = qs[r0 : r0 + 64, ::2], ws[r0 : r0 + 64, ::2]
        d2 = (qc * qc).sum(-1, keepdim=True) - 2 * qc @ nodes.T + (nodes * nodes).sum(-1)  # (b, m, P·nodes)
        d2 = d2.reshape(qc.shape[0], qc.shape[1], n_pool, sparse.shape[1]).amin(-1)
        coarse.append((d2 * wc[..., None]).sum(1).topk(short, dim=1, largest=False).indices)
    cand = torch.cat(coarse)  # (B, short)
    shapes = pool.positions[cand]  # (B, short, nodes, 3)
    a = shapes[:, :, :-1].reshape(b, -1, 3)
    d = (shapes[:, :, 1:] - shapes[:, :, :-1]).reshape(b, -1, 3)
    d2 = _segment_distances(qs, a, d).reshape(b, qs.shape[1], short, n_nodes - 1).amin(-1)
    best = (d2 * ws[..., None]).sum(1).topk(starts, dim=1, largest=False).indices
    return cand.gather(1, best)


# ------------------------------------------------------------------------------------------ public


def fit(
    scene: Scene,
    points: Tensor | Any,
    sigma: float | Tensor,
    *,
    mask: Tensor | None = None,
    options: FitOptions | None = None,
    pool: Pool | None = None,
    strategies: tuple[str, ...] = ("initial", "distal", "max"),
    **overrides: Any,
) -> FitResult:
    """Fits actuation (and optionally a tip force) and equilibrium to measured centreline points.

    Args:
        scene: the robot's scene.
        points: ``(B, K, 3)`` measured points (m) in the base frame; any part of the robot, any spacing.
        sigma: isotropic noise standard deviation of the points (m): a float, ``(B,)`` or ``(B, K)``.
        mask: optional ``(B, K)`` bool, False for points to ignore (they may hold NaN).
        options: :class:`FitOptions`; keyword ``overrides`` replace its fields.
        pool: starting shapes (:func:`initial_pool` with the same options); built if None.
        strategies: Morse strategies of the fitted shape's labels
        (:func:`morphnet.morphology.morse.describe`).

    Returns:
        :class:`FitResult`.

    Raises:
        ValueError: bad points, sigma or mask (naming the field), a curve with fewer valid points than
            :func:`min_points`, bad options.
    """
    opts = options or FitOptions()
    bad = [s for s in strategies if s not in morse.STRATEGIES]
    if bad:
        raise ValueError(f"strategies: unknown strategy {bad[0]!r} (one of {', '.join(morse.STRATEGIES)})")
    if overrides:
        opts = replace(opts, **overrides)
    q, weight = _inputs(points, sigma, mask)
    b = q.shape[0]
    model, fs_one = _setup(scene, opts)
    _require_points(model, weight > 0)
    kernel = _kernel_covers(model, opts)
    if pool is None:
        pool = initial_pool(scene, opts)
    if pool.x.shape[1] != model.actuation_dim:
        raise ValueError(f"pool: built for {pool.x.shape[1]} parameters, the fit has {model.actuation_dim}")
    if pool.theta.shape[1:] != (model.n_joints, model.dof):
        raise ValueError(f"pool: built for {pool.theta.shape[1]} joints, the robot has {model.n_joints}")
    if pool.x.shape[0] < opts.starts:
        raise ValueError(f"pool: {pool.x.shape[0]} stable start(s), fewer than starts={opts.starts}")
    start = _rank_pool(pool, q, weight, opts.pool_points, opts.starts, kernel=kernel).reshape(-1)  # (B·S,)
    owner = torch.arange(b).repeat_interleave(opts.starts)
    fs = fs_one.select(torch.zeros(owner.numel(), dtype=torch.long))
    x0, th0 = pool.x[start].clone(), pool.theta[start].clone()
    if kernel:
        compiled = fused.FusedFit.build(model, fs_one, _TRACK)
        codes = (int(FitStatus.CONVERGED), int(FitStatus.MAX_ITER), int(FitStatus.STALLED))
        x, theta, chi2, status, iterations = fused.run(
            compiled, q, weight, owner, x0, th0, (opts.damping, opts.ftol, opts.xtol), opts.max_iter, codes
        )
    else:
        qp, wp = q[owner], weight[owner]
        chi2, normal, gradient, _, _ = _linearise(model, fs, x0, th0, qp, wp)
        state = _State(x0, th0, chi2, normal, gradient, torch.full_like(chi2, opts.damping))
        status, iterations = _iterate(model, fs, qp, wp, state, opts)
        x, theta, chi2 = state.x, state.theta, state.chi2
    # keep the best start of every sample
    best = chi2.reshape(b, opts.starts).argmin(1) + torch.arange(b) * opts.starts
    x, theta = x[best], theta[best]
    lin = (
        _fused_linearisation(compiled, x, theta, q, weight)
        if kernel
        else _torch_linearisation(model, fs.select(best), x, theta, q, weight)
    )
    status, iterations = status[best], iterations[best]
    return _result(scene, model, fs.select(best), x, theta, lin, weight, opts, status, iterations, strategies)


def _result(
    scene: Scene,
    model: Scene,
    fs: FeasibleSet,
    x: Tensor,
    theta: Tensor,
    lin: tuple[Tensor, ...],
    weight: Tensor,
    opts: FitOptions,
    status: Tensor,
    iterations: Tensor,
    strategies: tuple[str, ...],
) -> FitResult:
    """Covariance, goodness of fit and labels of the fitted states ``x, theta`` from their linearisation
    ``lin`` (:func:`_torch_linearisation`)."""
    from scipy.stats import chi2 as chi2_dist

    chi2, normal, gradient, interior, residual, arclength, tip_jac = lin
    eq = model.solve(fs.to_u(x), theta0=theta, options=SolverOptions(method="direct"))
    n_u, n_x = scene.actuation_dim, x.shape[1]
    scale = fs.scale
    evals, evecs = torch.linalg.eigh(normal)
    top = evals.amax(-1, keepdim=True).clamp_min(torch.finfo(x.dtype).tiny)
    good = evals > 1e-10 * top
    inv = torch.where(good, 1.0 / evals.clamp_min(torch.finfo(x.dtype).tiny), 0.0)
    cov_x = (evecs * inv[:, None]) @ evecs.transpose(1, 2)
    cov = cov_x * scale[None, :, None] * scale[None, None, :]
    null = ((evecs * (~good)[:, None]).abs() > 1e-6).any(-1)  # parameters touched by a null direction
    std = torch.where(null, math.inf, torch.diagonal(cov, dim1=1, dim2=2).clamp_min(0).sqrt())
    at_bound = (fs.free_projector(x, -gradient) - torch.eye(n_x, dtype=x.dtype)).abs().amax((1, 2)) > 1e-9
    valid = weight > 0
    dof = (torch.where(interior, 2, 3) * valid).sum(1) - n_x
    params = fs.to_u(x)
    d2 = (residual * residual).sum(-1)
    rms = ((d2 * valid).sum(1) / valid.sum(1)).sqrt()
    p_value = torch.as_tensor(chi2_dist.sf(chi2.numpy(), np.maximum(dof.numpy(), 1)), dtype=x.dtype)
    return FitResult(
        u=params[:, :n_u],
        force=params[:, n_u:] if opts.tip_force else None,
        params=params,
        covariance=cov,
        std=std,
        information=normal / scale[None, :, None] / scale[None, None, :],
        identifiable=good.all(-1),
        at_bound=at_bound,
        tip=eq.positions[:, -1],
        tip_covariance=tip_jac @ cov_x @ tip_jac.transpose(1, 2),
        chi2=chi2,
        dof=dof,
        rms=rms,
        p_value=p_value,
        arclength=torch.where(valid, arclength, math.nan),
        residuals=torch.where(valid[..., None], residual, math.nan),
        equilibrium=eq,
        labels=morse.label_all(eq.tangents, strategies),
        status=status,
        iterations=iterations,
        names=tuple(model.actuation_names),
    )


def classify_points(surrogate: Surrogate, points: Tensor | Any) -> Prediction:
    """Morse classes of measured shapes predicted by a surrogate trained on noisy-measurement inputs
    (``data.inputs=points``, :class:`~morphnet.learning.datamodule.DataConfig`).

    Args:
        surrogate: a :class:`~morphnet.learning.surrogate.Surrogate` whose metadata ``inputs.kind`` is
        ``points``. points: ``(B, K, 3)`` measured points (m), base frame, proximal to distal, all finite.

    Returns:
        The surrogate's :class:`~morphnet.learning.surrogate.Prediction` on the points' features
        (:func:`~morphnet.morphology.measurements.point_features`).
    """
    inputs = surrogate.metadata.get("inputs") or {"kind": "actuation"}
    if inputs.get("kind") != "points":
        raise ValueError("surrogate: trained on actuations, not on measured points (data.inputs=points)")
    q, _ = _inputs(points, 1.0, None)
    scene = surrogate.scene()
    return surrogate.predict(point_features(q, int(inputs["features"]), scene.length, scene.planar))


# ------------------------------------------------------------------------------------------ plausibility
def min_points(n_params: int) -> int:
    """Valid points a curve needs to fit ``n_params`` parameters with a goodness of fit: one more than the
    parameters (a point inside a segment constrains its normal offset only, one direction in a plane)."""
    return int(n_params) + 1


def _require_points(model: Scene, valid: Tensor) -> None:
    """A ``ValueError`` naming the first curve with fewer valid points ``(B, K)`` than the fit of ``model``'s
    parameters needs (:func:`min_points`)."""
    need = min_points(model.actuation_dim)
    n_valid = valid.sum(1)
    if bool((n_valid < need).any()):
        i = int((n_valid < need).nonzero()[0, 0])
        raise ValueError(
            f"points: curve {i} has {int(n_valid[i])} valid point(s); fitting {model.actuation_dim} "
            f"parameters ({', '.join(model.actuation_names)}) with a goodness of fit needs at least {need}"
        )


def fit_warnings(res: FitResult, threshold: float = CHI2_WARNING) -> list[str]:
    """Warnings (one line) where fits have ``χ²/dof > threshold``: the model with the given noise does not
    explain the points."""
    ratio = res.chi2 / res.dof.clamp_min(1)
    bad = (ratio > threshold).nonzero()[:, 0]
    if bad.numel() == 0:
        return []
    worst = int(bad[ratio[bad].argmax()])
    if bad.numel() == 1:
        where = f"curve {worst}: χ²/dof = {float(ratio[worst]):.3g}"
    else:
        where = f"{bad.numel()} of {len(res)} curves: χ²/dof up to {float(ratio[worst]):.3g} (curve {worst})"
    return [
        f"{where} ≫ 1: the robot's equilibria do not explain the points at this noise level: check the "
        "units (metres), the frame (base at the origin, undeformed robot along +z), the column order "
        "(x, y, z), the noise σ, or an unmodelled load (fit.tip_force=true)"
    ]


def plausibility(
    scene: Scene, points: Any, noise: float, mask: Any = None, result: FitResult | None = None
) -> list[str]:
    """Warning lines about measured points implausible for ``scene``'s robot: points beyond its reach
    (:func:`~morphnet.morphology.measurements.reach_warnings`) and, given the fit, ``χ²/dof ≫ 1``
    (:func:`fit_warnings`)."""
    out = reach_warnings(points, mask, scene.length, float(noise))
    if result is not None:
        out += fit_warnings(result)
    return out


# ------------------------------------------------------------------------------------------ measure
@dataclass(frozen=True)
class PointLabellerConfig:
    """Knobs of :func:`morphnet.morphology.points.describe_points`: persistence threshold ``factor`` and
    ambiguity ``tol`` in noise scales, tangent ``window`` in noise scales, ``max`` search depth."""

    factor: float = morse_points.FACTOR
    tol: float = morse_points.TOL
    window: float = morse_points.WINDOW
    max_level: int = 7
    max_cells: int = 1024


def _finite(x: float | Tensor) -> float | None:
    return float(x) if math.isfinite(float(x)) else None


@dataclass
class MeasureResult:
    """Persistence labels of measured points and the fitted state of each curve (:func:`measure`).

    Attributes:
        labels: ``{strategy: PointsResult}`` of the points. fit: the :class:`FitResult`.
        noise: σ (m). strategies: the strategies. warnings: :func:`plausibility` lines.
        label_seconds, fit_seconds: wall times.
    """

    labels: dict[str, morse_points.PointsResult]
    fit: FitResult
    noise: float
    strategies: tuple[str, ...]
    warnings: list[str] = field(default_factory=list)
    label_seconds: float = 0.0
    fit_seconds: float = 0.0

    def __len__(self) -> int:
        return len(self.fit)

    def records(self) -> list[dict[str, Any]]:
        """One JSON record per curve (``null``: unbounded, e.g. the std of an unidentifiable actuation)."""
        res = self.fit
        tip_std = torch.diagonal(res.tip_covariance, dim1=1, dim2=2).clamp_min(0).sqrt()
        out = []
        for b in range(len(res)):
            lab = {}
            for s in self.strategies:
                p, f = self.labels[s], res.labels[s]
                arcs = p.critical_arclengths()[b]
                lab[s] = {
                    "points": {
                        "count": int(p.count[b]),
                        "class": morse.class_name(int(p.count[b]), s),
                        "ambiguous": bool(p.ambiguous[b]),
                        "margin_sigma": _finite(p.margin[b]),
                        "upper": int(p.upper[b]),
                        "exact": bool(p.exact[b]),
                        "critical_arclength_m": [float(a) for a in arcs[torch.isfinite(arcs)]],
                    },
                    "fitted": {
                        "count": int(f.count[b]),
                        "class": morse.class_name(int(f.count[b]), s),
                        "ambiguous": bool(f.ambiguous[b]),
                    },
                }
            out.append(
                {
                    "curve": b,
                    "labels": lab,
                    "fit": {
                        "params": {n: float(res.params[b, i]) for i, n in enumerate(res.names)},
                        "std": {n: _finite(res.std[b, i]) for i, n in enumerate(res.names)},
                        "identifiable": bool(res.identifiable[b]),
                        "at_bound": bool(res.at_bound[b]),
                        "status": FitStatus(int(res.status[b])).name.lower(),
                        "chi2": float(res.chi2[b]),
                        "dof": int(res.dof[b]),
                        "p_value": float(res.p_value[b]),
                        "rms_m": float(res.rms[b]),
                        "tip_m": res.tip[b].tolist(),
                        "tip_std_m": tip_std[b].tolist(),
                    },
                }
            )
        return out

    def arrays(self) -> dict[str, np.ndarray]:
        """Every array of the result (the ``measure.h5`` datasets)."""
        res = self.fit
        data: dict[str, np.ndarray] = {
            "params": res.params.numpy(),
            "std": res.std.numpy(),
            "covariance": res.covariance.numpy(),
            "chi2": res.chi2.numpy(),
            "dof": res.dof.numpy(),
            "p_value": res.p_value.numpy(),
            "status": res.status.numpy().astype(np.uint8),
            "tip": res.tip.numpy(),
            "tip_covariance": res.tip_covariance.numpy(),
            "theta": res.equilibrium.theta.numpy(),
            "positions": res.equilibrium.positions.numpy(),
            "arclength": res.arclength.numpy(),
        }
        for s, p in self.labels.items():
            data[f"points/labels/{s}"] = p.count.numpy().astype(np.int16)
            data[f"points/margins/{s}"] = p.margin.numpy()
            data[f"points/ambiguous/{s}"] = p.ambiguous.numpy()
            data[f"points/critical/{s}"] = p.critical.numpy()
            data[f"points/upper/{s}"] = p.upper.numpy().astype(np.int16)
            data[f"fitted/labels/{s}"] = res.labels[s].count.numpy().astype(np.int16)
        return data

    def attrs(self, scene: Scene) -> dict[str, Any]:
        """Root attributes of ``measure.h5``."""
        from morphnet.util.version import __version__

        return {
            "format": MEASURE_FORMAT,
            "scene": scene.name,
            "names": list(self.fit.names),
            "strategies": list(self.strategies),
            "package_version": __version__,
        }

    def document(self, scene: Scene, records: list[dict[str, Any]] | None = None) -> dict[str, Any]:
        """The ``measure.json`` document."""
        curves = self.records() if records is None else records
        return {"format": MEASURE_FORMAT, "scene": scene.name, "noise_m": self.noise, "curves": curves}

    def table(self, records: list[dict[str, Any]] | None = None, stem: str = "measure") -> str:
        """Up to ten curves: class of the points / of the fit per strategy, fitted parameters ± 1σ, χ²/dof."""
        records = self.records() if records is None else records
        strategies = self.strategies
        lines = [
            f"{'curve':>5}  " + "  ".join(f"{s + ' pts/fit':>14}" for s in strategies) + "  fitted (±1σ)"
        ]
        for r in records[:10]:
            classes = []
            for s in strategies:
                pts, fit_ = r["labels"][s]["points"], r["labels"][s]["fitted"]
                classes.append(f"{pts['class'] + ('?' if pts['ambiguous'] else ''):>7}/{fit_['class']:<6}")
            std = r["fit"]["std"]
            fitted = ", ".join(
                f"{n}={v:.4g}±" + (f"{std[n]:.2g}" if std[n] is not None else "∞")
                for n, v in r["fit"]["params"].items()
            )
            chi2 = r["fit"]["chi2"] / max(r["fit"]["dof"], 1)
            lines.append(f"{r['curve']:>5}  {'  '.join(classes)}  {fitted}  χ²/dof={chi2:.2f}")
        if len(records) > 10:
            lines.append(f"… {len(records) - 10} more in {stem}.json")
        return "\n".join(lines) + "\n('?': ambiguous persistence label of the points)"

    def summary(self) -> dict[str, Any]:
        res = self.fit
        return {
            "curves": len(res),
            "fit_seconds": self.fit_seconds,
            "label_seconds": self.label_seconds,
            "converged_rate": float(res.converged.double().mean()),
            "median_chi2_per_dof": float((res.chi2 / res.dof.clamp_min(1)).median()),
        }


def measure(
    scene: Scene,
    points: Any,
    noise: float,
    *,
    mask: Any = None,
    strategies: tuple[str, ...] = ("initial", "distal", "max"),
    labeller: PointLabellerConfig | None = None,
    options: FitOptions | None = None,
) -> MeasureResult:
    """Persistence labels of measured points (:func:`~morphnet.morphology.points.describe_points`) and the
    fitted state of each curve (:func:`fit`), with the :func:`plausibility` warnings of the result.

    Args:
        scene: the robot's scene.
        points: ``(B, K, 3)`` measured points (m), base frame; masked points may hold anything.
        noise: σ (m).
        mask: ``(B, K)`` valid points (None: all).
        strategies: Morse strategies of both labels.
        labeller: knobs of the points' labeller. options: :class:`FitOptions`.

    Raises:
        ValueError: as :func:`fit` (e.g. too few points for the fitted parameters).
    """
    lab = labeller or PointLabellerConfig()
    m = None if mask is None else torch.as_tensor(np.asarray(mask, dtype=bool))
    p = np.asarray(points, dtype=float)
    q = torch.as_tensor(p if m is None else np.where(m.numpy()[..., None], p, 0.0))
    _require_points(
        _setup(scene, options or FitOptions())[0],
        torch.ones(q.shape[:2], dtype=torch.bool) if m is None else m,
    )
    start = time.perf_counter()
    labels = {
        s: morse_points.describe_points(
            q, s, noise=noise, mask=m, factor=lab.factor, tol=lab.tol, window=lab.window,
            max_level=lab.max_level, max_cells=lab.max_cells,
        )
        for s in strategies
    }  # fmt: skip
    label_s = time.perf_counter() - start
    start = time.perf_counter()
    res = fit(scene, q, noise, mask=m, options=options, strategies=strategies)
    fit_s = time.perf_counter() - start
    warn = plausibility(scene, q, noise, m, res)
    return MeasureResult(labels, res, float(noise), tuple(strategies), warn, label_s, fit_s)
