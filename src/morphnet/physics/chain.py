"""Kinematics of the PRB chain and the assembly of generalised forces and Hessians from loads.

Loads act on *elements*: material points ``y`` and material vectors ``m`` (magnetic moments) attached
to links. A load returns ``f = ∂V/∂y`` and ``h = ∂V/∂m``; the chain turns them into the joint gradient
with the virtual-work identity (a rotation ``a`` at joint ``j`` moves distal points by ``a × (y − q_j)``
and distal vectors by ``a × m``):

    g_j = Z_jᵀ Σ_{e distal of j} [(y_e − q_j) × f_e + m_e × h_e],      Z_j = R_j J_r(θ_j)

and into the part of the Hessian that comes from the curvature of the kinematics (``f``, ``h`` held
fixed): for joints ``i < j`` the block is ``Z_iᵀ (P_j − tr P_j I) Z_j`` with
``P_j = Σ_{e distal of j} (y_e − q_j) f_eᵀ + m_e h_eᵀ``, and the diagonal block is the Hessian of
``tr(Exp(θ_j) R_jᵀ P_j R_{j−1})``. Loads whose ``f``, ``h`` depend on the configuration (dipole fields,
tendons between disks) add ``JᵀQJ``: from per-element second derivatives in the same O(N) generator form
(:meth:`Chain.structured_hessian`), else densely through :meth:`Chain.point_jacobian` /
:meth:`Chain.vector_jacobian`.

The planar chain (rotations about +y) is the same algebra with ``Z_j = e_y``: all joint axes commute,
so the Hessian is ``s_{max(i, j)}`` with ``s_j = −Σ_{e distal of j} (y_e − q_j)·f_e + m_e·h_e``
(in-plane components).

Lengths are in units of the robot length ``L`` (non-dimensional) throughout.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from morphnet.physics.hessian import SemiseparableHessian
from morphnet.physics.loads.base import ElementHessian
from morphnet.physics.so3 import (
    exp_map,
    exp_trace_derivatives,
    matvec,
    mm,
    planar_rotation,
    right_jacobian,
    rotation_coefficients,
    skew,
)

__all__ = ["Chain", "Elements", "Pose"]


@dataclass
class Pose:
    """Configuration-dependent kinematic quantities of a batch.

    Attributes:
        theta: joint coordinates ``(B, N, d)``.
        points: link base points followed by the tip ``(B, N + 2, 3)``; joint ``j`` sits at
            ``points[:, j]``.
        rotations: link frames ``(B, N + 1, 3, 3)`` (spatial chains; planar ones build them on demand).
        phi: absolute link angles ``(B, N + 1)`` (planar chains only).
        cos_phi, sin_phi: their cosine and sine (planar chains only).
        axes: ``Z_j = R_j J_r(θ_j)`` for ``j = 1..N``, ``(B, N, 3, 3)`` (spatial chains only).
        radial: the exp-map coefficients ``(a0, b0, c0)`` of ``theta`` (spatial chains only).
    """

    theta: Tensor
    points: Tensor
    rotations: Tensor | None = None
    phi: Tensor | None = None
    cos_phi: Tensor | None = None
    sin_phi: Tensor | None = None
    axes: Tensor | None = None
    radial: tuple[Tensor, Tensor, Tensor] | None = None

    @property
    def frames(self) -> Tensor:
        """Link frames ``(B, N + 1, 3, 3)`` (columns: body x, y, tangent in world coordinates)."""
        if self.rotations is None:
            assert self.phi is not None
            self.rotations = planar_rotation(self.phi)
        return self.rotations

    @property
    def tangents(self) -> Tensor:
        """Link tangents ``(B, N + 1, 3)``."""
        if self.cos_phi is not None and self.sin_phi is not None:
            return _planar_vector(self.cos_phi, self.sin_phi, 0.0, 0.0, 1.0)
        return self.frames[..., 2]


@dataclass(frozen=True)
class Elements:
    """The points and vectors the loads act on, with the loads' gradients, for a batch of ``B``.

    Attributes:
        point_links: link of each point ``(n_p,)`` (int64).
        y: world positions of the points ``(B, n_p, 3)``.
        f: ``∂V/∂y`` at the points ``(B, n_p, 3)`` (force-like).
        vector_links: link of each vector ``(n_v,)`` (int64).
        m: world components of the vectors ``(B, n_v, 3)``.
        h: ``∂V/∂m`` for the vectors ``(B, n_v, 3)`` (field-like).
    """

    point_links: Tensor
    y: Tensor
    f: Tensor
    vector_links: Tensor
    m: Tensor
    h: Tensor


def _planar_vector(c: Tensor, s: Tensor, x: Tensor | float, y: Tensor | float, z: Tensor | float) -> Tensor:
    """Rotate body vectors ``(x, y, z)`` about +y by the angle with cosine ``c`` and sine ``s``."""
    y_t = torch.as_tensor(y, dtype=c.dtype, device=c.device).expand_as(c)
    return torch.stack((x * c + z * s, y_t, z * c - x * s), dim=-1)


def _distal_sum(per_link: Tensor) -> Tensor:
    """Sum over links ``k ≥ j`` for each joint ``j = 1..N``: ``(B, N+1, ...) -> (B, N, ...)``."""
    return per_link.flip(1).cumsum(1).flip(1)[:, 1:]


def _per_link(values: Tensor, links: Tensor, n_links: int) -> Tensor:
    """Scatter element values ``(B, n, ...)`` onto links ``(B, K, ...)`` by summation."""
    out = values.new_zeros((values.shape[0], n_links, *values.shape[2:]))
    return out.index_add_(1, links, values)


class Chain:
    """Serial chain of ``N + 1`` rigid links (link 0 clamped) joined by ``N`` elastic joints.

    Args:
        link_lengths: ``(N + 1,)`` lengths in units of L.
        planar: one rotation about +y per joint (``d = 1``) or an exp-map rotation vector (``d = 3``).
    """

    def __init__(self, link_lengths: Tensor, planar: bool) -> None:
        self.link_lengths = link_lengths
        self.planar = planar
        self.n_joints = link_lengths.shape[0] - 1
        self.dof = 1 if planar else 3

    # ------------------------------------------------------------------ kinematics
    def pose(self, theta: Tensor, with_axes: bool = True) -> Pose:
        """Link frames, points and (spatial) joint axes for joint coordinates ``theta (B, N, d)``."""
        b = theta.shape[0]
        if self.planar:
            # scans along the last, contiguous axis (torch's cumsum is several times slower along others)
            phi = torch.nn.functional.pad(theta[..., 0].cumsum(-1), (1, 0))  # (B, N + 1)
            c, s = torch.cos(phi), torch.sin(phi)
            px = torch.nn.functional.pad((s * self.link_lengths).cumsum(-1), (1, 0))
            pz = torch.nn.functional.pad((c * self.link_lengths).cumsum(-1), (1, 0))
            points = torch.stack((px, torch.zeros_like(px), pz), dim=-1)
            return Pose(theta=theta, points=points, phi=phi, cos_phi=c, sin_phi=s)
        radial = rotation_coefficients(theta)
        rel = exp_map(theta, radial)
        # R_k = R_{k−1} Exp(θ_k), one (B, 3, 3) product per joint: on the CPU several times faster than a
        # log-depth scan over (B, N, 3, 3) products, whose batched kernels are slow for 3 × 3 matrices
        frames_list = [torch.eye(3, dtype=theta.dtype, device=theta.device).expand(b, 3, 3)]
        for k in range(self.n_joints):
            frames_list.append(frames_list[-1] @ rel[:, k])
        frames = torch.stack(frames_list, dim=1)
        axes = mm(frames[:, 1:], right_jacobian(theta, radial)) if with_axes else None
        steps = frames[..., 2] * self.link_lengths[:, None]
        points = torch.cat((theta.new_zeros(b, 1, 3), steps.cumsum(1)), dim=1)
        return Pose(theta=theta, points=points, rotations=frames, axes=axes, radial=radial)

    def attach_points(self, pose: Pose, links: Tensor, offsets: Tensor) -> Tensor:
        """World positions ``(B, n, 3)`` of points with body offsets ``(n, 3)`` from their link's base."""
        return pose.points[:, links] + self.attach_vectors(pose, links, offsets)

    def attach_vectors(self, pose: Pose, links: Tensor, body: Tensor) -> Tensor:
        """World components ``(B, n, 3)`` of body-fixed vectors ``(n, 3)``."""
        if pose.cos_phi is not None and pose.sin_phi is not None:
            return _planar_vector(
                pose.cos_phi[:, links], pose.sin_phi[:, links], body[:, 0], body[:, 1], body[:, 2]
            )
        return matvec(pose.frames[:, links], body)

    # ------------------------------------------------------------------ assembly
    def gradient(self, pose: Pose, el: Elements) -> Tensor:
        """Joint gradient ``(B, N·d)`` of load energies with element gradients ``el.f``, ``el.h``."""
        if self.planar:
            return self.planar_derivatives(pose, el, hessian=False)[0]
        k = self.n_joints + 1
        moment = _per_link(torch.linalg.cross(el.y, el.f, dim=-1), el.point_links, k)
        moment = moment + _per_link(torch.linalg.cross(el.m, el.h, dim=-1), el.vector_links, k)
        force = _distal_sum(_per_link(el.f, el.point_links, k))
        c = _distal_sum(moment) - torch.linalg.cross(pose.points[:, 1:-1], force, dim=-1)
        assert pose.axes is not None
        return matvec(pose.axes.transpose(-1, -2), c).reshape(c.shape[0], -1)

    def planar_derivatives(
        self, pose: Pose, el: Elements, hessian: bool = True
    ) -> tuple[Tensor, Tensor | None]:
        """Gradient ``(B, N)`` and ``s_j`` ``(B, N)`` (``H_ij = s_{max(i,j)}``) of a planar chain.

        ``g_j = Σ_{e distal of j} [(y_e − q_j) × f_e + m_e × h_e]_y`` and
        ``s_j = −Σ_{e distal of j} (y_e − q_j)·f_e + m_e·h_e`` (in-plane components). Per-link sums of
        the four scalars (moment, f_x, f_z, dot) are scanned together along a contiguous axis.
        """
        y, f, m, h = el.y, el.f, el.m, el.h
        b, k = y.shape[0], self.n_joints + 1
        # rows (moment, f_x, f_z, dot) × (B, links): the suffix scans run along the contiguous last axis
        per_link = y.new_zeros(4 if hessian else 3, b, k)
        if y.shape[1]:
            fx, fz, yx, yz = f[..., 0], f[..., 2], y[..., 0], y[..., 2]
            rows = [yz * fx - yx * fz, fx, fz] + ([yx * fx + yz * fz] if hessian else [])
            per_link.index_add_(2, el.point_links, torch.stack(rows, 0))
        if m.shape[1]:
            hx, hz, mx, mz = h[..., 0], h[..., 2], m[..., 0], m[..., 2]
            per_link[0].index_add_(1, el.vector_links, mz * hx - mx * hz)
            if hessian:
                per_link[3].index_add_(1, el.vector_links, mx * hx + mz * hz)
        distal = per_link.flip(-1).cumsum(-1).flip(-1)[..., 1:]  # links ≥ j for joints j = 1..N, (rows, B, N)
        qx, qz = pose.points[:, 1:-1, 0], pose.points[:, 1:-1, 2]
        grad = distal[0] - (qz * distal[1] - qx * distal[2])
        if not hessian:
            return grad, None
        return grad, -(distal[3] - (qx * distal[1] + qz * distal[2]))

    def structured_hessian(
        self,
        pose: Pose,
        el: Elements,
        stiffness: Tensor,
        coupled: list[tuple[slice, slice, ElementHessian]],
        local: Tensor | None,
    ) -> SemiseparableHessian:
        """The Hessian ``(B, N·d, N·d)`` as a :class:`~morphnet.physics.hessian.SemiseparableHessian`, O(N)
        to build.

        For joints ``i < j`` the geometric block is ``Z_iᵀ W_j`` (``W_j = (P_j − tr P_j I) Z_j``); a coupled
        load's ``Σ_e J_eᵀ Q_e J_e`` (``J_e,j = −[y_e − q_j]× Z_j`` for a point, ``−[m_e]× Z_j`` for a vector)
        expands in ``[q_i]×`` and ``[q_j]×`` into per-element terms summed over the elements distal of
        ``j``, so the rows take the generators ``G_i = [Z_i; [q_i]× Z_i]``. Planar chains use ``Z = e_y``.

        Args:
            pose, el: the configuration and the element gradients.
            stiffness: joint stiffness ``(N·d,)``.
            coupled: per coupled load, the slices of its points and of its vectors (element ``e`` is point
                ``e`` and vector ``e``) and their :class:`~morphnet.physics.loads.base.ElementHessian`.
            local: per-joint Hessian blocks of local loads ``(B, N, d, d)`` or None.
        """
        b, n, d = pose.theta.shape
        k = self.n_joints + 1
        q = pose.points[:, 1:-1]
        if self.planar:
            z = torch.zeros(1, 1, 3, 1, dtype=q.dtype, device=q.device)
            z[..., 1, 0] = 1.0
            z = z.expand(b, n, 3, 1)
        else:
            assert pose.axes is not None
            z = pose.axes
        force = _distal_sum(_per_link(el.f, el.point_links, k))
        outer = _per_link(el.y[..., :, None] * el.f[..., None, :], el.point_links, k)
        outer = outer + _per_link(el.m[..., :, None] * el.h[..., None, :], el.vector_links, k)
        p = _distal_sum(outer) - q[..., :, None] * force[..., None, :]
        eye = torch.eye(3, dtype=p.dtype, device=p.device)
        w = mm(p - p.diagonal(dim1=-2, dim2=-1).sum(-1)[..., None, None] * eye, z)  # (B, N, 3, d)
        if self.planar:
            diag = mm(z.transpose(-1, -2), w)  # s_j
        else:
            a = mm(mm(pose.frames[:, 1:].transpose(-1, -2), p), pose.frames[:, :-1])
            diag = exp_trace_derivatives(pose.theta, a)[1]
        diag = diag + torch.diag_embed(stiffness.reshape(1, n, d))
        if local is not None:
            diag = diag + local
        if not coupled:
            return SemiseparableHessian(diag, z, w)
        (t0, t1), (u0, u1) = self._coupled_generators(el, coupled, k)
        qx = skew(q)
        top = mm(t0 + mm(t1, qx), z)
        bottom = mm(u0 + mm(u1, qx), z)
        qz = mm(qx, z)
        cdiag = mm(z.transpose(-1, -2), top) + mm(qz.transpose(-1, -2), bottom)
        diag = diag + 0.5 * (cdiag + cdiag.transpose(-1, -2))
        return SemiseparableHessian(diag, torch.cat((z, qz), dim=-2), torch.cat((w + top, bottom), dim=-2))

    def _coupled_generators(
        self, el: Elements, coupled: list[tuple[slice, slice, ElementHessian]], k: int
    ) -> tuple[tuple[Tensor, Tensor], tuple[Tensor, Tensor]]:
        """Suffix sums over the elements distal of each joint of the coupled loads' terms: the column
        generators are ``(T0 + T1 [q_j]×) Z_j`` (paired with ``Z_i``) and ``(U0 + U1 [q_j]×) Z_j`` (paired
        with ``[q_i]× Z_i``); each ``(B, N, 3, 3)``."""
        parts: list[list[Tensor]] = [[], [], [], []]
        links: list[Tensor] = []
        for psl, vsl, qe in coupled:
            y, mvec = el.y[:, psl], el.m[:, vsl]
            yx, mx = skew(y), skew(mvec)
            qyy = qe.yy
            t0 = yx.transpose(-1, -2) @ qyy @ yx
            t1 = -(yx.transpose(-1, -2) @ qyy)
            u0 = -(qyy @ yx)
            if qe.ym is not None:
                cross = yx.transpose(-1, -2) @ qe.ym @ mx
                t0 = t0 + cross + cross.transpose(-1, -2)
                t1 = t1 - mx.transpose(-1, -2) @ qe.ym.transpose(-1, -2)
                u0 = u0 - qe.ym @ mx
            if qe.mm is not None:
                t0 = t0 + mx.transpose(-1, -2) @ qe.mm @ mx
            for store, x in zip(parts, (t0, t1, u0, qyy), strict=True):
                store.append(x)
            links.append(el.point_links[psl])
        idx = torch.cat(links)
        t0, t1, u0, u1 = (_distal_sum(_per_link(torch.cat(x, dim=1), idx, k)) for x in parts)
        return (t0, t1), (u0, u1)

    def point_jacobian(self, pose: Pose, links: Tensor, y: Tensor) -> Tensor:
        """``∂y/∂θ`` for points on ``links (n,)`` at positions ``y (B, n, 3)``: ``(B, n, 3, N·d)``."""
        r = y[:, :, None, :] - pose.points[:, None, 1:-1, :]  # (B, n, N, 3)
        return self._jacobian(pose, links, r)

    def vector_jacobian(self, pose: Pose, links: Tensor, m: Tensor) -> Tensor:
        """``∂m/∂θ`` ``(B, n, 3, N·d)`` of vectors on ``links (n,)`` with world components ``m (B, n, 3)``."""
        return self._jacobian(pose, links, m[:, :, None, :].expand(-1, -1, self.n_joints, -1))

    def _jacobian(self, pose: Pose, links: Tensor, r: Tensor) -> Tensor:
        n = self.n_joints
        ancestor = (torch.arange(1, n + 1, device=links.device)[None, :] <= links[:, None]).to(r.dtype)
        if self.planar:  # e_y × r = (r_z, 0, −r_x)
            col = torch.stack((r[..., 2], torch.zeros_like(r[..., 0]), -r[..., 0]), dim=-1)
            return (col * ancestor[None, :, :, None]).transpose(-1, -2)
        assert pose.axes is not None
        blocks = -skew(r) @ pose.axes[:, None]  # (B, n, N, 3, 3)
        blocks = blocks * ancestor[None, :, :, None, None]
        return blocks.permute(0, 1, 3, 2, 4).reshape(r.shape[0], r.shape[1], 3, 3 * n)
