"""Pure-torch learned dynamics models for Go1: the BNN baseline and the DeLaN-style LNN variants.

Imports only torch / numpy / the standard library (no MuJoCo, no data code).

Usage::

    from learners.models import GO1_Q_FEATURE_INDEX, LNNConfig, compute_stats, make_model

    model = make_model("lnn_fd", LNNConfig(q_feature_index=GO1_Q_FEATURE_INDEX))  # n_q=18, n_u=12
    model.set_normalization(compute_stats(train_batch, dt=model.dt))
    loss = model.loss(batch)                        # batch: DynamicsBatch
    with torch.no_grad():
        q_next, qd_next = model.step(q, qd, u)      # q, qd: (B, 18), u: (B, 12)
        qs, qds = model.rollout(q, qd, u_seq)       # u_seq: (B, H, 12) -> (B, H, 18) each

Variants: ``bnn``, ``bnn_si`` (bnn.py), ``lnn_fd``, ``lnn_diag``, ``lnn_id``, ``lnn_com``, ``lnn_contact``
(lnn.py over the DeLaN network in lagrangian.py; ``lnn_contact``'s foot Jacobians in kinematics.py, the
MuJoCo priors in go1_physics.py). ``toy.py`` holds analytic pendulums for tests; ``bench.py`` the speed
benchmark (``python -m learners.models.bench`` / ``loco bench dynamics``).
"""

from learners.models.base import DynamicsBatch, DynamicsModel, compute_stats
from learners.models.bnn import BNN, BNNSI, BNNConfig, ObsBNN, ObsBNNConfig
from learners.models.lagrangian import LagrangianDynamics, LNNConfig
from learners.models.lnn import (
    COM_Q_FEATURE_INDEX,
    GO1_Q_FEATURE_INDEX,
    LNNFD,
    LNNID,
    LNNCoM,
    LNNContact,
    LNNDiag,
)
from learners.registry import DYNAMICS_VARIANTS as VARIANTS
from learners.registry import make_model

__all__ = [
    "BNN",
    "BNNSI",
    "COM_Q_FEATURE_INDEX",
    "GO1_Q_FEATURE_INDEX",
    "LNNFD",
    "LNNID",
    "VARIANTS",
    "BNNConfig",
    "DynamicsBatch",
    "DynamicsModel",
    "LNNCoM",
    "LNNConfig",
    "LNNContact",
    "LNNDiag",
    "LagrangianDynamics",
    "ObsBNN",
    "ObsBNNConfig",
    "compute_stats",
    "make_model",
]
