"""Certified Morse labels: an a-posteriori estimate of the discretisation error of each equilibrium shape,
folded into the labeller's margins.

**Error estimate** (:func:`estimate_error`). The PRB tangent of link ``k`` approximates the continuum
tangent ``t(σ_k)`` at the arc length ``σ_k`` where the span of joint ``k`` ends (``σ_0 = 0``, ``σ_N = L``;
every section boundary — point load, rigid segment — is such a point), to second order in the Hencky
layout. The same equilibrium is solved on a companion chain with about half the joints (the same elastic
sections), warm-started from the scene's solution (joint curvatures interpolated within each section).
The companion's frame field is evaluated at the scene's ``σ_k`` by integrating its joint curvatures,
linear within each section (third order, exact on arcs and helices), and the difference is
Richardson-extrapolated: with ``r`` the smallest ratio of joints per section (scene / companion) and the
layout's order ``p``, the error of the scene's tangent is ``∠(t_N, t_c) / (r^p − 1)``, taken as its
largest value over the link and its neighbours and over the links closer to the base (one link's
difference can vanish where the error does not). The same rule gives the tip position error and the error
of ``λ_min``. The companion costs one warm-started direct solve with half the joints.

**Certificate** (:func:`certify_labels`). A label is certified when no curve within the error bounds
``b_k = safety · ê_k`` (plus, for ``distal``, the change of the direction computed from the
Richardson-extrapolated tangents) has another count: every link's sign along the label's direction ``v``
is robust (``asin|v·t_k| > b_k``), and no interval between two link samples can hide extra zeros of the
continuum's ``f(s) = v·t(s)`` (decided from the second differences of ``f``: :func:`_fixed_check`).
The robust ``max`` label (the largest τ-count, docs/physics.md §6.3) is certified differently: no curve within
the bands has another robust label, from the τ-count at its direction with the bands added to ``τ`` and the
robust maximum with them subtracted (:func:`_robust_max_certified`); labels computed at
:func:`certifiable_tau` (twice the bands) are certified wherever they are not ambiguous and the bands are
honest. ``max_exact`` and ``sampled`` also need the count to stay maximal: the largest *relaxed* count (links
within their bands ``|w·t_k| < c_k`` take either sign; the bands add the excursion between samples) over the
sphere (``sampled``: over its directions) must not exceed the label. It is exact at the vertices of the
arrangement of the band circles (planar curves: their in-plane boundary points), found by a fast test for
curves whose bands never overlap three at a time, else enumerated. Links perturbed independently make the
poles of coplanar sections hopeless (every band passes through them), so runs of links coplanar to round-off —
bent in one plane by symmetry, as the continuum is — keep planar perturbations there (:class:`_Groups`). The
sample must also be converged and stable with ``λ_min`` above its own error bound, its companion converged and
stable, and the label not ambiguous.

The safety factor :data:`SAFETY` was chosen from the ratio of true to estimated errors measured against
continuum references (README, "Certified labels and hybrid prediction").
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from morphnet.morphology import fused, morse
from morphnet.physics.equilibrium import Equilibrium, SolverOptions
from morphnet.physics.robot import Discretisation
from morphnet.physics.scene import Scene
from morphnet.physics.so3 import SERIES_BELOW, dot, exp_tangent, rotation_coefficients

__all__ = [
    "SAFETY",
    "DiscretisationError",
    "angle_between",
    "certifiable_tau",
    "certify",
    "certify_labels",
    "companion_scene",
    "estimate_error",
    "label_equilibria",
    "tangents_at_sigma",
    "transfer",
]

SAFETY = 1.5
"""Factor on the estimated errors in the certificate (see the module docstring and the README)."""

_PARALLEL = 1e-9  # |t_p × t_q| below this: the circles of the pair do not cross at isolated points
_CHUNK = 64  # curves per chunk of the relaxed maximum over the sphere
_PAIR_BLOCK = 24  # link pairs per block of candidate vertices
_COPLANAR = 1e-8  # pair normals of three links closer than this (sine): the links lie in one plane
_PARALLEL_PAIR = 1e-7  # |t_k × t_{k+1}| below this: the pair has no plane of its own
_GROUPS = 3  # coplanar groups per curve considered (the longest)
_DISC = 0.1  # largest disc (rad) around a vertex the fast test of the relaxed maximum accepts
_TAU_CAP = 0.25  # largest tolerance (sine) of a certified robust max label


@dataclass
class DiscretisationError:
    """Estimated discretisation error of a batch of equilibria (every field per sample).

    Attributes:
        tangent: ``(B, N + 1)`` angular error (rad) of each link tangent against the continuum tangent at
            its arc length ``σ_k``: the Richardson estimate, its largest value over the link and its
            neighbours and over the links closer to the base (no safety factor; ``inf`` where unknown).
        tip: ``(B,)`` tip position error / L.
        min_eigenvalue: ``(B,)`` error of ``λ_min``.
        extrapolated: ``(B, N + 1, 3)`` Richardson-extrapolated unit tangents at ``σ_k``.
        valid: ``(B,)`` the companion solve converged to a stable state (else every error is ``inf``).
        sigma: ``(N + 1,)`` the arc lengths ``σ_k`` / L.
        inner: ``(N + 1,)`` bool, ``σ_k`` lies inside a section (links ``k − 1, k, k + 1`` sample one smooth
            piece of the continuum: their second difference measures its curvature's variation).
    """

    tangent: Tensor
    tip: Tensor
    min_eigenvalue: Tensor
    extrapolated: Tensor
    valid: Tensor
    sigma: Tensor
    inner: Tensor

    @property
    def max_tangent(self) -> Tensor:
        """``(B,)`` largest tangent error over the links (rad)."""
        return self.tangent.amax(-1)

    def __len__(self) -> int:
        return int(self.tip.shape[0])


# ------------------------------------------------------------------------------------------- companion
def _order(scene: Scene) -> int:
    """Order of the layout's error in N: 2 for Hencky and Gauss with the sections split at point loads (Gauss
    is of order 4 on arcs; 2 bounds it), else 1."""
    robot = scene.robot
    return 2 if robot.layout in ("hencky", "gauss") and robot.split_at_loads else 1


def companion_scene(scene: Scene, n_joints: int | None = None) -> Scene:
    """The scene on a chain with ``n_joints`` joints (default ``⌈N/2⌉``, at least the layout's fewest per
    section)."""
    n = max(-(-scene.n_joints // 2), scene.fewest_joints) if n_joints is None else int(n_joints)
    return scene.with_robot(n_joints=n)


def _section_of(disc: Discretisation, s: np.ndarray) -> np.ndarray:
    """Section index of arc lengths ``s`` inside the sections (e.g. joint span centres)."""
    starts = disc.sections[:, 0]
    return np.searchsorted(starts, s, side="right") - 1


def _spans(disc: Discretisation) -> np.ndarray:
    return disc.joint_spans[:, 1] - disc.joint_spans[:, 0]


def _centres(disc: Discretisation) -> np.ndarray:
    """Where each joint samples the curvature: the centre of its span ``(N,)`` (the joint itself in the
    Hencky layout; a Gauss layout's end joints sit on the section boundary, their spans inside)."""
    return disc.joint_spans.mean(axis=1)


def _neighbours(disc: Discretisation) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each joint, the joints before/after it in its section and their distance, for a curvature slope
    ``(u[next] − u[prev]) / distance`` (0 for a section of one joint)."""
    centre = _centres(disc)
    sec = _section_of(disc, centre)
    n = disc.n_joints
    idx = np.arange(n)
    prev = np.where((idx > 0) & (np.r_[-1, sec[:-1]] == sec), idx - 1, idx)
    nxt = np.where((idx < n - 1) & (np.r_[sec[1:], -1] == sec), idx + 1, idx)
    dist = centre[nxt] - centre[prev]
    return prev, nxt, dist


@dataclass(frozen=True)
class _Map:
    """Index tables between a scene's chain (``N`` joints, ``K = N + 1`` links) and its companion's."""

    warm: np.ndarray  # (N_c, N): companion joint curvatures from the scene's (same section)
    joint: np.ndarray  # (K,) companion joint whose span holds σ_k
    offset: np.ndarray  # (K,) σ_k − start of that span (units of L)
    prev: np.ndarray  # (N_c,) neighbours for the companion's curvature slope
    nxt: np.ndarray
    dist: np.ndarray  # (N_c,) their distance (L); 0 → no slope
    sigma: np.ndarray  # (K,) σ_k / L
    second: np.ndarray  # (K,) the scene's link has both neighbours in its section (second difference)
    factor: float  # 1 / (r^p − 1); inf when the companion is not coarser in every section


def _build_map(
    fine: Discretisation, coarse: Discretisation, length: float, order: int, end_joints: int = 0
) -> _Map:
    """Index tables; ``end_joints``: joints per section beyond its links (the Gauss layout's 1), left out of
    the resolution ratio."""
    if fine.sections.shape != coarse.sections.shape or not np.allclose(
        fine.sections, coarse.sections, rtol=0, atol=1e-12 * length
    ):
        raise ValueError("the companion chain must have the same elastic sections")
    n_f, n_c = fine.n_joints, coarse.n_joints
    at_f, at_c = _centres(fine), _centres(coarse)
    sec_f, sec_c = _section_of(fine, at_f), _section_of(coarse, at_c)
    warm = np.zeros((n_c, n_f))
    for j in range(n_c):
        own = np.flatnonzero(sec_f == sec_c[j])
        xs = at_f[own]
        if own.size == 1:
            warm[j, own[0]] = 1.0
            continue
        k = int(np.clip(np.searchsorted(xs, at_c[j]) - 1, 0, own.size - 2))
        w = float(np.clip((at_c[j] - xs[k]) / (xs[k + 1] - xs[k]), 0.0, 1.0))
        warm[j, own[k]] += 1 - w
        warm[j, own[k + 1]] += w
    sigma = np.r_[0.0, fine.joint_spans[:, 1]]
    lo, hi = coarse.joint_spans[:, 0], coarse.joint_spans[:, 1]
    tol = 1e-9 * length
    joint = np.zeros(sigma.size, dtype=np.int64)
    offset = np.zeros(sigma.size)
    for k, s in enumerate(sigma):
        inside = np.flatnonzero((lo < s - tol) & (s <= hi + tol))
        if inside.size:  # σ strictly after the start of a companion span (at most its end)
            joint[k] = inside[0]
            offset[k] = min(s - lo[inside[0]], hi[inside[0]] - lo[inside[0]])
        else:  # σ at the start of a companion span (the base, or the end of a rigid segment)
            joint[k] = int(np.clip(np.searchsorted(lo, s - tol), 0, n_c - 1))
    counts_f = np.bincount(sec_f, minlength=len(fine.sections)) - end_joints
    counts_c = np.bincount(sec_c, minlength=len(coarse.sections)) - end_joints
    ratio = float(np.min(counts_f / np.maximum(counts_c, 1)))
    factor = 1.0 / (ratio**order - 1.0) if ratio > 1.0 + 1e-12 else math.inf
    prev, nxt, dist = _neighbours(coarse)
    # the scene's link k has a second difference when links k−1, k, k+1 lie in one section: σ_k inside it
    sec_sigma = _section_of(fine, sigma)
    inner = (sigma > fine.sections[np.clip(sec_sigma, 0, None), 0] + tol) & (
        sigma < fine.sections[np.clip(sec_sigma, 0, None), 1] - tol
    )
    return _Map(
        warm=warm,
        joint=joint,
        offset=offset / length,
        prev=prev,
        nxt=nxt,
        dist=dist / length,
        sigma=sigma / length,
        second=inner,
        factor=factor,
    )


def _as3(theta: Tensor) -> Tensor:
    """Joint coordinates ``(B, N, d)`` as rotation vectors ``(B, N, 3)`` (planar: about +y)."""
    if theta.shape[-1] == 3:
        return theta
    z = torch.zeros_like(theta[..., 0])
    return torch.stack((z, theta[..., 0], z), dim=-1)


def _companion_tangents(coarse: Scene, eq_c: Equilibrium, m: _Map) -> Tensor:
    """The companion's tangent field at the scene's ``σ_k``: ``(B, K, 3)``.

    From the start of the companion span that holds ``σ_k``, the frame is rotated by ``∫ u ds`` of a body
    curvature linear within the span (its joint's value, the slope from its neighbours in the section).
    On CPU float64 with numba the arithmetic runs compiled (:mod:`morphnet.morphology.fused`; the sines and
    cosines stay torch's), bit for bit.
    """
    dtype, device = eq_c.theta.dtype, eq_c.theta.device
    h = torch.as_tensor(_spans(coarse.discretisation) / coarse.length, dtype=dtype, device=device)
    j = torch.as_tensor(m.joint, device=device)
    if fused.compiled(eq_c.theta):
        n_b, n_k = eq_c.theta.shape[0], j.numel()
        w, size = eq_c.theta.new_empty(n_b, n_k, 3), eq_c.theta.new_empty(n_b, n_k)
        fused.companion_rotations(
            _as3(eq_c.theta).contiguous().numpy(),
            *(np.ascontiguousarray(x) for x in (h.numpy(), m.prev, m.nxt, m.dist, m.joint, m.offset)),
            w.numpy(),
            size.numpy(),
        )
        small = size < SERIES_BELOW
        ts = torch.where(small, torch.ones_like(size), size)
        out = torch.empty_like(w)
        fused.companion_tangents(
            w.numpy(),
            size.numpy(),
            torch.sin(ts).numpy(),
            torch.cos(ts).numpy(),
            SERIES_BELOW,
            eq_c.frames.contiguous().numpy(),
            np.ascontiguousarray(m.joint),
            out.numpy(),
        )
        return out
    u = _as3(eq_c.theta) / h[None, :, None]  # (B, N_c, 3) body curvature × L
    dist = torch.as_tensor(m.dist, dtype=dtype, device=device)
    slope = (u[:, m.nxt] - u[:, m.prev]) / torch.where(dist > 0, dist, torch.ones_like(dist))[None, :, None]
    slope = torch.where((dist > 0)[None, :, None], slope, torch.zeros_like(slope))
    x = torch.as_tensor(m.offset, dtype=dtype, device=device)[None, :, None]
    hj = h[j][None, :, None]
    w = u[:, j] * x + slope[:, j] * (x * x / 2 - x * hj / 2)
    start = eq_c.frames[:, j]  # frame of the link before companion joint j, (B, K, 3, 3)
    col = exp_tangent(w, rotation_coefficients(w))[..., None, :]  # the tangent column of Exp(w)
    return start[..., 0] * col[..., 0] + start[..., 1] * col[..., 1] + start[..., 2] * col[..., 2]


def _smooth(diff: Tensor) -> Tensor:
    """The largest difference ``(B, K)`` over each link and its neighbours, then over all links from the base
    to it: the Richardson difference of one link can vanish where the error of the scene's chain does not
    (the two error fields are not exactly proportional at N/2), and errors grow from the clamped base."""
    out = diff.clone()
    out[:, 1:] = torch.maximum(out[:, 1:], diff[:, :-1])
    out[:, :-1] = torch.maximum(out[:, :-1], diff[:, 1:])
    return out.cummax(-1).values


def _straight(t: Tensor) -> Tensor:
    """Tangents of the straight robot, shaped like ``t (B, K, 3)``."""
    out = torch.zeros_like(t)
    out[..., 2] = 1.0
    return out


def _map(scene: Scene, other: Scene) -> _Map:
    """:func:`_build_map` from ``scene``'s chain to ``other``'s."""
    end_joints = scene.robot.joints_per_section - 1
    return _build_map(scene.discretisation, other.discretisation, scene.length, _order(scene), end_joints)


def angle_between(a: Tensor, b: Tensor) -> Tensor:
    """Angle between unit vectors ``(..., 3)``, accurate for small angles."""
    return torch.atan2(torch.linalg.vector_norm(torch.linalg.cross(a, b, dim=-1), dim=-1), dot(a, b))


def _transfer(scene: Scene, other: Scene, theta: Tensor, warm: np.ndarray) -> Tensor:
    """Joint coordinates ``(B, N', d)`` of ``other``'s chain from ``scene``'s ``theta (B, N, d)``: the joint
    curvatures (``θ / h``) interpolated within each section (``warm (N', N)``) times the new spans."""
    dtype, device = theta.dtype, theta.device
    h = torch.as_tensor(_spans(scene.discretisation) / scene.length, dtype=dtype, device=device)
    h_o = torch.as_tensor(_spans(other.discretisation) / other.length, dtype=dtype, device=device)
    w = torch.as_tensor(warm, dtype=dtype, device=device)
    # a broadcast product-sum, not einsum: its BLAS kernel rounds differently with the batch size
    curvature = theta / h[None, :, None]
    return (w[None, :, :, None] * curvature[:, None, :, :]).sum(2) * h_o[None, :, None]


def transfer(scene: Scene, other: Scene, theta: Tensor) -> Tensor:
    """A warm start ``(B, N', d)`` on ``other`` (the same robot and loads with another number of joints)
    from equilibria ``theta (B, N, d)`` of ``scene``."""
    m = _map(scene, other)
    return _transfer(scene, other, theta, m.warm)


def tangents_at_sigma(scene: Scene, other: Scene, eq_other: Equilibrium) -> Tensor:
    """``other``'s tangent field ``(B, N + 1, 3)`` at ``scene``'s link arc lengths ``σ_k`` (see
    :func:`estimate_error`); ``other`` has the same sections, any number of joints."""
    m = _map(scene, other)
    return _companion_tangents(other, eq_other, m)


def estimate_error(
    scene: Scene,
    eq: Equilibrium,
    *,
    companion: Scene | None = None,
    options: SolverOptions | None = None,
) -> DiscretisationError:
    """Discretisation error of the equilibria ``eq`` of ``scene`` (see the module docstring).

    Args:
        scene: the scene ``eq`` was solved on.
        eq: its equilibria (any branch rule).
        companion: the coarser chain (default :func:`companion_scene`).
        options: solver options of the companion's warm-started direct solve (dtype and device of
            ``eq`` by default).

    Returns:
        :class:`DiscretisationError`; samples whose companion did not converge to a stable state (or whose
        own state is not finite) have infinite errors.
    """
    comp = companion_scene(scene) if companion is None else companion
    m = _map(scene, comp)
    dtype, device = eq.theta.dtype, eq.theta.device
    if options is None:
        options = SolverOptions(dtype=dtype, device=device)
    finite = torch.isfinite(eq.theta).reshape(len(eq), -1).all(-1)
    theta = torch.where(finite[:, None, None], eq.theta, torch.zeros_like(eq.theta))
    eq_c = comp.solve(eq.actuation, theta0=_transfer(scene, comp, theta, m.warm), options=options)
    valid = finite & eq_c.converged & eq_c.stable
    t_c = _companion_tangents(comp, eq_c, m)
    t_f = torch.where(finite[:, None, None], eq.tangents, torch.zeros_like(eq.tangents))
    diff = _smooth(angle_between(t_f, t_c))
    inf = torch.full_like(diff, math.inf)
    tangent = torch.where(valid[:, None], diff * m.factor, inf) if math.isfinite(m.factor) else inf
    step = (t_f - t_c) * (m.factor if math.isfinite(m.factor) else 0.0)
    step = torch.where(valid[:, None, None], step, torch.zeros_like(step))
    extrapolated = torch.where(finite[:, None, None], t_f + step, _straight(t_f))
    extrapolated = extrapolated / torch.linalg.vector_norm(extrapolated, dim=-1, keepdim=True)
    tip = torch.linalg.vector_norm(eq.positions[:, -1] - eq_c.positions[:, -1], dim=-1) / scene.length
    lam = (eq.min_eigenvalue - eq_c.min_eigenvalue).abs()
    bad = ~valid | (not math.isfinite(m.factor))
    return DiscretisationError(
        tangent=tangent,
        tip=torch.where(bad, torch.full_like(tip, math.inf), tip * m.factor),
        min_eigenvalue=torch.where(bad, torch.full_like(lam, math.inf), lam * m.factor),
        extrapolated=extrapolated,
        valid=valid & math.isfinite(m.factor),
        sigma=torch.as_tensor(m.sigma, dtype=dtype, device=device),
        inner=torch.as_tensor(m.second, device=device),
    )


# ------------------------------------------------------------------------------------------- certificate
def _second_difference(t: Tensor, inner: Tensor, sigma: Tensor | None = None) -> Tensor:
    """``H_k² t''(σ_k)`` ``(B, K, 3)`` at the links inside a section, 0 elsewhere: the divided difference on
    the link arc lengths ``sigma (K,)`` (uneven in the Gauss layout) scaled by the longer neighbouring
    interval ``H_k``; ``t_{k+1} − 2 t_k + t_{k−1}`` for even spacing (``sigma`` None)."""
    d2 = torch.zeros_like(t)
    if sigma is None:
        d2[:, 1:-1] = t[:, 2:] - 2 * t[:, 1:-1] + t[:, :-2]
    else:
        s = sigma.to(t.dtype)
        lo, hi = s[1:-1] - s[:-2], s[2:] - s[1:-1]
        ok = (lo > 0) & (hi > 0)
        lo, hi = torch.where(ok, lo, torch.ones_like(lo)), torch.where(ok, hi, torch.ones_like(hi))
        big = torch.maximum(lo, hi)
        w_lo, w_hi = 2 * big * big / (lo * (lo + hi)), 2 * big * big / (hi * (lo + hi))
        d2[:, 1:-1] = w_hi[:, None] * (t[:, 2:] - t[:, 1:-1]) - w_lo[:, None] * (t[:, 1:-1] - t[:, :-2])
        inner = inner & torch.cat((ok.new_zeros(1), ok, ok.new_zeros(1)))
    return torch.where(inner[None, :, None], d2, torch.zeros_like(d2))


def _interval_ends(d: Tensor, inner: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Second differences ``(B, K − 1)`` at the two ends of every interval ``[σ_k, σ_{k+1}]`` from those of
    the links ``d (B, K)`` (defined where ``inner``): an end on a section boundary takes the other end's
    (the one-sided difference of its section); ``defined (1, K − 1)``: at least one end has one."""
    left, right = inner[:-1][None], inner[1:][None]
    d0 = torch.where(left, d[:, :-1], d[:, 1:])
    d1 = torch.where(right, d[:, 1:], d[:, :-1])
    return d0, d1, left | right


def _fixed_check(
    t: Tensor,
    v: Tensor,
    bound: Tensor,
    inner: Tensor,
    distal: bool,
    sigma: Tensor | None = None,
    d2: Tensor | None = None,
) -> Tensor:
    """``(B,)``: the count of ``f(s) = v·t(s)`` is that of the link samples for every admissible curve.

    Every link's sign is robust (``asin|f_k| > b_k``) and on every interval ``[σ_k, σ_{k+1}]`` the continuum
    ``f`` has no more zeros than its end values say. With ``d`` the second differences of ``f`` at the
    interval's ends (``h² f''``), ``D = max|d|`` and ``m`` the lower bounds of ``|f|`` at the ends: where the
    signs agree, ``f`` bends away from zero (``σ d ≤ 0`` at both ends: it stays beyond its chord) or
    ``min m > D/8`` (it stays above its chord minus ``D/8``); where they differ, ``f''`` keeps its sign
    (``d`` of one sign at both ends: a convex or concave function crosses once) or ``Σ m > D`` (``f`` is
    monotone); an end on a section boundary uses the one-sided difference of the interval's section.
    An interval without a second difference at either end (a section of one joint) needs
    ``min m`` above its turning angle. ``distal``: ``f`` vanishes at the tip by construction; the last
    interval needs ``m > D/2``. ``d2``: :func:`_second_difference` of ``t`` if already computed.
    """
    f = dot(t, v[:, None])
    a = torch.asin(f.abs().clamp(max=1.0))
    m = torch.sin((a - bound).clamp(0.0, math.pi / 2))
    robust = a > bound
    d2 = _second_difference(t, inner, sigma) if d2 is None else d2
    d = dot(d2, v[:, None])
    d0, d1, defined = _interval_ends(d, inner)
    scale = torch.maximum(d0.abs(), d1.abs())  # (B, K − 1): h² max|f''| on the interval
    turn = _turns(t, defined)
    lo, hi = torch.minimum(m[:, :-1], m[:, 1:]), m[:, :-1] + m[:, 1:]
    side = torch.sign(f[:, :-1])
    same = f[:, :-1] * f[:, 1:] > 0
    away = (side * d0 <= 0) & (side * d1 <= 0)
    one_sign = d0 * d1 > 0
    ok_same = away | (lo > scale / 8)
    ok_cross = one_sign | (hi > scale)
    ok = torch.where(defined, torch.where(same, ok_same, ok_cross), lo > turn)
    if distal:
        last = torch.where(defined[:, -1], m[:, -2] > scale[:, -1] / 2, m[:, -2] > turn[:, -1])
        ok = torch.cat((ok[:, :-1], last[:, None]), 1)
        robust = robust[:, :-1]
    return robust.all(-1) & ok.all(-1)


def _turns(t: Tensor, unread: Tensor) -> Tensor:
    """Turning angles ``(B, K − 1)`` between consecutive links of ``t (B, K, 3)``; zeros when ``unread`` (a
    bool tensor) is all True: the caller reads them only where it is False (sections of one joint)."""
    if bool(unread.all()):
        return t.new_zeros(t.shape[0], t.shape[1] - 1)
    return angle_between(t[:, :-1], t[:, 1:])


def _bands(
    t: Tensor, bound: Tensor, inner: Tensor, sigma: Tensor | None = None, d2: Tensor | None = None
) -> Tensor:
    """Sine half-widths ``c_k`` ``(B, K)`` of the bands ``|w·t_k| < c_k`` where link ``k``'s sign is not
    robust for some direction ``w``: the tangent error plus the excursion between samples,
    ``|w·Δ²t| ≤ |Δ²t_⊥| + |Δ²t·t| |w·t_k|`` over the link and its neighbours (a section of one joint: twice
    its turning angles). ``d2``: :func:`_second_difference` of ``t`` if already computed."""
    d2 = _second_difference(t, inner, sigma) if d2 is None else d2
    par = dot(d2, t)
    perp = torch.linalg.vector_norm(d2 - par[..., None] * t, dim=-1)
    par = par.abs()

    def around(x: Tensor) -> Tensor:
        out = x.clone()
        out[:, 1:] = torch.maximum(out[:, 1:], x[:, :-1])
        out[:, :-1] = torch.maximum(out[:, :-1], x[:, 1:])
        return out

    perp, par = around(perp), around(par)
    has = around(inner.to(t.dtype)[None].expand_as(perp)) > 0
    turn = torch.zeros_like(perp)
    turn[:, :-1] = _turns(t, has)
    perp = torch.where(has, perp, 2 * around(turn))
    denominator = 1 - par / 2
    c = (torch.sin(bound.clamp(max=math.pi / 2)) + perp / 2) / denominator.clamp_min(1e-300)
    return torch.where(denominator > 0, c.clamp(max=1.0), torch.ones_like(c))


def _max_changes(free: Tensor, sign: Tensor, cut: Tensor | None = None) -> Tensor:
    """Largest number of sign changes ``(…)`` of sequences ``(…, K)`` whose ``free`` entries take either sign;
    ``cut (…, K)``: the step ``k − 1 → k`` is not counted (the sequence restarts at ``k``).

    Between robust entries ``a < b`` the ``b − a`` steps can all change sign unless their parity forbids it
    (``b − a`` odd for equal signs, even for opposite ones), which costs one; with the alternated signs
    ``σ'_k = σ_k (−1)^k`` that happens exactly where ``σ'`` changes between consecutive robust entries. So
    the count is the number of steps minus the changes of ``σ'`` along the robust entries of each piece.
    """
    k = free.shape[-1]
    idx = torch.arange(k, device=free.device).expand_as(free)
    alternated = sign ^ (idx % 2 == 1)
    last = torch.where(free, torch.full_like(idx, -1), idx).cummax(-1).values
    prev = torch.cat((torch.full_like(last[..., :1], -1), last[..., :-1]), -1)
    steps: int | Tensor = k - 1
    start = torch.zeros_like(idx)
    if cut is not None:
        cut = cut.clone()
        cut[..., 0] = False
        start = torch.where(cut, idx, start).cummax(-1).values
        steps = steps - cut.sum(-1)
    lost = ~free & (prev >= start) & (alternated.gather(-1, prev.clamp_min(0)) != alternated)
    return steps - lost.sum(-1)


def _forced(s: Tensor, c: Tensor, links: Tensor, forced: tuple[bool, ...]) -> tuple[Tensor, Tensor]:
    """Free links and signs ``(…, V, K)`` at directions with projections ``s (…, V, K)`` and bands
    ``c (…, K)``, the links ``links (V, j)`` (on whose band boundary each direction lies) forced free or
    robust."""
    free = s.abs() < c[..., None, :]
    for col, is_free in enumerate(forced):
        hot = torch.zeros(free.shape[-2:], dtype=torch.bool, device=s.device)
        hot.scatter_(-1, links[:, col : col + 1], True)
        free = torch.where(hot, torch.full_like(free, is_free), free)
    return free, s >= 0


@dataclass
class _Groups:
    """Runs of at least three consecutive links that are coplanar to round-off (a section bent in one plane
    by symmetry: its continuum counterpart is planar too, so its admissible perturbations keep it planar).

    Attributes:
        links: ``(B, G, K)`` the links of each group (padding groups are empty).
        steps: ``(B, G, K)`` the steps ``k − 1 → k`` inside each group.
        count: ``(B, G)`` largest relaxed count inside each group over the directions of its plane.
    """

    links: Tensor
    steps: Tensor
    count: Tensor


def _coplanar_groups(t: Tensor, c: Tensor) -> _Groups | None:
    """The (up to :data:`_GROUPS` longest) coplanar groups of curves ``t (B, K, 3)`` with bands ``c``."""
    b, k, _ = t.shape
    cross = torch.linalg.cross(t[:, :-1], t[:, 1:], dim=-1)  # (B, K − 1) pair normals
    size = torch.linalg.vector_norm(cross, dim=-1)
    m = cross / size.clamp_min(1e-300)[..., None]
    ok = size > _PARALLEL_PAIR
    flat = torch.linalg.vector_norm(torch.linalg.cross(m[:, :-1], m[:, 1:], dim=-1), dim=-1) <= _COPLANAR
    joint = torch.zeros(b, k, dtype=torch.bool, device=t.device)
    joint[:, 1:-1] = ok[:, :-1] & ok[:, 1:] & flat  # links j − 1, j, j + 1 in one plane
    first = joint & ~torch.cat((torch.zeros_like(joint[:, :1]), joint[:, :-1]), 1)
    run = torch.where(joint, first.long().cumsum(1), torch.zeros(b, k, dtype=torch.long, device=t.device))
    n_runs = int(run.max()) if run.numel() else 0
    if n_runs == 0:
        return None
    ids = torch.arange(1, n_runs + 1, device=t.device)
    in_run = run[:, None, :] == ids[None, :, None]  # (B, R, K) joints of each run
    links = in_run.clone()
    links[..., 1:] |= in_run[..., :-1]
    links[..., :-1] |= in_run[..., 1:]
    top = links.sum(-1).topk(min(_GROUPS, n_runs), dim=1).indices  # the longest runs
    links = links.gather(1, top[..., None].expand(-1, -1, k))
    steps = links.clone()
    steps[..., 1:] &= links[..., :-1]
    steps[..., 0] = False
    # the plane of each group: the normal of its first pair, an in-plane basis from its first link
    start = links.long().argmax(-1)  # (B, G)
    normal = m.gather(1, start.clamp(max=k - 2)[..., None].expand(-1, -1, 3))
    e1 = t.gather(1, start[..., None].expand(-1, -1, 3))
    e2 = torch.linalg.cross(normal, e1, dim=-1)
    return _Groups(links, steps, _group_counts(t, c, links, steps, e1, e2))


def _group_counts(t: Tensor, c: Tensor, links: Tensor, steps: Tensor, e1: Tensor, e2: Tensor) -> Tensor:
    """``(B, G)``: largest relaxed count of each group's own links over the in-plane directions of its plane
    (basis ``e1, e2 (B, G, 3)``). Where the group's bands do not overlap (its in-plane angles mod π are
    farther apart than two bands) that is the exact planar maximum, the largest count at the midpoints
    between the breakpoints; otherwise the planar candidates of its links, every step outside it cut."""
    x = (t[:, None] * e1[:, :, None]).sum(-1)
    y = (t[:, None] * e2[:, :, None]).sum(-1)
    phi = torch.atan2(y, x)  # (B, G, K) in-plane angles
    half = torch.asin(c.clamp(max=1.0))[:, None].expand_as(phi)
    breaks = torch.remainder(phi + math.pi / 2, math.pi)
    own = torch.where(links, breaks, torch.full_like(breaks, math.inf)).sort(-1).values
    gaps = torch.nan_to_num(own[..., 1:] - own[..., :-1], nan=math.inf)
    last = torch.where(torch.isfinite(own), own, torch.full_like(own, -math.inf)).amax(-1)
    gaps = torch.cat((gaps, own[..., :1] + math.pi - last[..., None]), -1)
    width = torch.where(links, half, torch.zeros_like(half)).amax(-1)
    separated = gaps.amin(-1) > 2 * width
    every = breaks.sort(-1).values  # all links' breakpoints: a finer partition of the group's cells
    mid = (every + torch.cat((every[..., 1:], every[..., :1] + math.pi), -1)) / 2 - math.pi / 2
    w = mid.cos()[..., None] * e1[:, :, None] + mid.sin()[..., None] * e2[:, :, None]  # (B, G, K, 3)
    sm = torch.einsum("bgvd,bkd->bgvk", w, t)
    crossing = (sm[..., :-1] * sm[..., 1:] < 0) & steps[:, :, None, 1:]
    best = crossing.sum(-1).amax(-1)
    rest = (~separated & links.any(-1)).nonzero(as_tuple=True)
    if rest[0].numel():
        ends = torch.cat([phi + a + s * half for a in (math.pi / 2, -math.pi / 2) for s in (1.0, -1.0)], -1)
        ends = ends[rest]
        w = ends.cos()[..., None] * e1[rest][:, None] + ends.sin()[..., None] * e2[rest][:, None]
        tr = t[rest[0]]
        sr = torch.einsum("rvd,rkd->rvk", w, tr)
        candidates = torch.arange(t.shape[1], device=t.device).repeat(4)[:, None]
        outside = ~steps[rest][:, None, :].expand_as(sr)
        slow = torch.zeros(rest[0].numel(), dtype=torch.long, device=t.device)
        for forced in ((True,), (False,)):
            free, sign = _forced(sr, c[rest[0]], candidates, forced)
            counts = _max_changes(free | ~links[rest][:, None, :], sign, outside)
            slow = torch.maximum(slow, counts.amax(-1))
        best[rest] = slow
    return torch.where(links.any(-1), best, torch.zeros_like(best))


def _grouped_changes(free: Tensor, sign: Tensor, groups: _Groups, rows: Tensor) -> Tensor:
    """``(m,)`` relaxed counts of sequences ``(m, K)`` of the samples ``rows (m,)`` when each subset of their
    coplanar groups is bounded by its own count (its links free to the neighbours, its inner steps replaced
    by the group's count); the smallest bound."""
    links, steps, count = groups.links[rows], groups.steps[rows], groups.count[rows]
    best = _max_changes(free, sign)
    for subset in itertools.product((False, True), repeat=links.shape[1]):
        if not any(subset):
            continue
        pick = torch.tensor(subset, device=free.device)
        bound = _max_changes(free | links[:, pick].any(1), sign, steps[:, pick].any(1))
        best = torch.minimum(best, bound + count[:, pick].sum(1))
    return best


def _exceeds(
    t: Tensor, c: Tensor, count: Tensor, planar: bool, n_directions: int = 0, coplanar: bool = True
) -> Tensor:
    """``(B,)``: some direction has an admissible curve (bands ``c (B, K)``) with more than ``count``
    critical points; ``n_directions > 0``: some of the ``sampled`` strategy's directions; ``coplanar``:
    coplanar groups stay planar (else every link is perturbed on its own).

    The relaxed count is constant between the band boundaries ``w·t_k = ±c_k``, so its supremum over the
    sphere is attained next to a vertex of their arrangement (both crossings of the circles of two links,
    each forced inside or outside its band: the four cells at the vertex) or next to a lone circle. A
    planar curve's admissible curves stay planar: its candidates are the in-plane boundary points; so do
    the coplanar groups of a spatial curve (:class:`_Groups`), whose bound replaces the independent one
    where it is smaller. Candidates are tried in blocks (lone circles, then pairs of links in order of
    their distance along the chain) and a sample leaves as soon as one exceeds. ``sampled``: the counts
    along its directions.
    """
    b, k, _ = t.shape
    over = torch.zeros(b, dtype=torch.bool, device=t.device)
    groups = None if planar or not coplanar else _coplanar_groups(t, c)
    if n_directions:
        dirs = morse.fibonacci_sphere(n_directions, dtype=t.dtype, device=t.device)
        for part in torch.arange(b, device=t.device).split(_CHUNK):
            s = torch.einsum("vd,bkd->bvk", dirs, t[part])
            over[part] = _over(s.abs() < c[part][:, None], s >= 0, count[part], groups, part)
        return over
    if planar:
        blocks: list[tuple[str, Tensor | None]] = [("planar", None)]
    else:
        p, q = torch.triu_indices(k, k, offset=1, device=t.device)
        order = torch.argsort(q - p, stable=True)
        blocks = [("circles", None), *(("pairs", sel) for sel in order.split(_PAIR_BLOCK))]
    if planar:
        done = _separated(t, c)
    else:
        done, fails = _isolated(t, c, count, groups)
        over |= fails
    for kind, sel in blocks:
        alive = (~over & ~done).nonzero()[:, 0]
        if alive.numel() == 0:
            break
        for part in alive.split(_CHUNK):
            tc, cc = t[part], c[part]
            if kind == "planar":
                w, links = _planar_points(tc, cc)
            elif kind == "circles":
                w, links = _circle_points(tc, cc)
            else:
                assert sel is not None
                w, links = _vertices(tc, cc, p[sel], q[sel])
            s = torch.einsum("bvd,bkd->bvk", w, tc)
            for forced in itertools.product((True, False), repeat=links.shape[1]):
                free, sign = _forced(s, cc, links, forced)
                over[part] |= _over(free, sign, count[part], groups, part)
    return over


def _over(free: Tensor, sign: Tensor, count: Tensor, groups: _Groups | None, rows: Tensor) -> Tensor:
    """``(b,)``: some candidate (free links and signs ``(b, V, K)``) exceeds ``count (b,)`` (after the
    coplanar groups' bound of the samples ``rows`` where they have groups)."""
    bad = _max_changes(free, sign) > count[:, None]
    if groups is not None and bool(bad.any()):
        bi, vi = bad.nonzero(as_tuple=True)
        bad[bi, vi] = _grouped_changes(free[bi, vi], sign[bi, vi], groups, rows[bi]) > count[bi]
    return bad.any(-1)


def _isolated(t: Tensor, c: Tensor, count: Tensor, groups: _Groups | None) -> tuple[Tensor, Tensor]:
    """Decides most spatial curves without enumerating candidates: ``(decided (B,), exceeds (B,))``.

    Where no point lies in three bands, every direction has at most two free links ``p, q`` and their four
    sign combinations are the PRB's own cells at the vertex of their circles, so the relaxed count is at
    most the exact maximum: the bands of ``p, q`` meet within ``R = (c_p + c_q) / |t_p × t_q|`` of the
    vertex ``±n_pq``, and no third band may reach that disc (``|n_pq·t_r| > c_r + R``). Pairs inside one
    coplanar group meet at its pole; there the group's bound applies instead (its links free to their
    neighbours, its inner count its own), provided no other band reaches the pole's disc. A curve for which
    a test fails stays undecided (the full enumeration decides it).
    """
    b, k, _ = t.shape
    p, q = torch.triu_indices(k, k, offset=1, device=t.device)
    decided = torch.zeros(b, dtype=torch.bool, device=t.device)
    exceeds = torch.zeros_like(decided)
    for part in torch.arange(b, device=t.device).split(_CHUNK):
        tc, cc = t[part], c[part]
        cross = torch.linalg.cross(tc[:, p], tc[:, q], dim=-1)
        size = torch.linalg.vector_norm(cross, dim=-1)  # (b, P)
        radius = (cc[:, p] + cc[:, q]) / size.clamp_min(1e-300)
        near = (
            torch.einsum("bpd,bkd->bpk", cross / size.clamp_min(1e-300)[..., None], tc).abs()
            <= cc[:, None] + radius[..., None]
        )
        near[:, torch.arange(p.numel()), p] = False
        near[:, torch.arange(p.numel()), q] = False
        crowded = near.any(-1) | (radius > _DISC)  # (b, P): a third band reaches the vertex, or no vertex
        if groups is None:
            decided[part] = ~crowded.any(-1)
            continue
        links = groups.links[part]  # (b, G, K)
        same = links[:, :, p] & links[:, :, q]  # (b, G, P): the pair lies in group g
        crowded &= ~same.any(1)
        pole_radius = torch.where(same, radius[:, None], torch.zeros_like(same, dtype=t.dtype)).amax(-1)
        pole_ok, pole_count = _pole_counts(tc, cc, links, groups.steps[part], groups.count[part], pole_radius)
        decided[part] = ~crowded.any(-1) & pole_ok.all(-1)
        exceeds[part] = decided[part] & (pole_count > count[part][:, None]).any(-1)
    return decided, exceeds


def _pole_counts(
    t: Tensor, c: Tensor, links: Tensor, steps: Tensor, count: Tensor, radius: Tensor
) -> tuple[Tensor, Tensor]:
    """At the poles ``±n_g`` of each coplanar group: ``(clear (b, G), bound (b, G))`` — no band of a link
    outside the group reaches the pole's disc of ``radius (b, G)``, and the relaxed count there with the
    group's bound (the larger of the two poles)."""
    idx = links.long().argmax(-1)  # (b, G) first link of each group
    t0 = t.gather(1, idx[..., None].expand(-1, -1, 3))
    t1 = t.gather(1, (idx + 1).clamp(max=t.shape[1] - 1)[..., None].expand(-1, -1, 3))
    normal = torch.linalg.cross(t0, t1, dim=-1)
    normal = normal / torch.linalg.vector_norm(normal, dim=-1, keepdim=True).clamp_min(1e-300)
    s = torch.einsum("bgd,bkd->bgk", normal, t)  # (b, G, K)
    clear = ((s.abs() > c[:, None] + radius[..., None]) | links).all(-1) & (radius < _DISC)
    free = links | (s.abs() < c[:, None])
    bound = torch.maximum(*(_max_changes(free, sign, steps) + count for sign in (s >= 0, s < 0)))
    empty = ~links.any(-1)
    return clear | empty, torch.where(empty, torch.zeros_like(bound), bound)


def _separated(t: Tensor, c: Tensor) -> Tensor:
    """``(B,)``: no two bands of a planar curve overlap (on the circle of in-plane directions, mod π), so
    every candidate lies in one band at most and its relaxed count is that of a neighbouring cell: at most
    the exact maximum."""
    x = torch.remainder(torch.atan2(t[..., 0], t[..., 2]) + math.pi / 2, math.pi).sort(-1).values
    gaps = torch.cat((x[:, 1:] - x[:, :-1], x[:, :1] + math.pi - x[:, -1:]), 1)
    return gaps.amin(-1) > 2 * torch.asin(c.clamp(max=1.0)).amax(-1)


def _vertices(t: Tensor, c: Tensor, p: Tensor, q: Tensor) -> tuple[Tensor, Tensor]:
    """Crossings ``(B, 8P, 3)`` of the circles ``w·t_p = ±c_p`` and ``w·t_q = ±c_q`` of the link pairs
    ``(p, q)`` ``(P,)`` and their links ``(8P, 2)``; pairs whose circles do not cross give the base
    tangent."""
    tp, tq = t[:, p], t[:, q]  # (B, P, 3)
    g = (tp * tq).sum(-1)
    cross = torch.linalg.cross(tp, tq, dim=-1)
    size = torch.linalg.vector_norm(cross, dim=-1)
    n = cross / size.clamp_min(_PARALLEL)[..., None]
    det = (1 - g * g).clamp_min(_PARALLEL**2)
    signs = torch.tensor([[1.0, 1.0], [1.0, -1.0], [-1.0, 1.0], [-1.0, -1.0]], dtype=t.dtype, device=t.device)
    cp = signs[:, 0][None, :, None] * c[:, None, p]  # (B, 4, P)
    cq = signs[:, 1][None, :, None] * c[:, None, q]
    alpha = (cp - g[:, None] * cq) / det[:, None]
    beta = (cq - g[:, None] * cp) / det[:, None]
    base = alpha[..., None] * tp[:, None] + beta[..., None] * tq[:, None]  # (B, 4, P, 3)
    rest = 1 - (alpha * cp + beta * cq)
    gamma = rest.clamp_min(0.0).sqrt()[..., None]
    ok = (size[:, None] > _PARALLEL) & (rest >= 0)
    verts = torch.stack((base + gamma * n[:, None], base - gamma * n[:, None]), 1)  # (B, 2, 4, P, 3)
    verts = verts / torch.linalg.vector_norm(verts, dim=-1, keepdim=True).clamp_min(1e-300)
    verts = torch.where(ok[:, None, ..., None], verts, t[:, None, None, :1].expand_as(verts))
    links = torch.stack((p, q), -1).repeat(8, 1)  # (8P, 2), in the (2, 4, P) order
    return verts.reshape(t.shape[0], -1, 3), links


def _circle_points(t: Tensor, c: Tensor) -> tuple[Tensor, Tensor]:
    """A point ``(B, 2K, 3)`` on each circle ``w·t_k = ±c_k`` and its link ``(2K, 1)``."""
    axis = torch.zeros_like(t)
    axis.scatter_(-1, t.abs().argmin(-1, keepdim=True), 1.0)
    e = axis - (axis * t).sum(-1, keepdim=True) * t
    e = e / torch.linalg.vector_norm(e, dim=-1, keepdim=True)
    r = torch.sqrt((1 - c * c).clamp_min(0.0))[..., None]
    w = torch.cat((c[..., None] * t + r * e, -c[..., None] * t + r * e), 1)
    links = torch.arange(t.shape[1], device=t.device).repeat(2)[:, None]
    return w, links


def _planar_points(t: Tensor, c: Tensor) -> tuple[Tensor, Tensor]:
    """In-plane directions ``(B, 4K, 3)`` where ``w·t_k = ±c_k`` and their link ``(4K, 1)``."""
    phi = torch.atan2(t[..., 0], t[..., 2])  # (B, K)
    half = torch.asin(c.clamp(max=1.0))
    ends = torch.cat([phi + a + s * half for a in (math.pi / 2, -math.pi / 2) for s in (1.0, -1.0)], 1)
    links = torch.arange(t.shape[1], device=t.device).repeat(4)[:, None]
    return torch.stack((ends.sin(), torch.zeros_like(ends), ends.cos()), -1), links


def certifiable_tau(tangents: Tensor, error: DiscretisationError, *, safety: float = SAFETY) -> Tensor:
    """``(B,)`` tolerance τ at which the robust ``max`` label of each sample can be certified: twice the
    largest band half-width ``c_k`` (the error bound ``safety·ê_k`` plus the excursion between samples, as a
    sine), at least :func:`morphnet.morphology.morse.default_tau`; the default where the error is unknown.

    Label with it (``describe(tangents, "max", tau=certifiable_tau(tangents, error))``): links within their
    bands are then weak at ``τ − c`` and strong at ``τ + c``, so :func:`certify_labels` can decide the
    label of every admissible curve (module docstring)."""
    t = tangents.to(error.tangent.dtype)
    c = _bands(t, safety * error.tangent, error.inner.to(t.device), error.sigma.to(t.device)).amax(-1)
    floor = morse.default_tau(tangents.dtype).to(t.device)
    tau = morse.default_tau(tangents.dtype, torch.asin(c.clamp(max=1.0))).to(t.device)
    return torch.where(error.valid.to(t.device) & (tau < _TAU_CAP), tau, floor)


def _robust_max_certified(t: Tensor, r: morse.MorseResult, c: Tensor, b: Tensor, planar: bool) -> Tensor:
    """``(B,)``: every admissible curve has the robust ``max`` label ``r.count`` at ``r.tau``.

    Along ``w`` the continuum's ``f = w·t(s)`` is within ``b_k`` (``(B, K)``, the sine of the tangent error
    bound) of ``w·t_k`` at the sample ``σ_k`` and within ``c_k`` around it (``c_max`` the largest). Lower
    bound: links with ``|v·t_k| > τ + max b`` are strong at their samples in every admissible curve, so the
    τ-count at the label's direction is at least their count. Upper bound: an admissible curve's τ-count
    along ``w`` has at most as many changes as the links that may be strong there; where ``τ > c_max``
    those are the links strong at ``τ − c_max`` (the others are weak in every admissible curve), so the
    maximum over the sphere is at most the robust maximum at ``τ − c_max``; otherwise links within
    ``c_k − τ`` of their circle may take either sign (:func:`_exceeds` with those bands).
    """
    assert r.tau is not None
    tau = r.tau.to(t.dtype)
    c_max = c.amax(-1)
    ok = ~r.ambiguous & (tau + c_max < 2 * _TAU_CAP)
    idx = ok.nonzero()[:, 0]
    if idx.numel():
        top = tau[idx] + b[idx].amax(-1)
        ok[idx] = morse.tau_count(t[idx], r.direction[idx].to(t.dtype), top) == r.count[idx]
    narrow = ok & (tau > c_max)
    idx = narrow.nonzero()[:, 0]
    if idx.numel():
        low = tau[idx] - c_max[idx]
        ok[idx] = morse.describe(t[idx], "max", tau=low, rho=low).count <= r.count[idx]
    idx = (ok & ~narrow).nonzero()[:, 0]
    if idx.numel():
        free = (c[idx] - tau[idx, None]).clamp(min=0.0)
        ok[idx] = ~_exceeds(t[idx], free, r.count[idx], planar)
    return ok


def certify_labels(
    tangents: Tensor,
    labels: Mapping[str, morse.MorseResult],
    error: DiscretisationError,
    *,
    planar: bool,
    safety: float = SAFETY,
    n_directions: int = 1000,
) -> dict[str, Tensor]:
    """Whether each label survives every perturbation of the shape within the error bounds.

    Args:
        tangents: ``(B, K, 3)`` link tangents the labels were computed from.
        labels: ``{strategy: MorseResult}`` from :func:`morphnet.morphology.morse.describe` (``initial``,
        ``distal``,
            ``max``, ``sampled``; any other key is a fixed direction, its result's ``direction``).
        error: the estimate of :func:`estimate_error`.
        planar: the perturbations stay in the x–z plane (a planar scene).
        safety: factor on the estimated errors.
        n_directions: directions of the ``sampled`` strategy (as labelled).

    Returns:
        ``{strategy: (B,) bool}``: label certified (not yet including the solver's and the companion's
        status: see :func:`certify`).
    """
    if not safety >= 1.0:
        raise ValueError(f"safety must be >= 1, got {safety!r}")
    t = tangents.to(error.tangent.dtype)
    inner, sigma = error.inner.to(t.device), error.sigma.to(t.device)
    bound = safety * error.tangent
    out: dict[str, Tensor] = {}
    bands: Tensor | None = None
    d2 = _second_difference(t, inner, sigma)
    for s, r in labels.items():
        if s == "max" and r.tau is not None:  # the robust maximum of the τ-count
            bands = _bands(t, bound, inner, sigma, d2) if bands is None else bands
            out[s] = _robust_max_certified(t, r, bands, torch.sin(bound.clamp(max=math.pi / 2)), planar)
            continue
        v = r.direction.to(t.dtype)
        b = bound
        if s == "distal":
            v_ext = morse.describe(error.extrapolated, "distal").direction
            b = bound + safety * angle_between(v, v_ext)[:, None]
        ok = _fixed_check(t, v, b, inner, s == "distal", sigma, d2) & ~r.ambiguous
        idx = ok.nonzero()[:, 0]
        if s in ("max", "max_exact", "sampled") and idx.numel():
            bands = _bands(t, bound, inner, sigma, d2) if bands is None else bands
            ok[idx] = ~_exceeds(
                t[idx], bands[idx], r.count[idx], planar, n_directions if s == "sampled" else 0
            )
        out[s] = ok
    return out


def certify(
    scene: Scene,
    eq: Equilibrium,
    labels: Mapping[str, morse.MorseResult],
    *,
    safety: float = SAFETY,
    n_directions: int = 1000,
    options: SolverOptions | None = None,
    error: DiscretisationError | None = None,
) -> tuple[dict[str, Tensor], DiscretisationError]:
    """Certified labels of equilibria ``eq`` of ``scene``: ``({strategy: (B,) bool}, error estimate)``.

    A label is certified when the sample is converged and stable, ``λ_min`` exceeds ``safety`` times its
    estimated error plus the solver's ``stability_tol``, the companion solve converged to a stable state and
    :func:`certify_labels` accepts it. ``options``: the solver options ``eq`` was solved with (dtype,
    device and ``stability_tol`` of the companion solve); ``error``: the estimate if already made.
    """
    error = estimate_error(scene, eq, options=options) if error is None else error
    tol = (options or SolverOptions(dtype=eq.theta.dtype)).stability_tol
    ok = eq.converged & eq.stable & error.valid & (eq.min_eigenvalue > safety * error.min_eigenvalue + tol)
    flags = certify_labels(
        eq.tangents, labels, error, planar=scene.planar, safety=safety, n_directions=n_directions
    )
    return {s: f & ok for s, f in flags.items()}, error


TAU_CHOICES = ("default", "certifiable")
"""Named tolerances of the robust ``max`` in :func:`label_equilibria` (besides a number)."""


def label_equilibria(
    scene: Scene,
    eq: Equilibrium,
    strategies: Sequence[str],
    *,
    tol: float = 1e-6,
    n_directions: int = 1000,
    tau: float | str = "default",
    options: SolverOptions | None = None,
    tangents: Tensor | None = None,
) -> tuple[dict[str, morse.MorseResult], DiscretisationError | None]:
    """Labels of equilibria under the labeller settings of a dataset: ``morse.describe`` per strategy, the
    robust ``max`` at ``tau`` — ``"default"`` (:func:`morphnet.morphology.morse.default_tau`), a number, or
    ``"certifiable"`` (:func:`certifiable_tau` of the discretisation error estimate, so the label is robust
    to the PRB's own error and certifiable). ``tangents``: what is labelled, default ``eq.tangents`` (e.g.
    with failed samples replaced). Returns the labels and the error estimate where one was made.
    """
    t = eq.tangents if tangents is None else tangents
    error = None
    tau_max: float | Tensor | None = None
    if tau == "certifiable":
        error = estimate_error(scene, eq, options=options)
        tau_max = certifiable_tau(t, error).to(t.dtype)
    elif not isinstance(tau, str):
        tau_max = float(tau)
    elif tau != "default":
        raise ValueError(f"labeller.tau must be a number or one of {TAU_CHOICES}, got {tau!r}")
    labels = {
        s: morse.describe(t, s, tol=tol, n_directions=n_directions, tau=tau_max if s == "max" else None)
        for s in strategies
    }
    return labels, error
