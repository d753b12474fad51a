"""Implicit-function-theorem derivatives of equilibrium quantities with respect to the actuation.

At a stable equilibrium ``g(θ*, u) = ∇_θ U(θ*, u) = 0`` with Hessian ``H = ∂g/∂θ ≻ 0``,

    dθ*/du = −H⁻¹ ∂g/∂u,                       (forward sensitivities; n_u Hessian solves)
    dJ/du  = ∂J/∂u − λᵀ ∂g/∂u,  H λ = ∂J/∂θ     (adjoint; one Hessian solve per objective)

``∂J/∂θ`` and the vector–Jacobian product ``λᵀ ∂g/∂u`` come from reverse-mode autograd through *one*
evaluation of :meth:`Scene.evaluate` (never through Newton iterations); the Hessian is the scene's own
operator (O(N) for planar chains). The full mixed derivative ``∂g/∂u = ∂²U/∂θ∂u`` (needed by the
full-space formulation) is obtained as ``∂/∂θ (∂U/∂u_k)``: ``n_u`` double-backward passes through the
energy. (That last one is the capability that :class:`Scene` could provide analytically.)
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor

from morphnet.physics.linalg import spd_solve
from morphnet.physics.scene import Scene

__all__ = [
    "adjoint_gradient",
    "forward_sensitivity",
    "mixed_derivative",
    "output_jacobian",
]



def adjoint_gradient(scene: Scene, theta: Tensor, u: Tensor, dj_dtheta: Tensor) -> tuple[Tensor, Tensor]:
    """``dJ/du`` ``(P, n_u)`` (SI actuation units) by the adjoint, and whether ``H`` was positive definite.

    Args:
        scene: the scene.
        theta: equilibria ``(P, N, d)``.
        u: public actuation ``(P, n_u)`` (SI).
        dj_dtheta: ``∂J/∂θ`` ``(P, N·d)`` (J has no explicit dependence on u).
    """
    with torch.enable_grad():
        uu = u.detach().clone().requires_grad_(True)
        _, g, hess = scene.evaluate(theta.detach(), scene.internal_actuation(uu), 2)
        assert g is not None and hess is not None
        k = scene.tensors(theta.dtype, theta.device).stiffness
        zero = theta.new_zeros(theta.shape[0])
        with torch.no_grad():
            lam, pd = _solve(hess, dj_dtheta, zero, k)
        (vjp,) = torch.autograd.grad((lam.detach() * g).sum(), uu)
    return -vjp, pd


def _solve(hess, rhs: Tensor, zero: Tensor, k: Tensor) -> tuple[Tensor, Tensor]:
    """``H x = rhs`` for ``rhs (P, n)`` or ``(P, n, m)``: one dense, alignment-padded Cholesky factor per
    sample (for the chain sizes here several times faster than the structured O(N) sweep, a Python loop
    over joints), NaN where ``H`` is not positive definite."""
    del zero, k
    return spd_solve(hess.dense().detach(), rhs)


def output_jacobian(fn: Callable[[Tensor], Tensor], theta: Tensor, sens: Tensor) -> tuple[Tensor, Tensor]:
    """Outputs ``y = fn(θ)`` ``(P, m)`` of equilibria ``theta (P, N, d)`` and ``dy/dx = ∂y/∂θ · dθ*/dx``
    ``(P, m, n_x)`` for ``sens = dθ*/dx (P, N·d, n_x)``.

    Jacobian–vector products by the double-backward trick (``w ↦ (∂y/∂θ)ᵀ w`` is linear, its VJP with
    ``S_k`` is ``(∂y/∂θ) S_k``): exact, reverse mode only (forward-mode AD through the chain's
    kinematics pulls in torch's compiler stack on first use).
    """
    n_x = sens.shape[2]
    with torch.enable_grad():
        th = theta.detach().clone().requires_grad_(True)
        r = fn(th)
        w = torch.zeros_like(r, requires_grad=True)
        (jtw,) = torch.autograd.grad((r * w).sum(), th, create_graph=True)
        cols = []
        for k in range(n_x):
            sk = sens[:, :, k].reshape(th.shape).to(th.dtype)
            (col,) = torch.autograd.grad((jtw * sk).sum(), w, retain_graph=True, allow_unused=True)
            cols.append(torch.zeros_like(r) if col is None else col)
    jac = torch.stack(cols, -1) if cols else r.new_zeros(*r.shape, 0)
    return r.detach(), jac.detach()



def mixed_derivative(scene: Scene, theta: Tensor, u: Tensor) -> Tensor:
    """``∂g/∂u = ∂²U/∂θ∂u`` ``(P, N·d, n_u)`` (non-dimensional g per SI actuation unit)."""
    with torch.enable_grad():
        th = theta.detach().clone().requires_grad_(True)
        uu = u.detach().clone().requires_grad_(True)
        energy = scene.evaluate(th, scene.internal_actuation(uu), 0)[0].sum()
        (gu,) = torch.autograd.grad(energy, uu, create_graph=True)
        cols = []
        for j in range(u.shape[1]):
            (col,) = torch.autograd.grad(gu[:, j].sum(), th, retain_graph=True, allow_unused=True)
            cols.append(torch.zeros_like(th) if col is None else col)
    return torch.stack([c.reshape(theta.shape[0], -1) for c in cols], -1).detach()


def forward_sensitivity(scene: Scene, theta: Tensor, u: Tensor) -> tuple[Tensor, Tensor]:
    """``dθ*/du`` ``(P, N·d, n_u)`` and the positive-definiteness flags ``(P,)``."""
    m = mixed_derivative(scene, theta, u)
    _, _, hess = scene.evaluate(theta.detach(), scene.internal_actuation(u.detach()), 2)
    assert hess is not None
    k = scene.tensors(theta.dtype, theta.device).stiffness
    x, pd = _solve(hess, m, theta.new_zeros(theta.shape[0]), k)
    return -x, pd
