"""Configuration of the Lagrangian dynamics networks (:class:`LNNConfig`) and its physical prior.

Split out of :mod:`learners.models.lagrangian` (which re-exports everything here); imports only torch,
the standard library and, lazily, the MuJoCo-backed priors of :mod:`learners.models.go1_physics`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch
from torch import Tensor

from learners.models.mlp import check_activation

Solve = Literal["cholesky", "eig"]
FORCE_INPUTS: tuple[str, ...] = ("q", "qd", "u")


@dataclass(frozen=True)
class LNNConfig:
    """Configuration of a Lagrangian dynamics network (defaults: Go1 full state).

    Attributes:
        n_q: number of generalized coordinates n (Go1 full state 18, CoM model 6).
        n_u: input dimension. If ``actuated``, u drives the last ``n_u`` coordinates (n_u <= n_q);
            otherwise it is a context vector seen only by ``F_theta``. May be 0.
        hidden: widths of the shared M/V trunk.
        activation: trunk activation (needs a hand-written derivative: tanh, softplus, relu, elu,
            silu); DeLaN uses tanh or softplus.
        eps: ``M = L L^T + eps*I``.
        diag_shift: ``diag(L) = softplus(raw) + diag_shift``.
        q_feature_index: indices of q fed into the M/V trunk (and F_theta). ``None`` = all. For Go1
            the dynamics do not depend on base x, y and yaw (indices 0, 1, 5); see
            ``lnn.GO1_Q_FEATURE_INDEX``.
        use_force: include the learned generalized force ``F_theta``.
        force_hidden: widths of the F_theta MLP.
        force_activation: activation of the F_theta MLP.
        force_inputs: which of ``"q"``, ``"qd"``, ``"u"`` F_theta sees. Caution with ``lnn_id``: an
            F_theta that sees ``u`` can cancel ``B u`` (zero inverse-dynamics loss with M -> eps*I),
            so drop ``"u"`` there unless something else pins M down.
        actuated: include ``B u`` in the equations of motion.
        solve: forward-dynamics route: ``"cholesky"`` (``torch.linalg.cholesky`` +
            ``cholesky_solve``) or ``"eig"`` (``M^-1 = P diag(1/lambda) P^T`` from ``eigh``).
        dt: control period of :meth:`LagrangianDynamics.step`.
        fd_q_weight: weight of the ``q_next`` term in the forward-dynamics loss (1 = the paper's
            loss). Semi-implicit Euler predicts ``q' - q = dt*qd + dt^2*qdd`` while an exact
            integration gives about ``dt*qd + dt^2/2*qdd``, so the q term pulls ``qdd`` towards half
            its value with relative weight ``(dt*std(qdd)/std(qd))^2``; lower it when that is large.
        mass_prior: physical prior ``M0`` of the mass matrix. ``"go1"``: MuJoCo's Go1 mass matrix in
            our coordinates at the nominal standing pose (n_q = 18; for an unactuated n_q = 6 CoM
            model its base block); ``"none"``: ``M0 = I`` (the original DeLaN scaling); ``"auto"``:
            ``"go1"`` for those two shapes, else ``"none"``. With a prior, ``M(q) = D^1/2 (L L^T +
            eps I) D^1/2`` with ``D = diag(M0)`` (so ``eps`` and ``diag_shift`` are relative to the
            robot's own inertia, i.e. in physical units), and the heads start at ``M(q) = M0``
            exactly (zero head weights, biases from the Cholesky factor of ``D^-1/2 M0 D^-1/2``).
        force_units: ``"accel"``: ``F_theta = M0 diag(std(dqd)/dt) f`` with f the MLP's output in
            the BNN's normalised velocity-delta units (one unit of f moves ``qd'`` by one std of
            ``qd_next - qd`` at ``M = M0``); ``"newton"``: the MLP's raw output is the force (the
            original behaviour).
        mass_prior_weight: weight of a penalty keeping ``M(q)`` near the prior ``M0`` (relative,
            :meth:`LagrangianDynamics.prior_pin_loss`) in the lnn_fd / lnn_diag / lnn_contact / lnn_id
            losses; 0 (default) = off.
        id_mode: ``lnn_id`` only: ``"joint"`` (DeLaN-style: forward-dynamics loss + ``id_weight`` x
            the physical-unit inverse-dynamics loss + the total-mass pin, see :class:`~learners.models.lnn.LNNID`)
            or ``"legacy"`` (the original ID-only loss with ``tau_std`` scales).
        id_weight: weight of the inverse-dynamics term in ``id_mode="joint"``.
        contact_residual: ``lnn_contact`` only: scale of its residual force (1 = the BNN's normalised
            units, as ``force_units="accel"``).
        contact_force_weight: ``lnn_contact`` only: weight of the supervision of its foot forces lambda
            by the logged ground forces (``DynamicsBatch.foot_force``), ``mean(((lambda - f)/(m g/4))^2)``;
            0 (default) = off (the forces are then latent).
        gravity_prior: add ``m g z`` (total mass from the MJCF, ``z = q[2]``) to the learned potential
            (only with a ``"go1"`` mass prior).
        substeps: semi-implicit Euler sub-steps per control period in :meth:`LagrangianDynamics.step`
            (``dt / substeps`` each, ``u`` held): 1 (default) = one 20 ms step; more re-evaluates
            ``M, c, g, F`` along the step, at that many times the cost.
        actuator: what ``u`` is: ``"none"`` (default): the joint torque, held over the control step;
            ``"pd"``: the policy's action (n_u = 12, Go1 only), turned into the known joint torque by the
            simulator's PD law plus the MJCF's passive joint forces
            (:class:`~learners.models.actuator_law.PDActuatorLaw`) at the start of *every* sub-step, so the
            torque follows the predicted joint state within the step; ``F_theta`` then sees that torque
            as its ``u`` input (normalised with the logged torque's statistics).
        substep_terms: with ``actuator="pd"`` and ``substeps`` > 1, what is re-evaluated at every sub-step:
            ``"all"`` (default): ``M, c, g, F_theta`` and the law, at ``substeps`` times the cost;
            ``"actuator"``: only the PD law (the stiff, fast part), with ``M`` (its Cholesky factor),
            ``c + g`` and ``F_theta`` (seeing the start-state torque) held from the step's start state,
            at about the cost of one network evaluation.
    """

    n_q: int = 18
    n_u: int = 12
    hidden: tuple[int, ...] = (256, 256)
    activation: str = "tanh"
    eps: float = 1e-3
    diag_shift: float = 1e-3
    q_feature_index: tuple[int, ...] | None = None
    use_force: bool = True
    force_hidden: tuple[int, ...] = (256, 256)
    force_activation: str = "tanh"
    force_inputs: tuple[str, ...] = FORCE_INPUTS
    actuated: bool = True
    solve: Solve = "cholesky"
    dt: float = 0.02
    fd_q_weight: float = 1.0
    mass_prior: Literal["auto", "none", "go1"] = "auto"
    force_units: Literal["accel", "newton"] = "accel"
    gravity_prior: bool = True
    contact_residual: float = 0.1
    mass_prior_weight: float = 0.0
    id_mode: Literal["joint", "legacy"] = "joint"
    id_weight: float = 0.1
    contact_force_weight: float = 0.0
    substeps: int = 1
    actuator: Literal["none", "pd"] = "none"
    substep_terms: Literal["all", "actuator"] = "all"

    def resolved_mass_prior(self) -> str:
        """``"go1"`` or ``"none"`` (``"auto"`` resolved by shape, see :attr:`mass_prior`)."""
        if self.mass_prior != "auto":
            return self.mass_prior
        go1 = (self.n_q == 18 and self.n_u == 12 and self.actuated) or (self.n_q == 6 and not self.actuated)
        return "go1" if go1 else "none"

    def __post_init__(self) -> None:
        if self.n_q < 1 or self.n_u < 0:
            raise ValueError(f"need n_q >= 1 and n_u >= 0, got n_q={self.n_q}, n_u={self.n_u}")
        if self.fd_q_weight < 0:
            raise ValueError("fd_q_weight must be >= 0")
        if self.actuated and self.n_u > self.n_q:
            raise ValueError(f"actuated model needs n_u <= n_q, got n_u={self.n_u} > n_q={self.n_q}")
        if not self.hidden:
            raise ValueError("hidden must have at least one layer")
        check_activation(self.activation)
        check_activation(self.force_activation)
        if self.solve not in ("cholesky", "eig"):
            raise ValueError(f"solve must be 'cholesky' or 'eig', got {self.solve!r}")
        if self.eps < 0 or self.diag_shift < 0:
            raise ValueError("eps and diag_shift must be >= 0")
        if self.q_feature_index is not None:
            idx = tuple(self.q_feature_index)
            if not idx or len(set(idx)) != len(idx) or min(idx) < 0 or max(idx) >= self.n_q:
                raise ValueError(f"bad q_feature_index {idx} for n_q={self.n_q}")
        bad = set(self.force_inputs) - set(FORCE_INPUTS)
        if bad or not self.force_inputs:
            raise ValueError(f"force_inputs must be a non-empty subset of {FORCE_INPUTS}, got {self.force_inputs}")
        if self.dt <= 0:
            raise ValueError("dt must be > 0")
        if not isinstance(self.substeps, int) or self.substeps < 1:
            raise ValueError(f"substeps must be an int >= 1, got {self.substeps!r}")
        if self.substep_terms not in ("all", "actuator"):
            raise ValueError(f"substep_terms must be 'all' or 'actuator', got {self.substep_terms!r}")
        if self.actuator not in ("none", "pd"):
            raise ValueError(f"actuator must be 'none' or 'pd', got {self.actuator!r}")
        if self.actuator == "pd" and (self.n_u != 12 or not self.actuated or self.n_q != 18):
            raise ValueError("actuator='pd' needs the Go1 full state (n_q=18, n_u=12, actuated)")
        if self.mass_prior not in ("auto", "none", "go1"):
            raise ValueError(f"mass_prior must be 'auto', 'none' or 'go1', got {self.mass_prior!r}")
        if self.mass_prior == "go1" and self.n_q not in (6, 18):
            raise ValueError(f"mass_prior='go1' needs n_q 18 (full state) or 6 (CoM), got {self.n_q}")
        if self.mass_prior_weight < 0:
            raise ValueError("mass_prior_weight must be >= 0")
        if self.contact_force_weight < 0:
            raise ValueError("contact_force_weight must be >= 0")
        if self.id_mode not in ("joint", "legacy"):
            raise ValueError(f"id_mode must be 'joint' or 'legacy', got {self.id_mode!r}")
        if self.force_units not in ("accel", "newton"):
            raise ValueError(f"force_units must be 'accel' or 'newton', got {self.force_units!r}")


#: LNNConfig overrides that restore the original (unscaled) DeLaN set-up, for the record
LEGACY_LNN: dict[str, object] = {"mass_prior": "none", "force_units": "newton", "gravity_prior": False,
                                 "force_hidden": (128, 128)}


def prior_mass_matrix(cfg: LNNConfig) -> Tensor | None:
    """``M0`` of :attr:`LNNConfig.mass_prior` (float64, Shape (n_q, n_q)), or None for no prior."""
    if cfg.resolved_mass_prior() == "none":
        return None
    from learners.models.go1_physics import nominal_mass_matrix

    M0 = torch.as_tensor(nominal_mass_matrix(), dtype=torch.float64)
    return M0 if cfg.n_q == 18 else M0[:6, :6].clone()


__all__ = ["FORCE_INPUTS", "LEGACY_LNN", "LNNConfig", "Solve", "prior_mass_matrix"]
