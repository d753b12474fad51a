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
tendons) add ``JᵀQJ`` through :meth:`Chain.point_jacobian` / :meth:`Chain.vector_jacobian`.

The planar chain (rotations about +y) is the same algebra with ``Z_j = e_y``: all joint axes commute,
so the Hessian is ``s_{max(i, j)}`` with ``s_j = −Σ_{e distal of j} (y_e − q_j)·f_e + m_e·h_e``
(in-plane components).

Lengths are in units of the robot length ``L`` (non-dimensional) throughout.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from morphnet.so3 import (
    Radial,
    exp_map,
    exp_trace_derivatives,
    matvec,
    planar_rotation,
    radial_coefficients,
    right_jacobian,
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
        radial: the exp-map coefficients of ``theta`` (spatial chains only).
    """

    theta: Tensor
    points: Tensor
    rotations: Tensor | None = None
    phi: Tensor | None = None
    cos_phi: Tensor | None = None
    sin_phi: Tensor | None = None
    axes: Tensor | None = None
    radial: Radial | None = None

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
        n = self.n_joints
        idx = torch.arange(n, device=link_lengths.device)
        self._max_index = torch.maximum(idx[:, None], idx[None, :])
        self._upper_blocks = (idx[:, None] < idx[None, :]).repeat_interleave(3, 0).repeat_interleave(3, 1)

    # ------------------------------------------------------------------ kinematics
    def pose(self, theta: Tensor, with_axes: bool = True) -> Pose:
        """Link frames, points and (spatial) joint axes for joint coordinates ``theta (B, N, d)``."""
        b = theta.shape[0]
        if self.planar:
            # scans run over the leading axis of batch-last copies: each step adds a whole row
            zero = theta.new_zeros(1, b)
            phi_t = torch.cat((zero, theta[..., 0].t().cumsum(0)), dim=0)  # (N + 1, B)
            c_t, s_t = torch.cos(phi_t), torch.sin(phi_t)
            lengths = self.link_lengths[:, None]
            px = torch.cat((zero, (s_t * lengths).cumsum(0)), dim=0).t()
            pz = torch.cat((zero, (c_t * lengths).cumsum(0)), dim=0).t()
            points = torch.stack((px, torch.zeros_like(px), pz), dim=-1)
            return Pose(theta=theta, points=points, phi=phi_t.t(), cos_phi=c_t.t(), sin_phi=s_t.t())
        radial = radial_coefficients(theta)
        eye = torch.eye(3, dtype=theta.dtype, device=theta.device).expand(b, 1, 3, 3)
        frames = torch.cat((eye, exp_map(theta, radial)), dim=1)
        # R_k = Exp(θ_1) ⋯ Exp(θ_k) by a Hillis–Steele scan: ⌈log2(N + 1)⌉ batched products
        shift = 1
        while shift <= self.n_joints:
            frames = torch.cat((frames[:, :shift], frames[:, :-shift] @ frames[:, shift:]), dim=1)
            shift *= 2
        axes = frames[:, 1:] @ right_jacobian(theta, radial) if with_axes else None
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
        # batch-last layout (rows, links, B): the distal scan adds whole rows of B values per link
        per_link = y.new_zeros(4 if hessian else 3, k, b)
        if y.shape[1]:
            fx, fz, yx, yz = f[..., 0].t(), f[..., 2].t(), y[..., 0].t(), y[..., 2].t()
            rows = [yz * fx - yx * fz, fx, fz] + ([yx * fx + yz * fz] if hessian else [])
            per_link.index_add_(1, el.point_links, torch.stack(rows, 0))
        if m.shape[1]:
            hx, hz, mx, mz = h[..., 0].t(), h[..., 2].t(), m[..., 0].t(), m[..., 2].t()
            zero = torch.zeros_like(hx)
            rows = [mz * hx - mx * hz, zero, zero] + ([mx * hx + mz * hz] if hessian else [])
            per_link.index_add_(1, el.vector_links, torch.stack(rows, 0))
        distal = per_link.flip(1).cumsum(1).flip(1)[:, 1:]  # links ≥ j for joints j = 1..N, (rows, N, B)
        qx, qz = pose.points[:, 1:-1, 0].t(), pose.points[:, 1:-1, 2].t()
        grad = (distal[0] - (qz * distal[1] - qx * distal[2])).t()
        if not hessian:
            return grad, None
        s = -(distal[3] - (qx * distal[1] + qz * distal[2]))
        return grad, s.t()

    def geometric_hessian(self, pose: Pose, el: Elements) -> Tensor:
        """Hessian ``(B, N·d, N·d)`` of load energies at fixed element gradients ``el.f``, ``el.h``."""
        if self.planar:
            s = self.planar_derivatives(pose, el)[1]
            assert s is not None
            return s[:, self._max_index]
        k = self.n_joints + 1
        q = pose.points[:, 1:-1]
        force = _distal_sum(_per_link(el.f, el.point_links, k))
        outer = _per_link(el.y[..., :, None] * el.f[..., None, :], el.point_links, k)
        outer = outer + _per_link(el.m[..., :, None] * el.h[..., None, :], el.vector_links, k)
        p = _distal_sum(outer) - q[..., :, None] * force[..., None, :]
        eye = torch.eye(3, dtype=p.dtype, device=p.device)
        mj = p - p.diagonal(dim1=-2, dim2=-1).sum(-1)[..., None, None] * eye
        assert pose.axes is not None
        b, n = p.shape[0], self.n_joints
        z = pose.axes
        w = mj @ z  # (B, N, 3, 3)
        # all blocks Z_iᵀ W_j at once: [Z_1 … Z_N]ᵀ [W_1 … W_N], then keep the blocks with i < j
        z_row = z.permute(0, 2, 1, 3).reshape(b, 3, 3 * n)
        w_row = w.permute(0, 2, 1, 3).reshape(b, 3, 3 * n)
        upper = (z_row.transpose(1, 2) @ w_row) * self._upper_blocks.to(p.dtype)
        hess = upper + upper.transpose(1, 2)
        a = pose.frames[:, 1:].transpose(-1, -2) @ p @ pose.frames[:, :-1]
        _, diag = exp_trace_derivatives(pose.theta, a, pose.radial)
        idx = torch.arange(n, device=p.device)
        hess.view(b, n, 3, n, 3)[:, idx, :, idx, :] = diag.transpose(0, 1)
        return hess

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
