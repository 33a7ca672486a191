"""The four Lagrangian variants of the paper, all over :class:`LagrangianDynamics`.

==========  ==================================================================================
variant     what differs
==========  ==================================================================================
lnn_fd      forward-dynamics loss (normalised MSE of the integrated next state), Cholesky solve
lnn_diag    same loss, forward route ``"eig"`` (``M^-1 = P Lambda^-1 P^T``; the paper's
            "diagonalisation")
lnn_id      inverse-dynamics loss ``||B u - tau_pred||^2`` at the finite-difference qdd;
            inference is forward dynamics, so equal weights give equal predictions to lnn_fd
lnn_contact lnn_fd whose F_theta is contact structured: ``F = sum_f J_f(q)^T lambda_f + r``, foot
            Jacobians from differentiable Go1 kinematics, world-frame foot forces lambda (N) and a
            small residual r from one MLP that also sees the feet's heights and velocities
lnn_com     reduced CoM state X (n_q = 6: pose; qd = twist), no ``B u``: forcing only through
            ``F_theta(X, Xd, context)``, the context ``u`` being any vector (n_u configurable)
==========  ==================================================================================

All variants share the weights layout, so ``state_dict`` moves freely between lnn_fd, lnn_diag and
lnn_id built from the same :class:`LNNConfig`.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import torch
from torch import Tensor

from learners.models.base import DynamicsBatch
from learners.models.kinematics import FootKinematics
from learners.models.lagrangian import LagrangianDynamics, LNNConfig, id_residual_loss
from learners.models.mlp import MLP

#: Go1 full state: base z, roll, pitch and the 12 joints (physics does not depend on x, y, yaw).
GO1_Q_FEATURE_INDEX: tuple[int, ...] = (2, 3, 4, *range(6, 18))
#: CoM pose (x, y, z, roll, pitch, yaw): z, roll, pitch.
COM_Q_FEATURE_INDEX: tuple[int, ...] = (2, 3, 4)


#: rows of each batch the mass-matrix pins (lnn_id's total mass, ``mass_prior_weight``) are evaluated
#: on (each needs one more M(q) pass)
PIN_ROWS = 32


class LNNFD(LagrangianDynamics):
    """DeLaN trained with the forward-dynamics loss (:meth:`fd_loss`); Cholesky route by default."""

    variant = "lnn_fd"

    def loss(self, batch: DynamicsBatch) -> Tensor:
        """Normalised next-state MSE after semi-implicit Euler integration (dimensionless), plus
        ``cfg.mass_prior_weight`` x :meth:`prior_pin_loss` when that weight is set."""
        loss = self.fd_loss(batch)
        if self.cfg.mass_prior_weight:
            loss = loss + self.cfg.mass_prior_weight * self.prior_pin_loss(batch.q[:PIN_ROWS])
        return loss


class LNNDiag(LNNFD):
    """:class:`LNNFD` whose forward dynamics invert M by eigendecomposition (``solve="eig"``)."""

    variant = "lnn_diag"

    def __init__(self, cfg: LNNConfig) -> None:
        super().__init__(dataclasses.replace(cfg, solve="eig"))


class LNNID(LagrangianDynamics):
    """DeLaN with an inverse-dynamics loss; predicts by forward dynamics.

    ``cfg.id_mode="joint"`` (default): ``fd_loss + id_weight * physical_id_loss + mass_pin_loss``:
    the next-state loss keeps forward rollouts honest, the inverse-dynamics residual is measured in
    physical units on every row (base rows included, at the finite-difference acceleration of the
    same interval as the mean torque), and the base translational block of M is pinned to the
    robot's total mass (without it the unactuated base rows, whose target is 0, let M's base block
    collapse to eps while F_theta(q, qd) absorbs c + g). ``"legacy"``: the original
    ``mean(((B u - tau_pred) / tau_std)^2)``.

    Mind ``LNNConfig.force_inputs``: an ``F_theta`` that sees ``u`` can learn ``F = -B u`` and drive
    the inverse-dynamics loss to ~0 with ``M -> eps*I`` (then it predicts ``qdd = 0``).
    """

    variant = "lnn_id"

    def __init__(self, cfg: LNNConfig) -> None:
        if cfg.substeps != 1 and cfg.id_mode == "joint":
            raise ValueError("lnn_id's joint loss shares one 20 ms step between its terms: substeps must be 1")
        super().__init__(cfg)

    def loss(self, batch: DynamicsBatch) -> Tensor:
        """Scalar training loss of ``cfg.id_mode`` (dimensionless)."""
        if self.cfg.id_mode == "legacy":
            return self.id_loss(batch)
        return self.joint_loss(batch)

    def joint_loss(self, batch: DynamicsBatch) -> Tensor:
        """``fd_loss + id_weight * physical_id_loss + mass_pin_loss(q[:PIN_ROWS])`` (+ the prior pin
        when ``cfg.mass_prior_weight``), with one trunk / tangent / adjoint pass and one ``F_theta``
        pass shared by all terms: the forward and inverse dynamics are both at the batch's (q, qd), and
        the pins use the first ``PIN_ROWS`` rows of the same ``L(q)``. Same value as composing those
        methods (which each re-run the network), at about half the cost."""
        q, qd, u = batch.q, batch.qd, batch.u
        net, bias = self._terms(q, qd)
        force = self.external_force(q, qd, u) if self.force is not None else None
        L = self._dense(net.padded)
        rhs = self.actuation(u) - bias
        if force is not None:
            rhs = rhs + force
        qd_next = qd + self.solve_mass(L, rhs) * self.dt
        loss = self._fd_error(q + qd_next * self.dt, qd_next, batch)
        tau = self._tau_from(net, bias, force, (batch.qd_next - qd) / self.dt)
        resid = self.actuation(u) - tau
        loss = loss + self.cfg.id_weight * id_residual_loss(resid, self.mass_prior.diagonal(), self.qd_scale / self.dt)
        M = self._mass_from_factor(L[:PIN_ROWS])
        if self._scaled and self.n_q == 18:
            loss = loss + self._mass_pin_of(M)
        if self.cfg.mass_prior_weight:
            loss = loss + self.cfg.mass_prior_weight * self._prior_pin_of(M)
        return loss


#: physical normalisation of lnn_contact's foot features: height above the floor of the foot centre
#: (m, offset by the foot radius) and foot velocity (m/s)
FOOT_HEIGHT_MEAN, FOOT_HEIGHT_STD, FOOT_VEL_STD = 0.023, 0.05, 0.5


class LNNContact(LNNFD):
    """:class:`LNNFD` with a contact-structured external force (Go1 full state only).

    ``F_theta(q, qd, u) = sum_f J_f(q)^T lambda_f + M0 diag(std(dqd)/dt) (rho * r)``: ``J_f`` the
    3 x 18 Jacobian of foot f's centre in our coordinates (:class:`FootKinematics`, exact against
    MuJoCo), ``lambda_f`` its world-frame (heading-frame) ground force, and ``r`` a residual in the
    BNN's normalised units scaled by ``rho = cfg.contact_residual``. One MLP gives
    ``[lambda_n (12), r (18)]`` from ``cfg.force_inputs`` plus the feet's heights and velocities
    ``J_f qd`` (a kinematic contact estimate, available at planning time);
    ``lambda = (m g / 4) (lambda_n + [0, 0, 1])`` (zero-initialised output: every foot carries a
    quarter of the weight, which cancels gravity on the base). Logged contact flags are not an
    input: the planner's state carries none.
    """

    variant = "lnn_contact"

    def __init__(self, cfg: LNNConfig) -> None:
        if cfg.n_q != 18 or cfg.n_u != 12 or not cfg.actuated or not cfg.use_force:
            raise ValueError("lnn_contact needs the Go1 full state (n_q=18, n_u=12, actuated, use_force)")
        super().__init__(cfg)
        from learners.models.go1_physics import GRAVITY, total_mass

        self.feet = FootKinematics()
        assert self.force is not None
        f_in = self.force.in_dim
        self.force = MLP(f_in + 16, cfg.force_hidden, 12 + self.n_q, cfg.force_activation, zero_last=True,
                         in_norm=True)
        with torch.no_grad():
            self.force.in_mean[f_in : f_in + 4] = FOOT_HEIGHT_MEAN
            self.force.in_std[f_in : f_in + 4] = FOOT_HEIGHT_STD
            self.force.in_std[f_in + 4 :] = FOOT_VEL_STD
        self.register_buffer("lambda_scale", torch.tensor(total_mass() * GRAVITY / 4.0))
        self._force_mapped = True  # the residual is in accel units whatever cfg.force_units says

    def loss(self, batch: DynamicsBatch) -> Tensor:
        """:meth:`LNNFD.loss`, plus ``cfg.contact_force_weight`` x :meth:`contact_force_loss` when that
        weight is set (the batch must then carry the logged foot forces)."""
        loss = super().loss(batch)
        if self.cfg.contact_force_weight:
            loss = loss + self.cfg.contact_force_weight * self.contact_force_loss(batch)
        return loss

    def contact_force_loss(self, batch: DynamicsBatch) -> Tensor:
        """``mean(((lambda - f) / (m g / 4))^2)``: the model's foot forces against the logged ground
        forces ``batch.foot_force`` Shape (batch, 12) (heading frame, N), in units of a quarter of the
        robot's weight (dimensionless)."""
        if batch.foot_force is None:
            raise ValueError("contact_force_weight > 0 needs the logged foot forces (DynamicsBatch.foot_force)")
        lam, _resid, _terms = self.contact_forces(batch.q, batch.qd, batch.u)
        return ((lam.flatten(1) - batch.foot_force) / self.lambda_scale).square().mean()

    def contact_forces(self, q: Tensor, qd: Tensor, u: Tensor | None = None) -> tuple[Tensor, Tensor, tuple]:
        """Foot forces ``lambda`` Shape (batch, 4, 3) (N, world / heading frame), the residual force
        Shape (batch, n_q), and the kinematic terms at q (see :meth:`FootKinematics.terms`)."""
        assert self.force is not None
        terms = self.feet.terms(q)
        vel = self.feet.velocities(terms, qd)
        x = torch.cat([self._force_input(q, qd, u), terms[0][..., 2], vel.flatten(1)], 1)
        out = self.force(x)
        lam = out[:, :12].reshape(-1, 4, 3) * self.lambda_scale
        lam = lam + torch.stack([torch.zeros_like(self.lambda_scale)] * 2 + [self.lambda_scale])
        resid = (self.cfg.contact_residual * out[:, 12:]) @ self.force_map.t()
        return lam, resid, terms

    def external_force(self, q: Tensor, qd: Tensor, u: Tensor | None = None) -> Tensor:
        """``sum_f J_f^T lambda_f + residual``, Shape (batch, n_q)."""
        lam, resid, terms = self.contact_forces(q, qd, u)
        return self.feet.transpose_apply(terms, lam) + resid

    def _external_force_t(self, q: Tensor, qd: Tensor, u: Tensor | None) -> Tensor:
        return self.external_force(q, qd, u)


class LNNCoM(LNNFD):
    """Reduced-order LNN on the CoM state: ``q = X_pose`` (6), ``qd = twist`` (6), no ``B u``.

    ``qd`` must be the time derivative of ``q`` (pose rates: world linear velocity and rpy rates)
    for the Euler-Lagrange structure to hold. The input ``u`` (``n_u`` wide) is a context vector
    for ``F_theta`` only, e.g. joint angles, velocities and torques (12 + 12 + 12 = 36).
    """

    variant = "lnn_com"

    def __init__(self, cfg: LNNConfig) -> None:
        super().__init__(dataclasses.replace(cfg, actuated=False))

    @staticmethod
    def default_config(n_context: int = 36, **overrides: Any) -> LNNConfig:
        """CoM defaults: n_q=6, n_u=n_context, unactuated, trunk sees z, roll, pitch."""
        kw: dict[str, Any] = {"n_q": 6, "n_u": n_context, "actuated": False, "q_feature_index": COM_Q_FEATURE_INDEX}
        kw.update(overrides)
        return LNNConfig(**kw)


__all__ = ["COM_Q_FEATURE_INDEX", "GO1_Q_FEATURE_INDEX", "LNNFD", "LNNID", "LNNCoM", "LNNConfig", "LNNContact",
           "LNNDiag"]
