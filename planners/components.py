"""The small interfaces the planner depends on, and the torch maths shared by every world model.

The planner never imports a colleague's class directly: it talks to

* :class:`DynamicsStep`  ``step(q, qd, u) -> (q_next, qd_next)``  (``learners.models.DynamicsModel``)
* :class:`Actuator`      ``(pos_err_hist, vel_hist) -> torque``     (the actuator network)
* :class:`RewardFn`      ``(StepBatch) -> reward``                    (the dreamer's r_θ, or the env's terms)
* :class:`ValueFn`       ``(q, qd, command, prev_action, phase) -> value`` (the dreamer's V_θ)
* :class:`PolicyFn`      ``(obs) -> action``                         (dreamer π_θ or the PPO expert)
* :class:`Estimator`     ``(obs) -> (q, qd)`` canonical state        (E_θ)

and :mod:`planners.adapters` wraps the real classes into these. Everything here is batched over a
leading ``samples`` dimension ``S`` and works in the *canonical* (heading) frame: at the planning
instant the base is at x = y = 0 with yaw 0, so ``q ∈ R^18`` = base position (3), roll-pitch-yaw
(3), 12 joints, and ``qd`` = world-frame (= heading-frame) linear velocity, rpy rates, joint
velocities (DESIGN.md conventions).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np
import torch
from torch import Tensor

from learners.obs_space import body_velocities, rpy_to_matrix
from pipeline.sim import go1_constants as go1
from pipeline.sim.config import ObsConfig, RewardScales

# ---------------------------------------------------------------------------------- protocols


@runtime_checkable
class DynamicsStep(Protocol):
    """One control period of learned dynamics in the model's own coordinates."""

    n_q: int
    n_u: int

    def step(self, q: Tensor, qd: Tensor, u: Tensor) -> tuple[Tensor, Tensor]:
        """q, qd: Shape (S, n_q); u: Shape (S, n_u) -> (q_next, qd_next), each (S, n_q)."""
        ...


class Actuator(Protocol):
    """Learned actuator: per joint, the last ``history`` position errors and velocities -> torque."""

    def __call__(self, pos_err: Tensor, vel: Tensor) -> Tensor:
        """pos_err, vel: Shape (S, history, 12), newest first -> torque Shape (S, 12) (N·m)."""
        ...


@dataclass
class StepBatch:
    """One control step of S candidates: everything a reward may depend on.

    Attributes:
        q, qd: Shape (S, 18), canonical state at the step's start.
        action: Shape (S, 12), the action of the step.
        command: Shape (S, 3).
        prev_action: Shape (S, 12), the action of the step before.
        phase: Shape (S,), gait clock at the step's start.
        q_next, qd_next: Shape (S, 18), the state the step led to.
    """

    q: Tensor
    qd: Tensor
    action: Tensor
    command: Tensor
    prev_action: Tensor
    phase: Tensor
    q_next: Tensor
    qd_next: Tensor


class RewardFn(Protocol):
    """Reward of one step (the env computes its reward on the successor state; the dreamer's r_θ
    was trained on the start state: each reads what it needs from the :class:`StepBatch`)."""

    def __call__(self, step: StepBatch) -> Tensor:
        """-> reward (S,)."""
        ...


class ValueFn(Protocol):
    """Terminal value of a state under a command."""

    def __call__(self, q: Tensor, qd: Tensor, command: Tensor, prev_action: Tensor, phase: Tensor) -> Tensor:
        """q, qd: (S, 18) canonical; command: (S, 3); prev_action: (S, 12), the action that led to
        the state; phase: (S,) gait clock at it -> value (S,)."""
        ...


class PolicyFn(Protocol):
    """A policy on the environment's observation (dreamer π_θ or the PPO expert)."""

    def __call__(self, obs: Tensor) -> Tensor:
        """obs: (S, obs_dim) float32 -> action (S, 12)."""
        ...


class Estimator(Protocol):
    """State estimator E_θ: observation -> canonical (q, qd)."""

    def reset(self) -> None:
        """Forget any history (new episode)."""
        ...

    def __call__(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """obs: (obs_dim,) -> (q (18,), qd (18,)) in the canonical frame."""
        ...


# ------------------------------------------------------------------ frames (rotations in learners.obs_space)


def base_from_com(x_pose: Tensor, x_twist: Tensor) -> tuple[Tensor, Tensor]:
    """Base pose/rates (S, 6) from the CoM state: the trunk CoM offset (2 cm) is removed."""
    rot = rpy_to_matrix(x_pose[:, 3:6])
    offset = torch.as_tensor(_TRUNK_COM_OFFSET, dtype=x_pose.dtype)
    p = x_pose[:, :3] - rot @ offset
    return torch.cat([p, x_pose[:, 3:6]], 1), x_twist.clone()


_TRUNK_COM_OFFSET = np.array([0.0223, 0.002, -0.0005])


# ---------------------------------------------------------------------------------- observation


@dataclass(frozen=True)
class ObsLayout:
    """Builds the environment's observation from a canonical state, batched in torch.

    Layout (``pipeline.sim.env``): joints − nominal (12), joint velocities (12), projected gravity
    (3), previous action (12), command (3), then the switched-on extras of ``obs``.
    """

    obs: ObsConfig = field(default_factory=ObsConfig)
    ctrl_dt: float = 0.02

    @property
    def dim(self) -> int:
        return self.obs.dim

    def build(self, q: Tensor, qd: Tensor, prev_action: Tensor, command: Tensor, phase: Tensor) -> Tensor:
        """q, qd: (S, 18); prev_action: (S, 12); command: (S, 3); phase: (S,) -> obs (S, dim)."""
        if self.obs.base_ang_vel or self.obs.base_lin_vel:
            v_body, omega, gravity = body_velocities(q, qd)
        else:  # the hot path of the policy rollouts: gravity alone
            r, p = q[:, 3], q[:, 4]
            gravity = torch.stack([p.sin(), -p.cos() * r.sin(), -p.cos() * r.cos()], -1)
        nominal = torch.as_tensor(go1.NOMINAL_JOINTS, dtype=q.dtype)
        parts = [q[:, 6:] - nominal, qd[:, 6:], gravity, prev_action, command]
        if self.obs.base_ang_vel:
            parts.append(omega)
        if self.obs.base_lin_vel:
            parts.append(v_body)
        if self.obs.gait_phase:
            angle = 2 * torch.pi * phase[:, None]
            parts += [angle.sin(), angle.cos()]
        return torch.cat(parts, 1)

    def advance_phase(self, phase: Tensor) -> Tensor:
        """The gait clock one control step later, (S,)."""
        return torch.remainder(phase + self.ctrl_dt / self.obs.gait_period_s, 1.0)


# ---------------------------------------------------------------------------------- reward


@dataclass(frozen=True)
class TrackingReward:
    """The env's state-dependent reward terms, on predicted canonical states (torch, batched).

    Velocity tracking (linear xy, yaw rate, exponential kernels), vertical and roll/pitch rate
    penalties, orientation and base height, with :class:`RewardScales` and the ``ctrl_dt``
    factor of the env; contact-dependent terms (air time) and torques are left out. Used when no
    learned r_θ is loaded and by the MuJoCo oracle.
    """

    scales: RewardScales = field(default_factory=RewardScales)
    ctrl_dt: float = 0.02

    def __call__(self, step: StepBatch) -> Tensor:
        """The terms on the step's successor state (as the env computes them) -> reward (S,)."""
        return self.of_state(step.q_next, step.qd_next, step.command)

    def of_state(self, q: Tensor, qd: Tensor, command: Tensor) -> Tensor:
        """q, qd: (S, 18) reached state; command: (S, 3) -> reward (S,)."""
        s = self.scales
        v_body, omega, gravity = body_velocities(q, qd)
        lin_err = ((command[:, :2] - v_body[:, :2]) ** 2).sum(1)
        ang_err = (command[:, 2] - omega[:, 2]) ** 2
        r = s.tracking_lin_vel * torch.exp(-lin_err / s.tracking_sigma)
        r = r + s.tracking_ang_vel * torch.exp(-ang_err / s.tracking_sigma)
        r = r + s.lin_vel_z * v_body[:, 2] ** 2 + s.ang_vel_xy * (omega[:, :2] ** 2).sum(1)
        r = r + s.orientation * (gravity[:, :2] ** 2).sum(1)
        r = r + s.base_height * (q[:, 2] - s.base_height_target) ** 2
        return r * self.ctrl_dt


@dataclass(frozen=True)
class KeepOut:
    """A keep-out disc on the ground (issue 22's ``--task keepout``): world-frame centre, radius, weight."""

    center: tuple[float, float]
    """Disc centre (x, y) in the world frame (m)."""
    radius: float = 0.3
    """Disc radius (m)."""
    weight: float = 1.0
    """Cost per control step at the disc's edge; it rises linearly to twice that at the centre."""

    def __post_init__(self) -> None:
        if self.radius <= 0 or self.weight <= 0:
            raise ValueError(f"keep-out radius and weight must be > 0, got {self.radius}, {self.weight}")

    def in_heading_frame(self, origin: np.ndarray) -> Tensor:
        """The centre in the heading frame ``origin`` = (x, y, yaw) (the planner's canonical frame) -> (2,)."""
        dx, dy = self.center[0] - float(origin[0]), self.center[1] - float(origin[1])
        c, s = np.cos(-float(origin[2])), np.sin(-float(origin[2]))
        return torch.tensor([c * dx - s * dy, s * dx + c * dy], dtype=torch.float32)

    def inside(self, xy: np.ndarray) -> bool:
        """Whether the world-frame base position ``xy`` (2,) is strictly inside the disc."""
        return bool(np.hypot(xy[0] - self.center[0], xy[1] - self.center[1]) < self.radius)


def keepout_cost(xy: Tensor, center: Tensor, radius: float, weight: float) -> Tensor:
    """``weight · (1 + (radius − d) / radius)`` where the distance ``d`` of ``xy`` to ``center`` is below
    ``radius``, else exactly 0. xy: Shape (S, 2); center: Shape (2,) -> cost Shape (S,)."""
    d = (xy - center).norm(dim=1)
    return torch.where(d < radius, weight * (1.0 + (radius - d) / radius), torch.zeros_like(d))


@dataclass
class KeepOutReward:
    """``base(step) − keepout_cost(q_next's base xy)``: the disc's cost in the root's heading frame.

    ``center`` (2,) is the disc in the current plan's canonical frame; the controller sets it before
    every plan (:meth:`KeepOut.in_heading_frame` of the true heading origin)."""

    base: RewardFn
    disc: KeepOut
    center: Tensor = field(default_factory=lambda: torch.full((2,), 1e6))

    def __call__(self, step: StepBatch) -> Tensor:
        """-> reward Shape (S,)."""
        cost = keepout_cost(step.q_next[:, :2], self.center.to(step.q_next.dtype), self.disc.radius, self.disc.weight)
        return self.base(step) - cost


@dataclass(frozen=True)
class ZeroValue:
    """V ≡ 0: the horizon's return alone (used when no learned V_θ is loaded)."""

    def __call__(self, q: Tensor, qd: Tensor, command: Tensor, prev_action: Tensor, phase: Tensor) -> Tensor:
        return q.new_zeros(q.shape[0])


def noisy_policy_actions(
    policy: PolicyFn, obs: Tensor, noise_std: float, generator: torch.Generator, bounds: tuple[float, float]
) -> Tensor:
    """π(obs) + Gaussian noise (row 0 noiseless), clipped to ``bounds``. (P, obs_dim) -> (P, 12) float32."""
    a = policy(obs).to(torch.float32)
    noise = torch.randn(a.shape, generator=generator) * noise_std
    noise[0] = 0.0
    return (a + noise).clamp(*bounds)


def tilt_of(q: Tensor) -> Tensor:
    """Angle (rad) between the trunk's z axis and the world's, from roll and pitch. (..., 18) -> (...)."""
    return torch.arccos((q[..., 3].cos() * q[..., 4].cos()).clamp(-1.0, 1.0))


def fallen(q: Tensor, max_tilt: float = 1.0, min_height: float = 0.12) -> Tensor:
    """The env's fall test on predicted canonical states, without the trunk contact a learned model
    cannot predict: tilt > ``max_tilt`` or height < ``min_height``. (S,) bool."""
    return (tilt_of(q) > max_tilt) | (q[:, 2] < min_height)
