"""Inertia and viscous drag of the PRB chain: lumped elements, their motion, and the O(N) mass matrix.

Every link carries *elements*: its rod material (mass ``ρ A l`` at the link's centre, rotary inertia
``ρ I l + m l²/12`` about a transverse axis and ``ρ I_p l`` about the tangent) and the magnets on it (mass
at the magnet's centre, :attr:`~morphnet.physics.robot.Magnet.transverse_inertia`). Viscous fluid drag is
the same kind of element with a drag coefficient in place of the mass (``c l`` at the centre, ``c l³/12``
for the link's spin about a transverse axis), so one set of routines serves both.

With point velocities ``ẏ_e = J_e θ̇`` and link angular velocities ``ω_k = Σ_{j ≤ k} Z_j θ̇_j`` the kinetic
energy is ``½ θ̇ᵀ M θ̇`` with

    M_ij = Z_iᵀ [ Σ_{e distal of max(i, j)} m_e [y_e − q_i]×ᵀ [y_e − q_j]× + I_e ] Z_j ,

a matrix whose coupling of joints ``i < j`` factors through sums over the elements distal of ``j``:
``M_ij = G_iᵀ F_j`` with ``G_i = [Z_i; [q_i]× Z_i]`` and
``F_j = [(A_j + [S1_j]× [q_j]×) Z_j; (S0_j [q_j]× − [S1_j]×) Z_j]`` (``S0, S1, A`` the suffix sums of
``m_e``, ``m_e y_e`` and ``I_e − m_e [y_e]×²``). It is never formed: :func:`generators` returns these O(N)
generators, which stack onto those of the statics' :class:`~morphnet.physics.hessian.SemiseparableHessian`
(the sum of two semiseparable matrices is one with the generators concatenated), and the equations of
motion need ``M θ̈ + c(θ, θ̇)`` only as a generalised force: :func:`generalised_force` of the inertial
forces ``m_e ÿ_e`` and couples ``I α + ω × I ω`` from the recursive accelerations (:func:`motion`). The
planar chain is the same algebra with ``Z_j = e_y`` (in-plane vectors, rank 3).

Lengths are in units of the robot length ``L``, masses in ``energy_scale · s² / L²`` (so that ``½ m v²``
is in units of the scene's energy scale with ``v`` in ``L/s``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor

from morphnet.physics.chain import Chain, Elements, Pose
from morphnet.physics.scene import Scene
from morphnet.physics.so3 import SERIES_BELOW, matvec, mm, radial_coefficients, skew

__all__ = [
    "C2_SERIES",
    "Kinematics",
    "Lumped",
    "generalised_force",
    "generators",
    "inertial_force",
    "kinetic_energy",
    "lumped",
    "motion",
    "newton_generators",
    "right_jacobian_coefficients",
    "right_jacobian_derivative",
]


@dataclass(frozen=True)
class Lumped:
    """Lumped elements of a chain (numpy, non-dimensional), one per link centre and per magnet.

    Attributes:
        links: link of each element ``(n_e,)`` (int64).
        offsets: body offsets from the link's base ``(n_e, 3)``.
        mass: element masses ``(n_e,)``.
        drag: element drag coefficients (force per velocity) ``(n_e,)``.
        transverse, axial: rotary inertia per link about a transverse axis and about the tangent
            ``(N + 1,)``; ``spin_drag``: drag of a link's rotation about a transverse axis ``(N + 1,)``.
    """

    links: np.ndarray
    offsets: np.ndarray
    mass: np.ndarray
    drag: np.ndarray
    transverse: np.ndarray
    axial: np.ndarray
    spin_drag: np.ndarray

    def tensors(self, dtype: torch.dtype, device: torch.device | str) -> dict[str, Tensor]:
        out = {k: torch.as_tensor(getattr(self, k), dtype=dtype, device=device) for k in self.__annotations__}
        out["links"] = torch.as_tensor(self.links, device=device)
        return out


def lumped(scene: Scene, drag_per_length: float = 0.0) -> Lumped:
    """The elements of a :class:`~morphnet.physics.scene.Scene`'s chain: rod mass from ``Robot.density``
    and the section, magnet masses and inertias, and (``drag_per_length`` in N·s/m², SI) fluid drag.

    Raises:
        ValueError: the robot has no mass (``Robot.density`` and ``Magnet.mass`` all zero).
    """
    robot, disc = scene.robot, scene.discretisation
    L, es = scene.length, scene.energy_scale
    lengths = disc.link_lengths
    rho = robot.density
    d_o, d_i = robot.outer_diameter or 0.0, robot.inner_diameter
    second_moment = math.pi * (d_o**4 - d_i**4) / 64
    rod_mass = rho * robot.area * lengths
    transverse = rho * second_moment * lengths + rod_mass * lengths**2 / 12
    axial = 2 * rho * second_moment * lengths
    links = [np.arange(lengths.size)]
    offsets = [np.stack([np.zeros_like(lengths), np.zeros_like(lengths), lengths / 2], 1)]
    mass = [rod_mass]
    drag = [drag_per_length * lengths]
    if scene.magnets:
        links.append(np.asarray(scene.magnet_links))
        off = np.zeros((len(scene.magnets), 3))
        off[:, 2] = [m.s - disc.link_start[k] for m, k in zip(scene.magnets, scene.magnet_links, strict=True)]
        offsets.append(off)
        mass.append(np.array([m.mass for m in scene.magnets]))
        drag.append(np.zeros(len(scene.magnets)))
        np.add.at(transverse, scene.magnet_links, [m.transverse_inertia for m in scene.magnets])
    masses = np.concatenate(mass)
    if not masses.sum() > 0:
        raise ValueError("the robot has no mass: set Robot.density (with outer_diameter) or Magnet.mass")
    # ½ m v² with v in L/s in units of energy_scale: m L² / es; rotary inertia I / es
    return Lumped(
        links=np.concatenate(links).astype(np.int64),
        offsets=np.concatenate(offsets) / L,
        mass=masses * L**2 / es,
        drag=np.concatenate(drag) * L**2 / es,
        transverse=transverse / es,
        axial=axial / es,
        spin_drag=drag_per_length * lengths**3 / 12 / es,
    )


@dataclass
class Kinematics:
    """First and second time derivatives along a chain (a state ``θ, θ̇, θ̈``).

    Attributes:
        y: element positions ``(B, n_e, 3)``; ``v``, ``a``: their velocities and accelerations.
        omega, alpha: link angular velocities and accelerations ``(B, N + 1, 3)`` (world; planar: the
            y component only, the others 0).
        base_v, base_a: velocities and accelerations of the link base points ``(B, N + 1, 3)``.
    """

    y: Tensor
    v: Tensor
    a: Tensor
    omega: Tensor
    alpha: Tensor
    base_v: Tensor
    base_a: Tensor


def _pad(x: Tensor) -> Tensor:
    """Prepend a zero along dim 1."""
    return torch.cat((torch.zeros_like(x[:, :1]), x), dim=1)


def _cross(a: Tensor, b: Tensor) -> Tensor:
    return torch.linalg.cross(a, b, dim=-1)


def motion(chain: Chain, pose: Pose, el: dict[str, Tensor], rate: Tensor, accel: Tensor) -> Kinematics:
    """Element velocities and accelerations and link angular rates of joint rates ``rate (B, N, d)`` and
    accelerations ``accel (B, N, d)`` at ``pose``, by the forward recursion (O(N)):
    ``ω_k = ω_{k−1} + Z_k θ̇_k``, ``α_k = α_{k−1} + Z_k θ̈_k + ω_{k−1} × Z_k θ̇_k + R_k (DJ_r[θ̇_k]) θ̇_k``,
    ``p̈_{k+1} = p̈_k + l_k (α_k × t_k + ω_k × (ω_k × t_k))`` and for an element at ``r = y − p_k`` on link
    ``k``: ``ÿ = p̈_k + α_k × r + ω_k × (ω_k × r)``."""
    links, lengths = el["links"], chain.link_lengths
    y = chain.attach_points(pose, links, el["offsets"])
    r = y - pose.points[:, links]
    if chain.planar:
        w, dw = _pad(rate[..., 0].cumsum(-1)), _pad(accel[..., 0].cumsum(-1))  # (B, N + 1) about +y
        c, s = pose.cos_phi, pose.sin_phi
        assert c is not None and s is not None
        # t = (s, 0, c); e_y × t = (c, 0, −s); ω × (ω × t) = −ω² t
        tx, tz = s * lengths, c * lengths
        vx = _pad((w * tz).cumsum(-1))[:, :-1]
        vz = _pad((-w * tx).cumsum(-1))[:, :-1]
        ax = _pad((dw * tz - w * w * tx).cumsum(-1))[:, :-1]
        az = _pad((-dw * tx - w * w * tz).cumsum(-1))[:, :-1]
        we, dwe = w[:, links], dw[:, links]
        rx, rz = r[..., 0], r[..., 2]
        zero = torch.zeros_like(rx)
        v = torch.stack((vx[:, links] + we * rz, zero, vz[:, links] - we * rx), -1)
        a = torch.stack(
            (ax[:, links] + dwe * rz - we * we * rx, zero, az[:, links] - dwe * rx - we * we * rz), -1
        )
        zw = torch.zeros_like(w)
        base_v, base_a = torch.stack((vx, zw, vz), -1), torch.stack((ax, zw, az), -1)
        return Kinematics(
            y, v, a, torch.stack((zw, w, zw), -1), torch.stack((zw, dw, zw), -1), base_v, base_a
        )
    assert pose.axes is not None
    inc = matvec(pose.axes, rate)  # Z_k θ̇_k, (B, N, 3)
    w = _pad(inc.cumsum(1))  # (B, N + 1, 3)
    djr = _right_jacobian_rate(pose.theta, rate)
    frames = pose.frames
    dinc = matvec(pose.axes, accel) + _cross(w[:, :-1], inc) + matvec(frames[:, 1:], djr)
    dw = _pad(dinc.cumsum(1))
    t = frames[..., 2] * lengths[:, None]
    pv = _pad(_cross(w, t).cumsum(1))[:, :-1]
    pa = _pad((_cross(dw, t) + _cross(w, _cross(w, t))).cumsum(1))[:, :-1]
    we, dwe = w[:, links], dw[:, links]
    v = pv[:, links] + _cross(we, r)
    a = pa[:, links] + _cross(dwe, r) + _cross(we, _cross(we, r))
    return Kinematics(y, v, a, w, dw, pv, pa)


def _right_jacobian_rate(w: Tensor, v: Tensor) -> Tensor:
    """``(DJ_r(w)[v]) v`` ``(..., 3)``: :func:`right_jacobian_derivative` with ``a = b = v`` (whose ``v × v``
    terms vanish): ``−b1 (w·v) w × v + c1 (w·v) w × (w × v) + c0 v × (w × v)``."""
    return right_jacobian_derivative(w, v, v, right_jacobian_coefficients(w))


def _rotary(pose: Pose, transverse: Tensor, axial: Tensor, x: Tensor) -> Tensor:
    """``I_k x_k`` for link inertias ``transverse·(1 − t tᵀ) + axial·t tᵀ`` and world vectors
    ``x (B, N + 1, 3)``."""
    t = pose.tangents
    along = (t * x).sum(-1, keepdim=True) * t
    return transverse[:, None] * (x - along) + axial[:, None] * along


def generalised_force(
    chain: Chain, pose: Pose, el: dict[str, Tensor], force: Tensor, couple: Tensor
) -> Tensor:
    """``Σ_e J_eᵀ F_e + Σ_k J_ω,kᵀ τ_k`` ``(B, N·d)`` for world forces ``force (B, n_e, 3)`` at the elements
    and world couples ``couple (B, N + 1, 3)`` on the links (the virtual-work assembly of the statics)."""
    b = force.shape[0]
    y = chain.attach_points(pose, el["links"], el["offsets"])
    empty = force.new_zeros(b, 0, 3)
    none = torch.zeros(0, dtype=torch.int64, device=force.device)
    g = chain.gradient(pose, Elements(el["links"], y, force, none, empty, empty))
    distal = couple.flip(1).cumsum(1).flip(1)[:, 1:]  # links ≥ j for joints 1..N
    if chain.planar:
        return g + distal[..., 1]
    assert pose.axes is not None
    return g + matvec(pose.axes.transpose(-1, -2), distal).reshape(b, -1)


def inertial_force(
    chain: Chain, pose: Pose, el: dict[str, Tensor], rate: Tensor, accel: Tensor, damped: bool
) -> Tensor:
    """``M θ̈ + c(θ, θ̇)`` and, ``damped``, the fluid drag ``C_f θ̇``: the generalised force ``(B, N·d)`` of
    ``m ÿ + c ẏ`` at the elements and ``I α + ω × I ω + c_s ω⊥`` on the links."""
    if chain.planar:
        return _planar_inertial_force(chain, pose, el, rate[..., 0], accel[..., 0], damped)
    mo = motion(chain, pose, el, rate, accel)
    force = el["mass"][:, None] * mo.a
    spin = _rotary(pose, el["transverse"], el["axial"], mo.omega)
    couple = _rotary(pose, el["transverse"], el["axial"], mo.alpha) + _cross(mo.omega, spin)
    if damped:
        force = force + el["drag"][:, None] * mo.v
        couple = couple + _rotary(pose, el["spin_drag"], torch.zeros_like(el["spin_drag"]), mo.omega)
    return generalised_force(chain, pose, el, force, couple)


def _suffix(x: Tensor) -> Tensor:
    """Sums over links ``k ≥ j`` for joints ``j = 1..N`` of per-link values ``(..., N + 1)``."""
    return x.flip(-1).cumsum(-1).flip(-1)[..., 1:]


def _planar_inertial_force(
    chain: Chain, pose: Pose, el: dict[str, Tensor], rate: Tensor, accel: Tensor, damped: bool
) -> Tensor:
    """:func:`inertial_force` of a planar chain in in-plane scalars (the same recursion as :func:`motion`),
    ``rate``, ``accel`` ``(B, N)``. The first ``N + 1`` elements are the link centres (:func:`lumped`), taken
    link by link without gathers; the others (magnets) are gathered from their links."""
    links, lengths = el["links"], chain.link_lengths
    k = chain.n_joints + 1
    c, s = pose.cos_phi, pose.sin_phi
    assert c is not None and s is not None
    w, dw = _pad(rate.cumsum(-1)), _pad(accel.cumsum(-1))
    tx, tz = s * lengths, c * lengths
    w2 = w * w
    ax = _pad((dw * tz - w2 * tx).cumsum(-1))[:, :-1]  # link base points (B, N + 1)
    az = _pad((-dw * tx - w2 * tz).cumsum(-1))[:, :-1]
    if damped:
        vx = _pad((w * tz).cumsum(-1))[:, :-1]
        vz = _pad((-w * tx).cumsum(-1))[:, :-1]
    px, pz = pose.points[:, :-1, 0], pose.points[:, :-1, 2]

    def forces(
        rx: Tensor, rz: Tensor, sel: slice, at: Tensor | None
    ) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
        """Force and position of the elements ``sel`` at world offsets ``rx, rz`` from their link bases."""

        def g(x: Tensor) -> Tensor:
            return x if at is None else x[:, at]

        we, dwe = g(w), g(dw)
        m = el["mass"][sel]
        fx = m * (g(ax) + dwe * rz - we * we * rx)
        fz = m * (g(az) - dwe * rx - we * we * rz)
        if damped:
            cd = el["drag"][sel]
            fx = fx + cd * (g(vx) + we * rz)
            fz = fz + cd * (g(vz) - we * rx)
        return fx, fz, g(px) + rx, g(pz) + rz, we

    half = 0.5 * lengths
    fx, fz, yx, yz, _ = forces(half * s, half * c, slice(0, k), None)
    rows = torch.stack((yz * fx - yx * fz + el["transverse"] * dw, fx, fz), 0)  # per link (3, B, N + 1)
    if damped:
        rows[0] += el["spin_drag"] * w
    if links.numel() > k:
        at = links[k:]
        ox, oz = el["offsets"][k:, 0], el["offsets"][k:, 2]
        ce, se = c[:, at], s[:, at]
        fx, fz, yx, yz, _ = forces(ox * ce + oz * se, oz * ce - ox * se, slice(k, None), at)
        rows = rows.index_add(2, at, torch.stack((yz * fx - yx * fz, fx, fz), 0))
    distal = _suffix(rows)
    qx, qz = pose.points[:, 1:-1, 0], pose.points[:, 1:-1, 2]
    return distal[0] - (qz * distal[1] - qx * distal[2])


def kinetic_energy(pose: Pose, el: dict[str, Tensor], mo: Kinematics) -> Tensor:
    """``½ Σ m_e |ẏ_e|² + ½ Σ ω_k·I_k ω_k`` per sample ``(B,)``."""
    trans = (el["mass"] * (mo.v * mo.v).sum(-1)).sum(-1)
    rot = (mo.omega * _rotary(pose, el["transverse"], el["axial"], mo.omega)).sum((-1, -2))
    return 0.5 * (trans + rot)


def generators(
    chain: Chain, pose: Pose, el: dict[str, Tensor], weight: Tensor, spin: Tensor, axial: Tensor
) -> tuple[Tensor, Tensor, Tensor]:
    """Diagonal blocks ``(B, N, d, d)`` and generators ``G, F`` ``(B, N, r, d)`` of
    ``Σ_e J_eᵀ w_e J_e + Σ_k J_ω,kᵀ I_k J_ω,k`` for per-sample element weights ``weight (B, n_e)`` and link
    rotary weights ``spin``, ``axial`` ``(B, N + 1)`` (a combination of masses and drag coefficients): the
    mass matrix with ``weight = m``, the drag matrix with ``weight = c``; ``r = 3`` planar, ``6`` spatial."""
    b, n = pose.theta.shape[0], chain.n_joints
    links = el["links"]
    y = chain.attach_points(pose, links, el["offsets"])
    q = pose.points[:, 1:-1]  # joints (B, N, 3)

    def distal(per_element: Tensor, per_link: Tensor | None = None) -> Tensor:
        out = per_element.new_zeros((b, n + 1, *per_element.shape[2:]))
        out.index_add_(1, links, per_element)
        if per_link is not None:
            out = out + per_link
        return out.flip(1).cumsum(1).flip(1)[:, 1:]

    if chain.planar:
        yx, yz = y[..., 0], y[..., 2]
        s0 = distal(weight)
        s1x, s1z = distal(weight * yx), distal(weight * yz)
        a = distal(weight * (yx * yx + yz * yz), spin)
        qx, qz = q[..., 0], q[..., 2]
        left = torch.stack((torch.ones_like(qx), qx, qz), -1)[..., None]  # (B, N, 3, 1)
        right = torch.stack((a - qx * s1x - qz * s1z, qx * s0 - s1x, qz * s0 - s1z), -1)[..., None]
        diag = (left * right).sum(-2, keepdim=True)  # (B, N, 1, 1)
        return diag, left, right
    eye = torch.eye(3, dtype=y.dtype, device=y.device)
    t = pose.tangents
    rot = spin[..., None, None] * (eye - t[..., :, None] * t[..., None, :]) + axial[..., None, None] * (
        t[..., :, None] * t[..., None, :]
    )
    yx = skew(y)
    s0 = distal(weight)
    s1 = distal(weight[..., None] * y)
    a = distal(-weight[..., None, None] * mm(yx, yx), rot)
    qx, s1x = skew(q), skew(s1)
    z = pose.axes
    assert z is not None
    left = torch.cat((z, mm(qx, z)), dim=-2)
    right = torch.cat((mm(a + mm(s1x, qx), z), mm(s0[..., None, None] * qx - s1x, z)), dim=-2)
    diag = mm(left.transpose(-1, -2), right)
    return 0.5 * (diag + diag.transpose(-1, -2)), left, right


C2_SERIES = tuple((-1) ** m * (2 * m + 4) * (2 * m + 2) / math.factorial(2 * m + 7) for m in range(7))
"""Taylor coefficients (in ``t²``) of ``c2 = c1'/t`` below ``t = 1``: ``Σ_{n≥2} (−1)ⁿ 2n(2n − 2) t^{2n−4}
/ (2n + 3)!`` (the first omitted term is below 10⁻¹⁷ there)."""


def right_jacobian_coefficients(w: Tensor) -> tuple[Tensor, ...]:
    """``(b0, b1, b2, c0, c1, c2)`` of rotation vectors ``w (..., 3)``: ``J_r = I − b0 [w]× + c0 [w]×²``,
    ``b1 = b0'/t``, ``b2 = b1'/t``, ``c1 = c0'/t = (b0 − 3c0)/t²``, ``c2 = c1'/t = (b1 − 5c1)/t²``
    (``t = |w|``; Taylor series for small ``t``)."""
    _, b0, _, _, b1, b2, c0 = radial_coefficients(w)
    t2 = (w * w).sum(-1)
    small = t2 < SERIES_BELOW**2
    series = torch.zeros_like(t2)
    for coefficient in (1 / 4989600, -1 / 60480, 1 / 1260, -1 / 60):
        series = series * t2 + coefficient
    c1 = torch.where(small, series, (b0 - 3 * c0) / torch.where(small, 1.0, t2))
    near = t2 < 1.0
    series2 = torch.zeros_like(t2)
    for coefficient in reversed(C2_SERIES):
        series2 = series2 * t2 + coefficient
    c2 = torch.where(near, series2, (b1 - 5 * c1) / torch.where(near, 1.0, t2))
    return b0, b1, b2, c0, c1, c2


def right_jacobian_derivative(w: Tensor, a: Tensor, b: Tensor, co: tuple[Tensor, ...]) -> Tensor:
    """``(DJ_r(w)[a]) b`` ``(..., 3)`` (broadcast), ``co`` from :func:`right_jacobian_coefficients`:
    ``−b1 (w·a) w × b − b0 a × b + c1 (w·a) w × (w × b) + c0 (a × (w × b) + w × (a × b))``."""
    b0, b1, _, c0, c1, _ = (c[..., None] for c in co)
    wa = (w * a).sum(-1, keepdim=True)
    wxb, axb = _cross(w, b), _cross(a, b)
    return -b1 * wa * wxb - b0 * axb + c1 * wa * _cross(w, wxb) + c0 * (_cross(a, wxb) + _cross(w, axb))


def _rate_term_derivative(w: Tensor, v: Tensor, e: Tensor, co: tuple[Tensor, ...]) -> Tensor:
    """``∂_w [(DJ_r(w)[v]) v] [e]`` ``(..., 3)``: the derivative of :func:`_right_jacobian_rate` in the
    rotation vector along ``e``."""
    _, b1, b2, c0, c1, c2 = (c[..., None] for c in co)
    wv, we, ev = ((x * y).sum(-1, keepdim=True) for x, y in ((w, v), (w, e), (e, v)))
    wxv = _cross(w, v)
    wwv = _cross(w, wxv)
    return (
        -b2 * we * wv * wxv
        - b1 * ev * wxv
        - b1 * wv * _cross(e, v)
        + c2 * we * wv * wwv
        + c1 * ev * wwv
        + c1 * wv * (_cross(e, wxv) + _cross(w, _cross(e, v)))
        + c1 * we * _cross(v, wxv)
        + c0 * _cross(v, _cross(e, v))
    )


def _crm(nu: Tensor) -> Tensor:
    """The motion cross product ``ν ×`` of twists ``ν = (ω, V)`` ``(..., 6)`` as ``(..., 6, 6)`` matrices
    ``[[ω×, 0], [V×, ω×]]``."""
    w, v = skew(nu[..., :3]), skew(nu[..., 3:])
    return torch.cat((torch.cat((w, torch.zeros_like(w)), -1), torch.cat((v, w), -1)), -2)


def _crfbar(f: Tensor) -> Tensor:
    """``ζ ↦ ζ ×* f`` (the force cross product ``[[ζ_ω×, ζ_v×], [0, ζ_ω×]] f``) for wrenches ``f = (n, F)``
    ``(..., 6)`` as ``(..., 6, 6)`` matrices ``[[−n×, −F×], [−F×, 0]]``."""
    n, x = skew(f[..., :3]), skew(f[..., 3:])
    return -torch.cat((torch.cat((n, x), -1), torch.cat((x, torch.zeros_like(x)), -1)), -2)


def _spatial(skw: Tensor, first: Tensor, zeroth: Tensor, rotary: Tensor) -> Tensor:
    """Spatial inertias ``[[A, [s]×], [−[s]×, m 1]]`` ``(..., 6, 6)`` about the world origin from
    ``A = rotary + Σ w (|y|² 1 − y yᵀ)`` (``skw`` its second part), ``s = Σ w y`` and ``m = Σ w``."""
    eye = torch.eye(3, dtype=first.dtype, device=first.device)
    sx = skew(first)
    top = torch.cat((rotary + skw, sx), -1)
    return torch.cat((top, torch.cat((-sx, zeroth[..., None, None] * eye), -1)), -2)


def newton_generators(
    chain: Chain, pose: Pose, el: dict[str, Tensor], rate: Tensor, accel: Tensor, h: Tensor, damped: bool
) -> tuple[Tensor, ...]:
    """The exact Jacobian ``2 ∂R/∂θ_{n+1}`` of the inertial part ``M θ̈ + c(θ, θ̇) + C_f θ̇`` of the midpoint
    residual (docs/physics.md §8.7) of a spatial chain at the midpoint ``pose`` with rates ``θ̇_m = rate`` and
    ``θ̈ = accel`` ``(B, N, 3)``, step ``h (B,)``: ``(D, G, V, P, Q)`` with diagonal blocks ``D (B, N, 3, 3)``,
    the strictly upper blocks ``(j < i) G_jᵀ V_i`` (``G_j = [Z_j; [q_j]× Z_j]`` and ``V`` ``(B, N, 6, 3)``)
    and the strictly lower ones ``(j > i) P_jᵀ Q_i`` (``P``, ``Q`` ``(B, N, 12, 3)``).

    In spatial vectors (angular part first, world frame, moments about the origin) link ``k`` moves with the
    twist ``ν_k``, accelerates with ``a_k`` and exerts the wrench ``w_k = I_k a_k + ν_k ×* I_k ν_k + C_k ν_k``
    (``I_k``, ``C_k`` its spatial inertia and drag); joint ``j``'s force is ``G_jᵀ W_j``, ``W_j`` the sum over
    links ``k ≥ j``. A change ``δ`` of ``θ_{n+1, i}`` (``θ_m`` by ``δ/2``, ``θ̇_m`` by ``δ/h``, ``θ̈`` by
    ``2δ/h²``)
    turns links ``k ≥ i`` by the twist ``τ_i = ½ G_i δ`` and changes ``ν_k`` by ``τ_i × ν_k + ζ_i δ`` and
    ``a_k`` by ``τ_i × a_k + (ζ_i δ) × ν_k + η_i δ`` with ``ζ_i``, ``η_i`` (6 × 3) of joint ``i`` alone; so
    ``δW_j = τ_i ×* W_j + B_j ζ_i δ + I_j η_i δ`` (``I_j``, ``B_j`` suffix sums of ``I_k`` and
    ``B_k ζ = I_k (ζ × ν_k) + ζ ×* I_k ν_k + ν_k ×* I_k ζ + C_k ζ``), the rotation's part cancelling against
    that of ``G_j`` for ``j > i``. Hence ``V_i = 2 (½ (G_i ·) ×* W_i + B_i ζ_i + I_i η_i)``,
    ``P_j = [B_jᵀ G_j; I_j G_j]``, ``Q_i = 2 [ζ_i; η_i]``, and ``D_i = P_iᵀ Q_i`` plus the change of ``Z_i``
    with ``θ_i`` against the distal moment about ``q_i``."""
    b, n = pose.theta.shape[0], chain.n_joints
    assert pose.axes is not None
    links = el["links"]
    mo = motion(chain, pose, el, rate, accel)
    pts = pose.points[:, :-1]  # link bases (B, N + 1, 3)
    nu = torch.cat((mo.omega, mo.base_v - _cross(mo.omega, pts)), -1)
    acc = torch.cat((mo.alpha, mo.base_a - _cross(mo.alpha, pts) - _cross(mo.omega, mo.base_v)), -1)
    eye = torch.eye(3, dtype=pts.dtype, device=pts.device)
    t = pose.tangents
    tt = t[..., :, None] * t[..., None, :]
    yy = mo.y[..., :, None] * mo.y[..., None, :]
    ysq = (mo.y * mo.y).sum(-1)[..., None, None] * eye - yy

    def per_link(x: Tensor) -> Tensor:
        return x.new_zeros((b, n + 1, *x.shape[2:])).index_add_(1, links, x)

    def link_inertia(w: Tensor, rotary: Tensor) -> Tensor:
        return _spatial(
            per_link(w[:, None, None] * ysq),
            per_link(w[:, None] * mo.y),
            per_link(w[None].expand(b, -1)),
            rotary,
        )

    inertia = link_inertia(
        el["mass"], el["transverse"][:, None, None] * (eye - tt) + el["axial"][:, None, None] * tt
    )
    inu = matvec(inertia, nu)
    wrench = matvec(inertia, acc) - matvec(_crm(nu).transpose(-1, -2), inu)
    bk = -mm(inertia, _crm(nu)) + _crfbar(inu) - mm(_crm(nu).transpose(-1, -2), inertia)
    if damped:
        drag = link_inertia(el["drag"], el["spin_drag"][:, None, None] * (eye - tt))
        wrench = wrench + matvec(drag, nu)
        bk = bk + drag

    def suffix(x: Tensor) -> Tensor:
        return x.flip(1).cumsum(1).flip(1)[:, 1:]

    ic, bc, wc = suffix(inertia), suffix(bk), suffix(wrench)
    q = pose.points[:, 1:-1]
    z = pose.axes
    qm = torch.cat((eye.expand(b, n, 3, 3), skew(q)), -2)  # v ↦ [v; q × v], (B, N, 6, 3)
    g = mm(qm, z)
    frames = pose.frames[:, 1:]
    w_, v_, a_ = pose.theta, rate, accel
    raw = right_jacobian_coefficients(w_)
    co = tuple(c[..., None] for c in raw)  # broadcast over the basis
    basis = eye.expand(b, n, 3, 3)  # [..., k, :] = e_k

    def columns(fn: Any) -> Tensor:
        """The matrix ``(B, N, 3, 3)`` whose column ``k`` is ``fn(e_k)`` (given as rows, transposed)."""
        return fn(basis).transpose(-1, -2)

    def dj(a: Tensor, x: Tensor) -> Tensor:
        return right_jacobian_derivative(w_[..., None, :], a, x, co)

    vb = v_[..., None, :].expand(b, n, 3, 3)
    psi = mm(frames, columns(lambda e: dj(e, vb)))  # R_i DJ_r[·] θ̇_i
    conf_a = mm(frames, columns(lambda e: dj(e, a_[..., None, :].expand(b, n, 3, 3))
                                + _rate_term_derivative(w_[..., None, :], vb, e, co)))  # fmt: skip
    rate_a = mm(frames, columns(lambda e: dj(e, vb) + dj(vb, e)))
    prev, own, prev_a = _crm(nu[:, :-1]), _crm(nu[:, 1:]), _crm(acc[:, :-1])
    qpsi = mm(qm, psi)
    zeta_c = mm(prev, g) + qpsi
    eta_c = mm(prev_a, g) + mm(prev, zeta_c) + mm(own, qpsi) + mm(qm, conf_a)
    eta_r = mm(prev + own, g) + mm(qm, rate_a)
    hh = h[:, None, None, None]
    zeta = 0.5 * zeta_c + g / hh
    eta = 0.5 * eta_c + eta_r / hh + 2.0 * g / (hh * hh)
    v = mm(_crfbar(wc), g) + 2.0 * (mm(bc, zeta) + mm(ic, eta))
    p = torch.cat((mm(bc.transpose(-1, -2), g), mm(ic, g)), -2)
    qq = 2.0 * torch.cat((zeta, eta), -2)
    # the change of Z_i = R_i J_r(θ_i) with θ_i (weight ½, twice): E[c, k] = (DJ_r[e_k] e_c)·R_iᵀ Φ_i
    phi = wc[..., :3] - _cross(q, wc[..., 3:])
    body = matvec(frames.transpose(-1, -2), phi)
    co2 = tuple(c[..., None, None] for c in raw)
    dz = right_jacobian_derivative(
        w_[..., None, None, :], basis[..., :, None, :], basis[..., None, :, :], co2
    )
    # dz (B, N, k, c, 3): DJ_r[e_k] e_c
    e = (dz * body[:, :, None, None, :]).sum(-1).transpose(-1, -2)
    diag = mm(p.transpose(-1, -2), qq) + e
    return diag, g, v, p, qq
