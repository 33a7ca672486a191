"""The four Lagrangian variants of the paper, all over :class:`LagrangianDynamics`.

==========  ==================================================================================
variant     what differs
==========  ==================================================================================
lnn_fd      forward-dynamics loss (normalised MSE of the integrated next state), Cholesky solve
lnn_diag    same loss, forward route ``"eig"`` (``M^-1 = P Lambda^-1 P^T``; the paper's
            "diagonalisation")
lnn_id      inverse-dynamics loss ``||B u - tau_pred||^2`` at the finite-difference qdd;
            inference is forward dynamics, so equal weights give equal predictions to lnn_fd
lnn_com     reduced CoM state X (n_q = 6: pose; qd = twist), no ``B u``: forcing only through
            ``F_theta(X, Xd, context)``, the context ``u`` being any vector (n_u configurable)
==========  ==================================================================================

All variants share the weights layout, so ``state_dict`` moves freely between lnn_fd, lnn_diag and
lnn_id built from the same :class:`LNNConfig`.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from torch import Tensor

from learners.models.base import DynamicsBatch
from learners.models.lagrangian import LagrangianDynamics, LNNConfig

#: Go1 full state: base z, roll, pitch and the 12 joints (physics does not depend on x, y, yaw).
GO1_Q_FEATURE_INDEX: tuple[int, ...] = (2, 3, 4, *range(6, 18))
#: CoM pose (x, y, z, roll, pitch, yaw): z, roll, pitch.
COM_Q_FEATURE_INDEX: tuple[int, ...] = (2, 3, 4)


class LNNFD(LagrangianDynamics):
    """DeLaN trained with the forward-dynamics loss (:meth:`fd_loss`); Cholesky route by default."""

    variant = "lnn_fd"

    def loss(self, batch: DynamicsBatch) -> Tensor:
        """Normalised next-state MSE after semi-implicit Euler integration (scalar)."""
        return self.fd_loss(batch)


class LNNDiag(LNNFD):
    """:class:`LNNFD` whose forward dynamics invert M by eigendecomposition (``solve="eig"``)."""

    variant = "lnn_diag"

    def __init__(self, cfg: LNNConfig) -> None:
        super().__init__(dataclasses.replace(cfg, solve="eig"))


class LNNID(LagrangianDynamics):
    """DeLaN trained with the inverse-dynamics loss (:meth:`id_loss`); predicts by forward dynamics.

    Mind ``LNNConfig.force_inputs``: an ``F_theta`` that sees ``u`` can learn ``F = -B u`` and drive
    the inverse-dynamics loss to ~0 with ``M -> eps*I`` (then it predicts ``qdd = 0``).
    """

    variant = "lnn_id"

    def loss(self, batch: DynamicsBatch) -> Tensor:
        """``mean(((B u - tau_pred) / tau_scale)^2)`` (scalar)."""
        return self.id_loss(batch)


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


__all__ = ["COM_Q_FEATURE_INDEX", "GO1_Q_FEATURE_INDEX", "LNNFD", "LNNID", "LNNCoM", "LNNConfig", "LNNDiag"]
