"""Common interface of the energy terms (loads) of a scene.

A load is built by the user with its physical parameters, then bound to a scene (robot discretisation,
magnets, planar flag, scales) once. Binding declares the *elements* it acts on (points and vectors
attached to links). During a solve the load evaluates, for a batch, its energy and its gradients with
respect to the world positions/vectors of its elements; the chain converts these to joint space.
All quantities a load returns are non-dimensional: lengths in units of ``L``, energies in ``EI/L``.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import Tensor

from morphnet.physics.robot import Discretisation, Magnet

Array = Tensor | np.ndarray
"""A tensor or a numpy array: the inputs of the load levels (:meth:`Load.intensity`)."""

__all__ = [
    "BoundElements",
    "BoundedLoad",
    "Load",
    "LoadContext",
    "LoadTerms",
    "LocalTerms",
    "congruence",
    "in_plane",
]


@dataclass(frozen=True)
class LoadContext:
    """What a load may know about its scene when it is bound.

    Attributes:
        planar: scene has one DoF per joint (bending in the x–z plane).
        length: robot length ``L`` (m), the length scale.
        energy_scale: ``EI_ref / L`` (J), the energy scale.
        chain: the PRB discretisation (SI).
        magnets: the scene's magnets, with ``magnet_links`` and ``magnet_offsets`` (m along the link).
    """

    planar: bool
    length: float
    energy_scale: float
    chain: Discretisation
    magnets: tuple[Magnet, ...]
    magnet_links: np.ndarray
    magnet_offsets: np.ndarray


@dataclass(frozen=True)
class BoundElements:
    """Elements a bound load acts on (numpy; the scene turns them into tensors).

    Attributes:
        point_links: link of each point ``(n_p,)``.
        point_offsets: body-frame offset of each point from its link's base, in units of L, ``(n_p, 3)``.
        vector_links: link of each vector ``(n_v,)``.
        vector_body: body-frame components of each vector ``(n_v, 3)`` (SI, e.g. A·m²).
    """

    point_links: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    point_offsets: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    vector_links: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    vector_body: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))


@dataclass
class LoadTerms:
    """A load's contribution for a batch (non-dimensional).

    Attributes:
        energy: ``(B,)``.
        f: ``∂V/∂y`` for its points, ``(B, n_p, 3)`` (None when it has none or ``order == 0``).
        h: ``∂V/∂m`` for its vectors, ``(B, n_v, 3)`` (None likewise).
    """

    energy: Tensor
    f: Tensor | None = None
    h: Tensor | None = None


@dataclass
class LocalTerms:
    """A local load's contribution (non-dimensional): a sum of per-joint terms of the joint coordinates.

    Attributes:
        energy: ``(B,)``.
        grad: ``∂U/∂θ`` ``(B, N, d)`` (None when ``order == 0``).
        hess: per-joint Hessian blocks ``(B, N, d, d)`` (None: zero, or ``order < 2``).
    """

    energy: Tensor
    grad: Tensor | None = None
    hess: Tensor | None = None


@dataclass
class ElementHessian:
    """``∂²V/∂y²``, ``∂²V/∂y∂m`` (and ``∂²V/∂m²``) of a load whose energy is a sum over elements ``e`` of
    ``V_e(y_e, m_e)`` — point ``e`` and vector ``e`` belong to the same element (same link).

    Attributes:
        yy: ``(B, n, 3, 3)`` symmetric.
        ym: ``(B, n, 3, 3)``, ``[a, b] = ∂²V/∂y_a∂m_b`` (None: zero).
        mm: ``(B, n, 3, 3)`` (None: zero).
    """

    yy: Tensor
    ym: Tensor | None = None
    mm: Tensor | None = None


def congruence(a: Tensor, q: Tensor, b: Tensor) -> Tensor:
    """``aᵀ q b`` summed over elements: ``a, b (B, n_e, 3, n)``, ``q (B, n_e, 3, 3)`` → ``(B, n, n)``.

    Written as broadcast products and sums rather than batched matmuls, whose BLAS kernels change
    with the batch size — results must not depend on which other samples share the batch.
    """
    qb = (q[..., :, :, None] * b[..., None, :, :]).sum(-2)  # (B, n_e, 3, n)
    return (a[..., :, :, None] * qb[..., :, None, :]).sum((1, 2))


def in_plane(u: Tensor, planar: bool) -> Tensor:
    """Expand actuation vectors to 3-D: ``(B, 2)`` ``(x, z)`` → ``(B, 3)`` in a planar scene."""
    if not planar:
        return u
    zero = torch.zeros_like(u[..., :1])
    return torch.cat((u[..., :1], zero, u[..., 1:2]), dim=-1)


class Load(ABC):
    """An energy term of the total potential.

    Subclasses set ``fixed = True`` when they have no actuation (their single internal parameter is a
    load factor in [0, 1] used to ramp them on), ``coupled = True`` when their element gradients depend on
    the configuration (then :meth:`hessian` adds ``JᵀQJ``; ``element_hessians = True`` when
    :meth:`element_hessian` gives it per element, so the Newton system stays structured), ``local = True``
    when the energy is a sum of per-joint terms of the joint coordinates (:meth:`local_terms`, no
    elements), and ``convex = True`` when the energy is convex in the joint coordinates (a scene whose
    loads are all convex has a unique equilibrium: no continuation is needed).
    """

    fixed: bool = False
    coupled: bool = False
    element_hessians: bool = False
    local: bool = False
    convex: bool = False

    def __init__(self) -> None:
        self._ctx: LoadContext | None = None

    @property
    def ctx(self) -> LoadContext:
        if self._ctx is None:
            raise RuntimeError(f"{type(self).__name__} is not bound to a scene")
        return self._ctx

    def actuation_names(self, planar: bool) -> tuple[str, ...]:
        """Names of this load's actuation components (empty for fixed loads)."""
        return ()

    def bounds(self, planar: bool) -> tuple[np.ndarray, np.ndarray]:
        """Box bounds ``(lower, upper)`` of the actuation (±inf where unbounded)."""
        n = len(self.actuation_names(planar))
        return np.full(n, -np.inf), np.full(n, np.inf)

    def split_points(self, length: float) -> tuple[float, ...]:
        """Arc lengths (m) where the load acts as a point load inside the robot of length ``length``: the
        robot's elastic sections are split there (:meth:`morphnet.physics.robot.Robot.discretise`)."""
        return ()

    def bind(self, ctx: LoadContext) -> BoundElements:
        """Attach to a scene; returns the elements the load acts on."""
        self._ctx = ctx
        return self._elements(ctx)

    @abstractmethod
    def _elements(self, ctx: LoadContext) -> BoundElements: ...

    def evaluate(self, y: Tensor, m: Tensor, u: Tensor, order: int) -> LoadTerms:
        """Energy (and element gradients when ``order ≥ 1``) of an element load for a batch.

        Args:
            y: its points' world positions ``(B, n_p, 3)`` (units of L).
            m: its vectors' world components ``(B, n_v, 3)``.
            u: its actuation slice ``(B, n_u)`` (SI), or the load factor ``(B, 1)`` of a fixed load.
            order: 0 energy only, ≥ 1 with ``f`` and ``h``.
        """
        raise NotImplementedError

    def local_terms(self, theta: Tensor, u: Tensor, order: int) -> LocalTerms:
        """Energy, gradient and per-joint Hessian blocks of a local load at joint coordinates
        ``theta (B, N, d)`` and actuation ``u (B, n_u)``."""
        raise NotImplementedError

    def hessian(self, y: Tensor, m: Tensor, u: Tensor, jy: Tensor, jm: Tensor) -> Tensor:
        """``JᵀQJ`` ``(B, n_dof, n_dof)`` of a coupled load from element Jacobians ``jy``, ``jm``."""
        raise NotImplementedError

    def element_hessian(self, y: Tensor, m: Tensor, u: Tensor) -> ElementHessian | None:
        """Second derivatives of a coupled load's energy per element, when it is a sum of per-element terms
        (then the chain assembles ``JᵀQJ`` in O(N)); None otherwise (the dense :meth:`hessian` is used)."""
        return None

    def intensity(self, u: Array) -> Array | None:
        """Dimensionless load level ``(B,)`` (e.g. ``Σ|m||B|s/EI``) that sizes continuation steps.

        ``u`` is a tensor or a float64 numpy array (the fused kernels' small batches: several times fewer
        microseconds per operation), so the level is written with operators both support. A level below 1
        is, for the loads that define it, within the known uniqueness bound of the equilibrium. None when
        the load does not define one.
        """
        return None

    def ramp(self, u: Tensor, lam: Tensor) -> Tensor:
        """Actuation at ramp parameter ``lam (B, 1)`` in [0, 1] of a quasi-static switch-on: a selection of
        ``u``'s components, some scaled by ``lam`` (the fused kernels read it as a matrix)."""
        return u * lam

    def validate(self, u: Tensor, names: Sequence[str]) -> None:  # noqa: B027 - optional hook
        """Raise ``ValueError`` naming the field when the actuation is not admissible (default: all are)."""


class BoundedLoad(Load):
    """A load whose actuation components each lie in ``±max_magnitude`` (None = unbounded; used by
    samplers and the inverse solver)."""

    def __init__(self, max_magnitude: float | None = None) -> None:
        super().__init__()
        if max_magnitude is not None and not (math.isfinite(max_magnitude) and max_magnitude > 0):
            raise ValueError(f"{type(self).__name__}.max_magnitude must be positive, got {max_magnitude!r}")
        self.max_magnitude = max_magnitude

    def bounds(self, planar: bool) -> tuple[np.ndarray, np.ndarray]:
        b = self.max_magnitude if self.max_magnitude is not None else np.inf
        n = len(self.actuation_names(planar))
        return np.full(n, -b), np.full(n, b)
