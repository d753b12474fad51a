"""A scene: a robot, its magnets and the loads acting on it; total energy, gradient and Hessian.

Internally everything is non-dimensional (lengths / L, energies / (EI_ref/L)); the public
:meth:`Scene.energy`, :meth:`Scene.gradient` and :meth:`Scene.hessian` return SI values (J, N·m,
N·m/rad). The actuation vector ``u`` concatenates the loads' actuations in order
(:attr:`Scene.actuation_names`); fixed loads such as gravity have none.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch import Tensor

from morphnet.physics.chain import Chain, Elements, Pose
from morphnet.physics.hessian import ChainHessian, DenseHessian, HessianOperator
from morphnet.physics.loads.base import Array, BoundElements, Load, LoadContext
from morphnet.physics.robot import Discretisation, Magnet, Robot

if TYPE_CHECKING:
    from morphnet.dynamics.simulate import Motion
    from morphnet.physics.equilibrium import Equilibrium
    from morphnet.tracing.trace import Trace

__all__ = ["PHYSICS_VERSION", "Scene", "require_finite"]

PHYSICS_VERSION = 2
"""Version of the physical model a scene's equilibria come from; datasets record it and include it in their
content hash, so that files of another model are never resumed or mixed. 1: point loads on whichever link
held them, tendons through holes at link centres; 2: elastic sections split at point loads, tendons routed
parallel to the backbone (or between disks)."""


@dataclass
class _Slot:
    """Where a bound load's elements and actuation live in the scene-wide arrays."""

    load: Load
    points: slice
    vectors: slice
    actuation: slice


@dataclass
class _Tensors:
    """Scene constants as tensors of one dtype/device."""

    chain: Chain
    stiffness: Tensor  # (N·d,) non-dimensional
    rest: Tensor  # (N·d,)
    point_links: Tensor
    point_offsets: Tensor
    vector_links: Tensor
    vector_body: Tensor


def _numbered(names: list[str]) -> list[str]:
    """Make repeated actuation names unique by numbering them: ``T, T, T -> T_1, T_2, T_3``."""
    counts = {n: names.count(n) for n in names}
    seen: dict[str, int] = {}
    out = []
    for n in names:
        if counts[n] > 1:
            seen[n] = seen.get(n, 0) + 1
            out.append(f"{n}_{seen[n]}")
        else:
            out.append(n)
    return out


def require_finite(u: Tensor, names: Sequence[str]) -> None:
    """Raise a ``ValueError`` naming the first column (of ``names``) and sample of ``u (B, n_u)`` that is
    not finite."""
    bad = ~torch.isfinite(u)
    if bool(bad.any()):
        col = int(bad.any(0).nonzero()[0, 0])
        row = int(bad[:, col].nonzero()[0, 0])
        raise ValueError(f"actuation {names[col]} is not finite (sample {row})")


class Scene:
    """Robot + magnets + loads.

    Args:
        robot: the robot.
        magnets: embedded magnets.
        loads: energy terms (``morphnet.physics.loads``).
        bounds: optional override of the actuation box ``(lower, upper)``, each of length
            ``actuation_dim``.
        name: a label (e.g. the config name).
    """

    def __init__(
        self,
        robot: Robot,
        magnets: Sequence[Magnet] = (),
        loads: Sequence[Load] = (),
        bounds: tuple[Sequence[float], Sequence[float]] | None = None,
        name: str = "scene",
    ) -> None:
        self.robot = robot
        self.magnets = tuple(magnets)
        # each scene binds its own copies: a bound load holds its scene's discretisation, so one load object
        # given to several scenes (say at different N) must not be shared between them
        self.loads = tuple(copy.copy(load) for load in loads)
        self.name = name
        self.planar = robot.planar
        for load in self.loads:
            if not isinstance(load, Load):
                raise ValueError(f"loads must be morphnet.physics.loads objects, got {type(load).__name__}")
        splits = [s for load in self.loads for s in load.split_points(float(robot.length))]
        self.discretisation: Discretisation = robot.discretise(self.magnets, splits)
        self.length = float(robot.length)
        self.ei_ref = robot.nominal_EI
        self.energy_scale = self.ei_ref / self.length
        # load levels are computed in units of ei_ref; the robot bends as its compliant parts allow
        self._level_scale = self.ei_ref / robot.compliant_EI
        disc = self.discretisation
        links = np.array([disc.link_of(m.s) for m in self.magnets], dtype=np.int64)
        offsets = np.array([m.s - disc.link_start[k] for m, k in zip(self.magnets, links, strict=True)])
        ctx = LoadContext(
            planar=self.planar,
            length=self.length,
            energy_scale=self.energy_scale,
            chain=disc,
            magnets=self.magnets,
            magnet_links=links,
            magnet_offsets=offsets,
        )
        self.magnet_links = links
        self._slots: list[_Slot] = []
        elements: list[BoundElements] = []
        names: list[str] = []
        n_p = n_v = n_u = 0
        for load in self.loads:
            el = load.bind(ctx)
            own = list(load.actuation_names(self.planar))
            width = 1 if load.fixed else len(own)
            self._slots.append(
                _Slot(
                    load,
                    slice(n_p, n_p + el.point_links.size),
                    slice(n_v, n_v + el.vector_links.size),
                    slice(n_u, n_u + width),
                )
            )
            names.extend(own)
            elements.append(el)
            n_p += el.point_links.size
            n_v += el.vector_links.size
            n_u += width
        names = _numbered(names)
        self._elements = elements
        self._public_index = [
            i
            for slot in self._slots
            if not slot.load.fixed
            for i in range(slot.actuation.start, slot.actuation.stop)
        ]
        self._internal_width = n_u
        self.actuation_names: tuple[str, ...] = tuple(names)
        lo = [slot.load.bounds(self.planar)[0] for slot in self._slots if not slot.load.fixed]
        hi = [slot.load.bounds(self.planar)[1] for slot in self._slots if not slot.load.fixed]
        lower = np.concatenate(lo) if lo else np.zeros(0)
        upper = np.concatenate(hi) if hi else np.zeros(0)
        if bounds is not None:
            lower, upper = (np.asarray(b, dtype=float).reshape(-1) for b in bounds)
            if lower.shape != (self.actuation_dim,) or upper.shape != (self.actuation_dim,):
                raise ValueError(f"bounds must have actuation_dim={self.actuation_dim} entries each")
            if np.any(lower > upper):
                raise ValueError("bounds: lower exceeds upper")
        self.bounds: tuple[np.ndarray, np.ndarray] = (lower, upper)
        self._cache: dict[tuple[torch.dtype, torch.device], _Tensors] = {}

    # ------------------------------------------------------------------ description
    @property
    def actuation_dim(self) -> int:
        return len(self.actuation_names)

    @property
    def n_joints(self) -> int:
        return self.discretisation.n_joints

    @property
    def dof(self) -> int:
        """Degrees of freedom per joint (1 planar, 3 spatial)."""
        return self.robot.dof_per_joint

    @property
    def has_fixed_loads(self) -> bool:
        """Whether the scene has loads without actuation (switched on before the actuation ramp)."""
        return any(slot.load.fixed for slot in self._slots)

    @property
    def hessian_form(self) -> str:
        """Form of the Newton system (:meth:`evaluate`): ``"chain"`` (planar, no coupled load: tridiagonal
        in the joint angles' cumulative sums), ``"dense"`` (a coupled load without per-element second
        derivatives: tendons between disks) or ``"semiseparable"``."""
        coupled = [slot.load for slot in self._slots if slot.load.coupled]
        if any(not load.element_hessians for load in coupled):
            return "dense"
        return "chain" if self.planar and not coupled else "semiseparable"

    @property
    def field_max(self) -> float | None:
        """Bound on the uniform-field magnitude, when the scene has one."""
        from morphnet.physics.loads.field import UniformField

        for slot in self._slots:
            if isinstance(slot.load, UniformField):
                return slot.load.max_magnitude
        return None

    def actuation_slices(self) -> dict[str, slice]:
        """Public actuation columns of each non-fixed load, keyed by load class name (first wins)."""
        out: dict[str, slice] = {}
        start = 0
        for slot in self._slots:
            if slot.load.fixed:
                continue
            width = slot.actuation.stop - slot.actuation.start
            out.setdefault(type(slot.load).__name__, slice(start, start + width))
            start += width
        return out

    def __repr__(self) -> str:
        kind = "planar" if self.planar else "spatial"
        return (
            f"Scene({self.name!r}, {kind}, N={self.n_joints}, magnets={len(self.magnets)}, "
            f"loads={[type(s.load).__name__ for s in self._slots]}, actuation={self.actuation_names})"
        )

    # ------------------------------------------------------------------ tensors
    def tensors(self, dtype: torch.dtype, device: torch.device | str) -> _Tensors:
        """Scene constants for a dtype/device (cached)."""
        device = torch.device(device)
        key = (dtype, device)
        if key not in self._cache:
            disc = self.discretisation
            kw: dict[str, Any] = {"dtype": dtype, "device": device}

            def cat(arrays: list[np.ndarray], width: int | None) -> np.ndarray:
                if width is None:
                    return np.concatenate(arrays) if arrays else np.zeros(0, dtype=np.int64)
                return np.concatenate(arrays) if arrays else np.zeros((0, width))

            self._cache[key] = _Tensors(
                chain=Chain(torch.as_tensor(disc.link_lengths / self.length, **kw), self.planar),
                stiffness=torch.as_tensor(disc.stiffness.reshape(-1) / self.energy_scale, **kw),
                rest=torch.as_tensor(disc.rest_angles.reshape(-1), **kw),
                point_links=torch.as_tensor(
                    cat([e.point_links for e in self._elements], None), device=device
                ),
                point_offsets=torch.as_tensor(cat([e.point_offsets for e in self._elements], 3), **kw),
                vector_links=torch.as_tensor(
                    cat([e.vector_links for e in self._elements], None), device=device
                ),
                vector_body=torch.as_tensor(cat([e.vector_body for e in self._elements], 3), **kw),
            )
        return self._cache[key]

    # ------------------------------------------------------------------ actuation handling
    def check_actuation(
        self,
        u: Tensor | np.ndarray | Sequence[float],
        dtype: torch.dtype = torch.float64,
        device: torch.device | str = "cpu",
    ) -> Tensor:
        """Validate an actuation batch and return it as a ``(B, actuation_dim)`` tensor."""
        t = torch.as_tensor(np.array(u, dtype=float) if not isinstance(u, Tensor) else u).to(
            dtype=dtype, device=device
        )
        if t.ndim == 1:
            t = t[None]
        if t.ndim != 2 or t.shape[1] != self.actuation_dim:
            raise ValueError(
                f"actuation must have shape (B, {self.actuation_dim}) for {self.actuation_names}, "
                f"got {tuple(t.shape)}"
            )
        require_finite(t, self.actuation_names)
        start = 0
        for slot in self._slots:
            if slot.load.fixed:
                continue
            width = slot.actuation.stop - slot.actuation.start
            slot.load.validate(t[:, start : start + width], self.actuation_names[start : start + width])
            start += width
        return t

    def internal_actuation(self, u: Tensor, lam: Tensor | float = 1.0, fixed: Tensor | float = 1.0) -> Tensor:
        """Internal actuation ``(B, n_internal)`` at ramp parameter ``lam``, fixed-load factor ``fixed``."""
        b = u.shape[0]
        lam_t = torch.as_tensor(lam, dtype=u.dtype, device=u.device).reshape(-1, 1).expand(b, 1)
        fixed_t = torch.as_tensor(fixed, dtype=u.dtype, device=u.device).reshape(-1, 1).expand(b, 1)
        parts = []
        start = 0
        for slot in self._slots:
            if slot.load.fixed:
                parts.append(fixed_t)
                continue
            width = slot.actuation.stop - slot.actuation.start
            parts.append(slot.load.ramp(u[:, start : start + width], lam_t))
            start += width
        return torch.cat(parts, dim=1) if parts else u.new_zeros(b, 0)

    @property
    def convex(self) -> bool:
        """Whether every load's energy is convex in the joint coordinates: the total energy is then strictly
        convex (the elastic part is), so the equilibrium is unique and stable for every actuation."""
        return all(slot.load.convex for slot in self._slots)

    def intensity(self, u: Array, fixed: bool = False) -> Array:
        """Dimensionless load level ``(B,)`` of the actuation ``u`` (a tensor or a float64 numpy array;
        ``fixed=True``: of the fixed loads); zero for a convex scene (its equilibrium is unique at any load,
        so no ramp is needed)."""
        numpy = isinstance(u, np.ndarray)
        total = np.zeros(u.shape[0]) if numpy else u.new_zeros(u.shape[0])
        if self.convex:
            return total
        ones = np.ones((u.shape[0], 1)) if numpy else u.new_ones(u.shape[0], 1)
        start = 0
        for slot in self._slots:
            if slot.load.fixed:
                level = slot.load.intensity(ones) if fixed else None
            else:
                width = slot.actuation.stop - slot.actuation.start
                level = None if fixed else slot.load.intensity(u[:, start : start + width])
                start += width
            if level is not None:
                total = total + level
        return total * self._level_scale if self._level_scale != 1.0 else total

    # ------------------------------------------------------------------ energy
    def evaluate(
        self, theta: Tensor, u_internal: Tensor, order: int = 2, pose: Pose | None = None
    ) -> tuple[Tensor, Tensor | None, HessianOperator | None]:
        """Non-dimensional energy ``(B,)``, gradient ``(B, N·d)`` and Hessian operator (``(B, N·d, N·d)``).

        The Hessian is returned in an O(N) structured form: :class:`~morphnet.physics.hessian.ChainHessian`
        for a
        planar scene without coupled loads, else :class:`~morphnet.physics.hessian.SemiseparableHessian` —
        dense only with a coupled load that has no per-element second derivatives (tendons between disks).

        Args:
            theta: joint coordinates ``(B, N, d)``.
            u_internal: internal actuation from :meth:`internal_actuation`.
            order: 0 energy only, 1 with the gradient, 2 with the Hessian.
            pose: the kinematics of ``theta`` when the caller has them (:meth:`pose` with axes).
        """
        c = self.tensors(theta.dtype, theta.device)
        chain = c.chain
        if pose is None:
            pose = chain.pose(theta, with_axes=order > 0)
        x = theta.reshape(theta.shape[0], -1) - c.rest
        energy = 0.5 * (c.stiffness * x * x).sum(-1)
        y = chain.attach_points(pose, c.point_links, c.point_offsets)
        m = chain.attach_vectors(pose, c.vector_links, c.vector_body)
        f = torch.zeros_like(y) if order else None
        h = torch.zeros_like(m) if order else None
        local_grad: Tensor | None = None
        local_hess: Tensor | None = None
        for slot in self._slots:
            if slot.load.local:
                lt = slot.load.local_terms(theta, u_internal[:, slot.actuation], order)
                energy = energy + lt.energy
                if lt.grad is not None:
                    local_grad = lt.grad if local_grad is None else local_grad + lt.grad
                if order > 1 and lt.hess is not None:
                    local_hess = lt.hess if local_hess is None else local_hess + lt.hess
                continue
            terms = slot.load.evaluate(
                y[:, slot.points], m[:, slot.vectors], u_internal[:, slot.actuation], order
            )
            energy = energy + terms.energy
            if order:
                assert f is not None and h is not None
                if terms.f is not None:
                    f[:, slot.points] += terms.f
                if terms.h is not None:
                    h[:, slot.vectors] += terms.h
        if order == 0:
            return energy, None, None
        assert f is not None and h is not None
        el = Elements(c.point_links, y, f, c.vector_links, m, h)
        coupled = [slot for slot in self._slots if slot.load.coupled]
        if self.planar:
            load_grad, s = chain.planar_derivatives(pose, el, hessian=order > 1)
        else:
            load_grad, s = chain.gradient(pose, el), None
        grad = c.stiffness * x + load_grad
        if local_grad is not None:
            grad = grad + local_grad.reshape(grad.shape)
        if order == 1:
            return energy, grad, None
        if self.hessian_form == "chain":
            assert s is not None
            local_diag = None if local_hess is None else local_hess[..., 0, 0]
            return energy, grad, ChainHessian(c.stiffness, s, local_diag)
        per_element = [
            (
                slot,
                slot.load.element_hessian(
                    y[:, slot.points], m[:, slot.vectors], u_internal[:, slot.actuation]
                ),
            )
            for slot in coupled
        ]
        structured = [(slot.points, slot.vectors, q) for slot, q in per_element if q is not None]
        hess = chain.structured_hessian(pose, el, c.stiffness, structured, local_hess)
        dense_only = [slot for slot, q in per_element if q is None]
        if not dense_only:
            return energy, grad, hess
        # loads without per-element second derivatives (tendons between disks): dense JᵀQJ
        matrix = hess.dense()
        for slot in dense_only:
            matrix = matrix + self._coupled_hessian(slot, pose, c, y, m, u_internal)
        return energy, grad, DenseHessian(matrix)

    def _coupled_hessian(
        self, slot: _Slot, pose: Pose, c: _Tensors, y: Tensor, m: Tensor, u: Tensor
    ) -> Tensor:
        ys, ms = y[:, slot.points], m[:, slot.vectors]
        jy = c.chain.point_jacobian(pose, c.point_links[slot.points], ys)
        jm = c.chain.vector_jacobian(pose, c.vector_links[slot.vectors], ms)
        return slot.load.hessian(ys, ms, u[:, slot.actuation], jy, jm)

    def _prepare(self, theta: Tensor | np.ndarray, u: Tensor | np.ndarray) -> tuple[Tensor, Tensor]:
        th = torch.as_tensor(theta)
        if not th.is_floating_point():
            th = th.to(torch.float64)
        if th.ndim == 2:
            th = th[..., None] if self.planar else th.reshape(th.shape[0], -1, 3)
        if th.shape[1:] != (self.n_joints, self.dof):
            raise ValueError(f"theta must have shape (B, {self.n_joints}, {self.dof}), got {tuple(th.shape)}")
        ut = self.check_actuation(u, dtype=th.dtype, device=th.device)
        if ut.shape[0] != th.shape[0]:
            ut = ut.expand(th.shape[0], -1)
        return th, self.internal_actuation(ut)

    def energy(self, theta: Tensor | np.ndarray, u: Tensor | np.ndarray) -> Tensor:
        """Total potential energy (J), ``(B,)``."""
        th, ui = self._prepare(theta, u)
        return self.evaluate(th, ui, 0)[0] * self.energy_scale

    def gradient(self, theta: Tensor | np.ndarray, u: Tensor | np.ndarray) -> Tensor:
        """``∇_θ U`` (N·m), ``(B, N, d)``."""
        th, ui = self._prepare(theta, u)
        g = self.evaluate(th, ui, 1)[1]
        assert g is not None
        return g.reshape(th.shape) * self.energy_scale

    def hessian(self, theta: Tensor | np.ndarray, u: Tensor | np.ndarray) -> Tensor:
        """``∇²_θ U`` (N·m/rad), ``(B, N·d, N·d)``."""
        th, ui = self._prepare(theta, u)
        h = self.evaluate(th, ui, 2)[2]
        assert h is not None
        return h.dense() * self.energy_scale

    @property
    def fewest_joints(self) -> int:
        """The fewest joints a chain of this robot with these loads can have (the layout's fewest per elastic
        section times the sections)."""
        return self.robot.joints_per_section * len(self.discretisation.sections)

    def with_robot(self, **changes: Any) -> Scene:
        """The same magnets, loads, actuation bounds and name on ``replace(robot, **changes)`` (e.g. another
        ``n_joints`` or ``layout``)."""
        bounds = (self.bounds[0].tolist(), self.bounds[1].tolist())
        return Scene(replace(self.robot, **changes), self.magnets, self.loads, bounds, self.name)

    def pose(self, theta: Tensor) -> Pose:
        """Kinematics of joint coordinates ``(B, N, d)`` (positions in metres via ``pose.points * L``)."""
        return self.tensors(theta.dtype, theta.device).chain.pose(theta, with_axes=False)

    # ------------------------------------------------------------------ solving
    def solve(self, u: Tensor | np.ndarray | Sequence[float], **options: Any) -> Equilibrium:
        """Static equilibria for a batch of actuations; see :func:`morphnet.physics.equilibrium.solve`."""
        from morphnet.physics.equilibrium import solve

        return solve(self, u, **options)

    def trace(self, path: Tensor | np.ndarray | Sequence[Any], **options: Any) -> Trace:
        """Equilibria along actuation paths ``(B, T, n_u)``; see :func:`morphnet.tracing.trace.trace`."""
        from morphnet.tracing.trace import trace

        return trace(self, path, **options)

    def simulate(self, profile: Any, **options: Any) -> Motion:
        """Motions under an actuation profile over time; see :func:`morphnet.dynamics.simulate.simulate`."""
        from morphnet.dynamics.simulate import simulate

        return simulate(self, profile, **options)

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any] | str) -> Scene:
        """Build a scene from a mapping (e.g. a Hydra ``scene`` node) or a shipped scene's name; the mapping's
        layout and its checks are :func:`morphnet.physics.config.scene_arguments`'s."""
        from morphnet.physics.config import scene_arguments

        arguments = scene_arguments(cfg)
        try:
            return cls(**arguments)
        except ValueError as exc:
            raise ValueError(f"scene: {exc}") from None
