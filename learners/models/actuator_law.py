"""The Go1 joint actuator in torch: the simulator's PD position servo and the MJCF's passive joint forces.

One module serves the action-fed dynamics models (inside their integrator, at every sub-step), the
planner's learned world and the k-step evaluation (driving a torque model at its own predicted state).

The law is the simulator's, per 5 ms physics step with the action held over the 20 ms control step
(``pipeline/sim/env.py`` ``action_to_target``, ``pipeline/sim/scene.py``)::

    target = clip(nominal + 0.25 * clip(a, -8, 8), joint lower, joint upper)   (MuJoCo's ctrlrange)
    tau    = clip(Kp (target - q_j) - Kd qd_j, -limit, limit)                  (MuJoCo's actuator_force)

and the known passive joint forces of the MJCF (not part of ``actuator_force``, hence not in the logged
torque), which the action-fed models put into their known generalized force so that F_theta learns only
what is unknown::

    tau_passive = -damping qd_j - frictionloss tanh(qd_j / FRICTION_VEL)

``damping`` and ``frictionloss`` are read from the compiled MJCF (``dof_damping``, ``dof_frictionloss``);
MuJoCo's friction loss is a dry-friction constraint, here smoothed by ``tanh`` (``FRICTION_VEL``).
"""

from __future__ import annotations

import functools

import numpy as np
import torch
from torch import Tensor, nn

from pipeline.sim import go1_constants as go1

FRICTION_VEL = 0.1
"""Velocity scale (rad/s) of the ``tanh`` smoothing of the MJCF's dry joint friction."""


@functools.lru_cache(maxsize=1)
def mjcf_joint_passive() -> tuple[tuple[float, ...], tuple[float, ...]]:
    """``(damping, frictionloss)`` of the 12 joints from the compiled Go1 scene (N m s/rad, N m)."""
    from pipeline.sim.scene import build_model

    m = build_model()
    return tuple(float(x) for x in m.dof_damping[6:]), tuple(float(x) for x in m.dof_frictionloss[6:])


class PDActuatorLaw(nn.Module):
    """The simulated PD actuator (and optionally the MJCF's passive joint forces), batched, any float dtype.

    Args:
        passive: include the MJCF's joint damping and smoothed friction loss in :meth:`joint_force`.
    """

    def __init__(self, passive: bool = True) -> None:
        super().__init__()
        self.passive = passive
        f = torch.float64  # exact constants; cast to the input's dtype per call (a .float() model casts them once)

        def buf(name: str, x: np.ndarray | tuple[float, ...]) -> None:
            self.register_buffer(name, torch.as_tensor(np.asarray(x, dtype=np.float64), dtype=f), persistent=False)

        buf("nominal", go1.NOMINAL_JOINTS)
        buf("lower", go1.JOINT_LOWER)
        buf("upper", go1.JOINT_UPPER)
        buf("limit", go1.TORQUE_LIMITS)
        damping, friction = mjcf_joint_passive() if passive else ((0.0,) * 12, (0.0,) * 12)
        buf("damping", damping)
        buf("frictionloss", friction)
        self.kp, self.kd = float(go1.KP), float(go1.KD)
        self.scale, self.clip = float(go1.ACTION_SCALE), float(go1.ACTION_CLIP)

    def target(self, action: Tensor) -> Tensor:
        """Commanded joint positions, Shape (..., 12), from actions Shape (..., 12)."""
        a = action.clamp(-self.clip, self.clip)
        t = self.nominal.to(a) + self.scale * a
        return torch.maximum(torch.minimum(t, self.upper.to(a)), self.lower.to(a))

    def torque(self, target: Tensor, q_j: Tensor, qd_j: Tensor) -> Tensor:
        """MuJoCo's ``actuator_force``: ``clip(Kp (target - q_j) - Kd qd_j, +-limit)``. Shapes (..., 12)."""
        return self.torque_from_error(target - q_j, qd_j)

    def torque_from_error(self, pos_err: Tensor, qd_j: Tensor) -> Tensor:
        """:meth:`torque` from the position error ``target - q_j``. Shapes (..., 12)."""
        lim = self.limit.to(qd_j)
        tau = self.kp * pos_err - self.kd * qd_j
        return torch.maximum(torch.minimum(tau, lim), -lim)

    def passive_force(self, qd_j: Tensor) -> Tensor:
        """``-damping qd_j - frictionloss tanh(qd_j / FRICTION_VEL)``, Shape (..., 12) (zeros without ``passive``)."""
        return -self.damping.to(qd_j) * qd_j - self.frictionloss.to(qd_j) * torch.tanh(qd_j / FRICTION_VEL)

    def joint_force(self, action: Tensor, q_j: Tensor, qd_j: Tensor) -> Tensor:
        """The known joint torque of an action at one state: actuator + passive. Shapes (..., 12)."""
        tau = self.torque(self.target(action), q_j, qd_j)
        return tau + self.passive_force(qd_j) if self.passive else tau

    def forward(self, action: Tensor, q_j: Tensor, qd_j: Tensor) -> Tensor:
        """Alias of :meth:`joint_force`."""
        return self.joint_force(action, q_j, qd_j)


__all__ = ["FRICTION_VEL", "PDActuatorLaw", "mjcf_joint_passive"]
