"""Analytic toy systems with known M(q), c(q, qd), g(q) and energy, for tests and sanity checks.

* :class:`Pendulum`: point mass on a massless rod, angle from the downward vertical.
* :class:`DoublePendulum`: two point masses, *absolute* angles from the downward vertical.

Both follow ``M(q) qdd + c(q, qd) + g(q) = u - damping * qd`` with ``u`` a generalized torque on
every coordinate (B = I). :func:`rk4_step` integrates them accurately (zero-order hold on u) and
:func:`make_transitions` samples one-step transition data sets as :class:`DynamicsBatch`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from learners.models.base import DynamicsBatch


class AnalyticSystem:
    """Mechanical system with closed-form dynamics terms (batched torch, any float dtype)."""

    n_q: int = 0
    damping: float = 0.0

    def mass_matrix(self, q: Tensor) -> Tensor:
        """Shape (batch, n, n)."""
        raise NotImplementedError

    def coriolis(self, q: Tensor, qd: Tensor) -> Tensor:
        """``c = Mdot qd - d/dq (1/2 qd^T M qd)``. Shape (batch, n)."""
        raise NotImplementedError

    def gravity(self, q: Tensor) -> Tensor:
        """``dV/dq``. Shape (batch, n)."""
        raise NotImplementedError

    def potential(self, q: Tensor) -> Tensor:
        """Shape (batch,)."""
        raise NotImplementedError

    def energy(self, q: Tensor, qd: Tensor) -> Tensor:
        """``1/2 qd^T M qd + V``. Shape (batch,)."""
        return 0.5 * torch.einsum("bi,bij,bj->b", qd, self.mass_matrix(q), qd) + self.potential(q)

    def forward_dynamics(self, q: Tensor, qd: Tensor, u: Tensor | None = None) -> Tensor:
        """``qdd = M^-1 (u - damping*qd - c - g)``. q, qd Shape (batch, n); u Shape (batch, n)
        or None (unactuated). Returns Shape (batch, n)."""
        rhs = -self.coriolis(q, qd) - self.gravity(q) - self.damping * qd
        if u is not None and u.shape[-1]:
            rhs = rhs + u
        return torch.linalg.solve(self.mass_matrix(q), rhs.unsqueeze(-1)).squeeze(-1)


@dataclass
class Pendulum(AnalyticSystem):
    """Simple pendulum: ``M = m l^2``, ``c = 0``, ``V = -m g l cos q``."""

    m: float = 1.0
    length: float = 1.0
    g: float = 9.81
    damping: float = 0.0
    n_q: int = 1

    def mass_matrix(self, q: Tensor) -> Tensor:
        return torch.full((q.shape[0], 1, 1), self.m * self.length**2, dtype=q.dtype, device=q.device)

    def coriolis(self, q: Tensor, qd: Tensor) -> Tensor:
        return torch.zeros_like(qd)

    def gravity(self, q: Tensor) -> Tensor:
        return self.m * self.g * self.length * torch.sin(q)

    def potential(self, q: Tensor) -> Tensor:
        return -self.m * self.g * self.length * torch.cos(q[:, 0])


@dataclass
class DoublePendulum(AnalyticSystem):
    """Planar double pendulum with point masses m1, m2 on rods l1, l2 (absolute angles)::

        M = [[(m1+m2) l1^2,          m2 l1 l2 cos(q1-q2)],
             [m2 l1 l2 cos(q1-q2),   m2 l2^2            ]]
        c = m2 l1 l2 sin(q1-q2) [qd2^2, -qd1^2]
        V = -(m1+m2) g l1 cos q1 - m2 g l2 cos q2
    """

    m1: float = 1.0
    m2: float = 1.0
    l1: float = 1.0
    l2: float = 1.0
    g: float = 9.81
    damping: float = 0.0
    n_q: int = 2

    def mass_matrix(self, q: Tensor) -> Tensor:
        a = self.m2 * self.l1 * self.l2 * torch.cos(q[:, 0] - q[:, 1])
        m11 = torch.full_like(a, (self.m1 + self.m2) * self.l1**2)
        m22 = torch.full_like(a, self.m2 * self.l2**2)
        return torch.stack([torch.stack([m11, a], -1), torch.stack([a, m22], -1)], -2)

    def coriolis(self, q: Tensor, qd: Tensor) -> Tensor:
        s = self.m2 * self.l1 * self.l2 * torch.sin(q[:, 0] - q[:, 1])
        return torch.stack([s * qd[:, 1] ** 2, -s * qd[:, 0] ** 2], -1)

    def gravity(self, q: Tensor) -> Tensor:
        g1 = (self.m1 + self.m2) * self.g * self.l1 * torch.sin(q[:, 0])
        return torch.stack([g1, self.m2 * self.g * self.l2 * torch.sin(q[:, 1])], -1)

    def potential(self, q: Tensor) -> Tensor:
        v1 = (self.m1 + self.m2) * self.g * self.l1 * torch.cos(q[:, 0])
        return -v1 - self.m2 * self.g * self.l2 * torch.cos(q[:, 1])


def rk4_step(
    system: AnalyticSystem, q: Tensor, qd: Tensor, u: Tensor | None, dt: float, substeps: int = 10
) -> tuple[Tensor, Tensor]:
    """Classic RK4 over ``dt`` in ``substeps`` sub-steps, u held constant.

    Args:
        q, qd: Shape (batch, n). u: Shape (batch, n) or None.

    Returns:
        ``(q_next, qd_next)`` Shape (batch, n) each.
    """
    h = dt / substeps

    def f(x: Tensor, v: Tensor) -> tuple[Tensor, Tensor]:
        return v, system.forward_dynamics(x, v, u)

    for _ in range(substeps):
        k1q, k1v = f(q, qd)
        k2q, k2v = f(q + 0.5 * h * k1q, qd + 0.5 * h * k1v)
        k3q, k3v = f(q + 0.5 * h * k2q, qd + 0.5 * h * k2v)
        k4q, k4v = f(q + h * k3q, qd + h * k3v)
        q = q + h / 6.0 * (k1q + 2 * k2q + 2 * k3q + k4q)
        qd = qd + h / 6.0 * (k1v + 2 * k2v + 2 * k3v + k4v)
    return q, qd


def simulate(
    system: AnalyticSystem, q0: Tensor, qd0: Tensor, u: Tensor, dt: float, substeps: int = 10
) -> tuple[Tensor, Tensor]:
    """Roll out with RK4. q0, qd0 Shape (batch, n); u Shape (batch, H, n_u) (n_u 0 = unactuated).
    Returns states after each step, Shape (batch, H, n) each."""
    qs, qds = [], []
    q, qd = q0, qd0
    for t in range(u.shape[1]):
        q, qd = rk4_step(system, q, qd, u[:, t] if u.shape[-1] else None, dt, substeps)
        qs.append(q)
        qds.append(qd)
    return torch.stack(qs, 1), torch.stack(qds, 1)


def make_transitions(
    system: AnalyticSystem,
    n: int,
    dt: float,
    q_range: float = math.pi,
    qd_range: float = 3.0,
    u_std: float = 0.0,
    substeps: int = 10,
    dtype: torch.dtype = torch.float64,
    generator: torch.Generator | None = None,
) -> DynamicsBatch:
    """Sample ``n`` one-step transitions from uniform states and Gaussian torques.

    Args:
        system: the toy system.
        n: number of transitions.
        dt: step length.
        q_range, qd_range: q ~ U(-q_range, q_range), qd ~ U(-qd_range, qd_range) per coordinate.
        u_std: torque std; 0 gives an unactuated data set (``u`` Shape (n, 0)).
        substeps: RK4 sub-steps per dt.
        dtype: tensor dtype.
        generator: torch RNG.

    Returns:
        :class:`DynamicsBatch` with ``qdd`` the true acceleration at the start state.
    """
    k = system.n_q
    q = (torch.rand(n, k, dtype=dtype, generator=generator) * 2 - 1) * q_range
    qd = (torch.rand(n, k, dtype=dtype, generator=generator) * 2 - 1) * qd_range
    u = torch.randn(n, k, dtype=dtype, generator=generator) * u_std if u_std > 0 else q.new_zeros(n, 0)
    uu = u if u.shape[1] else None
    q1, qd1 = rk4_step(system, q, qd, uu, dt, substeps)
    return DynamicsBatch(q=q, qd=qd, u=u, q_next=q1, qd_next=qd1, qdd=system.forward_dynamics(q, qd, uu))
