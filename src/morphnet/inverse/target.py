"""Inverse-problem targets and the morphology objective.

Objective (the seed's eq. ``inverseproblem``, adapted to the labeller's sign-change criterion)
--------------------------------------------------------------------------------------------------
Joint ``i`` (1..N) sits between links ``i-1`` and ``i`` with unit tangents ``t_{i-1}``, ``t_i``. With
``s_k = v·t_k`` the labeller calls joint ``i`` critical along ``v`` when ``s_{i-1} s_i < 0``. Write

    a_i = v·(t_{i-1} + t_i) / 2        (projection of the joint's bisector tangent)
    c_i = v·(t_i - t_{i-1})            (the seed's discrete curvature κ_i l_i ≈ [θ_i]× t̄_i, along v)

so that ``s_{i-1} s_i = a_i² − c_i²/4``. The objective per target joint is

    J_i = a_i² + α / (c_i² + ε).

The seed drives ``v·t_i`` (the link after joint i) to zero, which leaves joint ``i`` exactly degenerate:
``s_i = 0`` makes the product 0, not negative, so the labeller would not count it (margin 0). Driving
the *bisector* projection ``a_i`` to zero instead places the zero of ``f'(s) = v·t(s)`` at the joint
itself, where ``s_{i-1} = −c_i/2`` and ``s_i = +c_i/2`` have opposite signs: at ``a_i = 0`` the joint
is critical with local margin ``asin(|c_i|/2)`` (planar: ``|θ_i|/2``), which the seed's reciprocal
barrier ``α/(c_i² + ε)`` keeps away from zero. For the "initial" strategy ``v = t_0`` (the clamped base
tangent) and for a fixed ``v`` the first term is the seed's with ``t_i`` replaced by the bisector;
``c_i`` is the world-frame form of the seed's ``v·[θ_i]× t̄_i`` (the seed's expression mixes body and
world frames; the two agree to first order in ``θ_i``).

Count targets ("Morse count n along a strategy") optimise ``Σ_{j∈S} J_j`` over a joint set ``S`` chosen
from the start (the ``n`` joints closest to critical) plus a hinge ``w · relu(δ² − s_{j-1} s_j)²`` on
every other joint, which pushes extra sign changes out.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
import torch
from torch import Tensor

from morphnet.morphology import morse
from morphnet.physics.scene import Scene
from morphnet.physics.sensitivity import output_jacobian
from morphnet.util.options import from_mapping

__all__ = [
    "DIRECTIONS",
    "DIRECTION_RANGE",
    "ObjectiveSpec",
    "Target",
    "local_margin",
    "objective_terms",
    "objective_theta_gradient",
    "projections",
    "residual_jacobian",
    "residuals",
    "unit_direction",
]

DIRECTIONS = ("initial", "distal")
"""Direction strategies an inverse target may name (a fixed vector is always allowed). ``"max"`` and
``"sampled"`` pick a direction by a non-smooth search and are not supported as optimisation targets."""

DIRECTION_RANGE = (1e-150, 1e150)
"""Lengths a target's direction vector may have (its square stays a normal float); it is normalised."""

HINGE_DELTA = 0.05
"""Count targets: non-target joints are pushed to ``s_{j-1} s_j ≥ δ²`` (both links ≥ ~3° off the plane)."""
HINGE_WEIGHT = 10.0


def unit_direction(value: Any) -> tuple[float, ...]:
    """A direction vector (2 or 3 numbers) normalised to unit length, so that every way of writing one
    direction (``[0.6, 0, 0.8]``, ``[3, 0, 4]``) is the same target.

    Raises:
        ValueError: not 2 or 3 finite numbers, or a length outside :data:`DIRECTION_RANGE` (zero, or so
            small or large that it cannot be normalised reliably), naming the value.
    """
    try:
        v = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError(f"Target.direction must be a 2- or 3-vector of numbers, got {value!r}") from None
    if v.shape not in ((2,), (3,)) or not np.all(np.isfinite(v)):
        raise ValueError(f"Target.direction must be a non-zero 2- or 3-vector, got {value!r}")
    length = math.hypot(*(float(x) for x in v))
    lo, hi = DIRECTION_RANGE
    if not lo <= length <= hi:
        raise ValueError(
            f"Target.direction must be a non-zero 2- or 3-vector of length between {lo:g} and {hi:g} "
            f"(it is normalised), got {value!r} (length {length:.3g})"
        )
    return tuple(float(x) / length for x in v)


@dataclass
class Target:
    """One morphology target.

    Give exactly one of ``joint`` (an int 1..N or a list: all of them must be critical) and ``count``
    (a Morse count, or a class name such as ``"S"`` of the strategy's class table).

    Attributes:
        joint: target joint(s), numbered 1..N from the base as in :mod:`morphnet.morphology.morse`.
        count: desired Morse count (or class name) along ``direction``.
        direction: ``"initial"`` (base tangent), ``"distal"`` (⟂ tip link, as in the labeller; joint N
            never counts), or a vector ``(3,)`` (planar scenes also accept ``(x, z)``), stored normalised
            (:func:`unit_direction`).
        alpha: barrier weight α of the seed's objective (0 disables the barrier).
        epsilon: barrier regulariser ε > 0.
        margin: required local margin (rad) at every target joint: ``min(asin|v·t_{i-1}|,
            asin|v·t_i|)``; for count targets the labeller's global margin ``min_k asin|v·t_k|``.
        lower, upper: actuation box replacing the scene's ``bounds`` (SI, ``actuation_dim`` each).
        field_max: bound on the uniform-field magnitude replacing the scene's ``field_max``.
        name: a label for reports.
    """

    joint: int | Sequence[int] | None = None
    count: int | str | None = None
    direction: str | Sequence[float] = "initial"
    alpha: float = 1e-6
    epsilon: float = 1e-6
    margin: float = 1e-3
    lower: Sequence[float] | None = None
    upper: Sequence[float] | None = None
    field_max: float | None = None
    name: str | None = None

    def __post_init__(self) -> None:
        if (self.joint is None) == (self.count is None):
            raise ValueError("Target: give exactly one of 'joint' and 'count'")
        if self.joint is not None:
            joints = [self.joint] if isinstance(self.joint, int | np.integer) else list(self.joint)
            if not joints:
                raise ValueError("Target.joint: empty list")
            for j in joints:
                if isinstance(j, bool) or not isinstance(j, int | np.integer) or int(j) < 1:
                    raise ValueError(f"Target.joint: joints are integers >= 1, got {j!r}")
            if len(set(joints)) != len(joints):
                raise ValueError(f"Target.joint: repeated joint in {joints}")
        if isinstance(self.direction, str):
            if self.direction not in DIRECTIONS:
                raise ValueError(
                    f"Target.direction: unknown strategy {self.direction!r}; use one of {DIRECTIONS} "
                    "or a vector ('max'/'sampled' are not smooth and cannot be targeted)"
                )
        else:
            self.direction = unit_direction(self.direction)
        if isinstance(self.count, str):
            strategy = self.direction if isinstance(self.direction, str) else "initial"
            table = {name: c for c, name in morse.CLASS_NAMES.get(strategy, {}).items()}
            if self.count not in table:
                raise ValueError(
                    f"Target.count: unknown class {self.count!r} for strategy {strategy!r} "
                    f"(known: {sorted(table)})"
                )
            self.count = table[self.count]
        if self.count is not None and (isinstance(self.count, bool) or int(self.count) < 0):
            raise ValueError(f"Target.count must be >= 0, got {self.count!r}")
        for name in ("alpha", "margin"):
            value = float(getattr(self, name))
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"Target.{name} must be finite and >= 0, got {value!r}")
        if not (math.isfinite(float(self.epsilon)) and float(self.epsilon) > 0):
            raise ValueError(f"Target.epsilon must be > 0, got {self.epsilon!r}")
        if self.field_max is not None and not (float(self.field_max) > 0):
            raise ValueError(f"Target.field_max must be > 0, got {self.field_max!r}")

    @property
    def joints(self) -> list[int]:
        """Target joints (1-based); empty for a count target."""
        if self.joint is None:
            return []
        return [int(self.joint)] if isinstance(self.joint, int | np.integer) else [int(j) for j in self.joint]

    def describe(self) -> str:
        what = f"joint {','.join(map(str, self.joints))}" if self.joint is not None else f"count {self.count}"
        d = (
            self.direction
            if isinstance(self.direction, str)
            else np.round(np.asarray(self.direction), 4).tolist()
        )
        return f"{self.name + ': ' if self.name else ''}{what} along {d}"

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], where: str = "target") -> Target:
        """Build a target from a plain mapping (CLI / YAML / JSON); ``joints`` and ``class`` are aliases.
        Every error is a ``ValueError`` naming ``where`` (e.g. ``targets[2]``), the key and the value."""
        if not isinstance(data, Mapping):
            raise ValueError(f"{where}: expected a mapping such as {{joint: 10}}, got {data!r}")
        data = dict(data)
        if "joints" in data:
            if "joint" in data:
                raise ValueError(f"{where}: give 'joint' or 'joints', not both")
            data["joint"] = data.pop("joints")
        if "class" in data:
            if "count" in data:
                raise ValueError(f"{where}: give 'count' or 'class', not both")
            data["count"] = data.pop("class")
        joint = data.get("joint")
        if joint is not None and not _joint_like(joint):
            raise ValueError(f"{where}.joint: a joint is an integer >= 1 (or a list of them), got {joint!r}")
        return from_mapping(cls, data, where)


def _joint_like(value: Any) -> bool:
    """An int, or a list of ints (bools excluded); emptiness and range are :class:`Target`'s checks."""

    def whole(x: Any) -> bool:
        return isinstance(x, int | np.integer) and not isinstance(x, bool)

    if whole(value):
        return True
    return isinstance(value, Sequence) and not isinstance(value, str) and all(whole(j) for j in value)


@dataclass
class ObjectiveSpec:
    """Batched objective description, one row per (target, start) pair.

    Attributes:
        v: fixed directions ``(P, 3)`` (ignored where ``distal``).
        distal: ``(P,)`` bool, direction ⟂ tip link recomputed from the shape.
        roles: ``(P, N)`` +1 must be critical (``J_j`` term), −1 must not (count targets), 0 free.
        alpha, epsilon, margin: ``(P,)``.
        count: ``(P,)`` long desired count, −1 for joint targets.
    """

    v: Tensor
    distal: Tensor
    roles: Tensor
    alpha: Tensor
    epsilon: Tensor
    margin: Tensor
    count: Tensor
    extra: dict[str, Any] = field(default_factory=dict)

    def expand(self, m: int) -> ObjectiveSpec:
        """A one-row spec broadcast (as views) to ``m`` rows."""
        rows: dict[str, Any] = {
            f.name: getattr(self, f.name).expand(m, *getattr(self, f.name).shape[1:])
            for f in fields(self)
            if f.name != "extra"
        }
        return ObjectiveSpec(**rows, extra=self.extra)

    def select(self, index: Tensor) -> ObjectiveSpec:
        rows: dict[str, Any] = {
            f.name: getattr(self, f.name)[index] for f in fields(self) if f.name != "extra"
        }
        return ObjectiveSpec(**rows, extra=self.extra)


def _distal(t: Tensor) -> Tensor:
    """Differentiable ``normalise(t_0 − (t_0·t_tip) t_tip)`` (the labeller's main rule)."""
    tip = t[:, -1]
    u = t[:, 0] - (t[:, 0] * tip).sum(-1, keepdim=True) * tip
    return u / torch.linalg.vector_norm(u, dim=-1, keepdim=True).clamp_min(1e-12)


def projections(t: Tensor, spec: ObjectiveSpec) -> tuple[Tensor, Tensor]:
    """Directions ``(P, 3)`` and projections ``s_k = v·t_k`` ``(P, K)`` (tip factor 0 for distal)."""
    v = spec.v.to(t.dtype)
    if bool(spec.distal.any()):
        v = torch.where(spec.distal[:, None], _distal(t), v)
    if v.ndim == 2 and v.shape[0] > 1 and v.stride(0) == 0:
        s = t @ v[0]  # one direction for every row (broadcast view)
    else:
        s = (t * v[:, None, :]).sum(-1)
    if bool(spec.distal.any()):
        s = torch.cat((s[:, :-1], torch.where(spec.distal[:, None], 0.0 * s[:, -1:], s[:, -1:])), 1)
    return v, s


def objective_terms(t: Tensor, spec: ObjectiveSpec) -> dict[str, Tensor]:
    """Objective and diagnostics of link tangents ``t (P, K, 3)``.

    Returns a dict with ``J (P,)``, ``s (P, K)``, ``a``, ``c``, ``product`` ``(P, N)``, ``v (P, 3)``.
    """
    v, s = projections(t, spec)
    a = 0.5 * (s[:, :-1] + s[:, 1:])
    c = s[:, 1:] - s[:, :-1]
    product = s[:, :-1] * s[:, 1:]
    alpha = spec.alpha[:, None].to(t.dtype)
    eps = spec.epsilon[:, None].to(t.dtype)
    crit = (spec.roles > 0).to(t.dtype)
    non = (spec.roles < 0).to(t.dtype)
    j_crit = crit * (a * a + alpha / (c * c + eps))
    j_non = non * HINGE_WEIGHT * torch.relu(HINGE_DELTA**2 - product) ** 2
    return {"J": j_crit.sum(-1) + j_non.sum(-1), "s": s, "a": a, "c": c, "product": product, "v": v}


def residuals(t: Tensor, spec: ObjectiveSpec) -> Tensor:
    """Residuals ``R (P, 3N)`` with ``J = Σ R²``: ``a_j``, ``√(α/(c_j²+ε))`` at target joints and
    ``√w · relu(δ² − s_{j-1}s_j)`` at excluded joints (zeros elsewhere)."""
    _, s = projections(t, spec)
    a = 0.5 * (s[:, :-1] + s[:, 1:])
    c = s[:, 1:] - s[:, :-1]
    product = s[:, :-1] * s[:, 1:]
    crit = (spec.roles > 0).to(t.dtype)
    non = (spec.roles < 0).to(t.dtype)
    barrier = spec.alpha[:, None].to(t.dtype).sqrt() * torch.rsqrt(c * c + spec.epsilon[:, None].to(t.dtype))
    hinge = math.sqrt(HINGE_WEIGHT) * torch.relu(HINGE_DELTA**2 - product)
    return torch.cat((crit * a, crit * barrier, non * hinge), dim=1)


def local_margin(s: Tensor, roles: Tensor) -> Tensor:
    """Signed local margin (rad) at the target joints: ``min_j asin(min(|s_{j-1}|, |s_j|))``, negative
    where a target joint has no sign change; ``+π/2`` where there is no target joint."""
    near = torch.minimum(s[:, :-1].abs(), s[:, 1:].abs()).clamp(max=1.0)
    signed = torch.where(s[:, :-1] * s[:, 1:] < 0, torch.asin(near), -torch.asin(near))
    signed = torch.where(roles > 0, signed, torch.full_like(signed, math.pi / 2))
    return signed.amin(-1)


def objective_theta_gradient(
    scene: Scene, theta: Tensor, spec: ObjectiveSpec
) -> tuple[dict[str, Tensor], Tensor]:
    """Objective terms at ``theta (P, N, d)`` and ``∂J/∂θ`` ``(P, N·d)``."""
    with torch.enable_grad():
        th = theta.detach().clone().requires_grad_(True)
        terms = objective_terms(scene.pose(th).tangents, spec)
        (grad,) = torch.autograd.grad(terms["J"].sum(), th)
    return {k: v.detach() for k, v in terms.items()}, grad.reshape(theta.shape[0], -1)


def residual_jacobian(
    scene: Scene, theta: Tensor, spec: ObjectiveSpec, sens: Tensor
) -> tuple[Tensor, Tensor]:
    """Residuals ``R (P, m)`` of :func:`~morphnet.inverse.target.residuals` and ``dR/dx = ∂R/∂θ · dθ*/dx``
    ``(P, m, n_x)`` for ``sens = dθ*/dx (P, N·d, n_x)`` (see :func:`output_jacobian`)."""
    return output_jacobian(lambda th: residuals(scene.pose(th).tangents, spec), theta, sens)
